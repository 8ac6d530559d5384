"""The paper's case study B: SUMO ring traffic against its baselines (``tas reproduce case-b``).

``reproduce`` (command, settings, the pools of each rate), ``data`` (simulations and the agent
banks), ``evaluate`` (one pool scored by a variant or a baseline), ``variants`` (the ladder of
detector changes), ``report`` (aggregates, table.md, results.json, figure), ``diagnose``
(``python3 -m experiments.case_b.diagnose``: where the evidence is, screens of state designs and
detection measures).
"""
