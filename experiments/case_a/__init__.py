"""The paper's case study A: a known 4-state MDP with known policies (``tas reproduce case-a``).

``reproduce`` (command and task list), ``config`` (configuration, ablations), ``data`` (MDP,
agents, equivalence classes, ceiling), ``metrics`` (accuracy, F1, NC1, NC2, oracle), ``runs``
(one run: fits and every threshold rule), ``report`` (averages, tables), ``output`` (table.md,
results.json, figures).
"""
