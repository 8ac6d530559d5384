"""The HTTP API: the app and its routes, the JSON schemas, the live page and its events."""
