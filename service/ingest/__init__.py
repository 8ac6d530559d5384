"""Ingest: batches validated and stored in the window, the stream's clock, persistence, the
embedded scenario's feeder. Imports nothing of ``service.solving`` or ``service.api``."""
