"""The `tas` command line (argument parsing and output); the detection itself is in `detection`."""
