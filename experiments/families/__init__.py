"""The detection benchmark over traffic families (``tas reproduce families``).

``data`` names every family and records its traffic: the SUMO ring, the SUMO open road and
highway-env (``highway``); ``benchmark`` scores each cell with the detector variants and the
baselines; ``report`` writes results.json, table.md and the figure. ``thresholds``
(``python3 -m experiments.families.thresholds``) screens threshold rules on written cells;
``ceiling`` (``python3 -m experiments.families.ceiling``) is a supervised ceiling per family.
"""
