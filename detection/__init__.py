"""From observations to flags, one path for every caller: tracks (``detection.tracks``), counts,
policies and the transition model (``detection.pipeline``), the one default configuration
(``detection.defaults``) and the detection of a set of tracks (``detection.result``).

Below the command line: ``tas`` (the CLI), ``service`` and ``experiments`` import it; it imports
``solver`` and ``observations`` only.
"""
