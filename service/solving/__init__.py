"""Solving: the worker, the fit's child process, one solve's answer, the transition model's
refresh, the stable flags and the published results. Reads ``service.ingest``'s snapshots;
imports nothing of ``service.api``."""
