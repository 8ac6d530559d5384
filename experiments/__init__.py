"""Reproductions of the paper's case studies and the detection benchmark over traffic families.

``case_a`` (known 4-state MDP), ``case_b`` (the SUMO ring) and ``families`` (one place that makes
all traffic of the benchmark: the ring, the open road, highway-env) are one subpackage each, with
``reproduce`` (``benchmark`` for the families) as the entry point of ``tas reproduce``. Shared
beside them: ``baselines`` (the methods the detector is compared with), ``plotting``, ``cli``
(the ``tas reproduce`` subcommand) and ``ray_tasks`` (the families' cells on a Ray cluster).
"""
