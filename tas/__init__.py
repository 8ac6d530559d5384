"""The `tas` command line and the offline detection pipeline (reads files; imports all packages)."""
