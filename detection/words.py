"""States and actions in words, from the ``Discretization`` cuts (so the words follow the cuts).

Bins are left-closed as in ``solver.discretize``: "50-100 m" holds 50 and not 100, "100 m or
more" holds 100. The top gap bin also holds the samples without a leader, and says so.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from solver.discretize import Discretization


def _g(x: float) -> str:
    return f"{x:g}"


def bin_ranges(cuts: tuple[float, ...], unit: str) -> list[tuple[str, float, float]]:
    """(range text, lo, hi) of every left-closed bin of ``cuts``."""
    inf = float("inf")
    edges = [-inf, *cuts, inf]
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if lo == -inf:
            text = f"under {_g(hi)} {unit}"
        elif hi == inf:
            text = f"{_g(lo)} {unit} or more"
        else:  # "50-100 m", but "-4 to 4 m/s"
            text = f"{_g(lo)}{' to ' if lo < 0 else '-'}{_g(hi)} {unit}"
        out.append((text, lo, hi))
    return out


def _dv_words(lo: float, hi: float) -> str:
    """Relative speed (leader - ego) in [lo, hi) [m/s], as a driver would say it."""
    inf = float("inf")
    if lo == -inf:
        return (
            f"closing on its leader by over {_g(-hi)} m/s"
            if hi <= 0
            else (f"relative speed under {hi:+g} m/s")
        )
    if hi == inf:
        return (
            f"its leader pulling away by {_g(lo)} m/s or more"
            if lo >= 0
            else (f"relative speed {lo:+g} m/s or more")
        )
    if lo < 0 < hi and lo == -hi:
        return f"within {_g(hi)} m/s of its leader's speed"
    if lo >= 0:
        return f"its leader pulling away by {_g(lo)}-{_g(hi)} m/s"
    if hi <= 0:
        return f"closing on its leader by {_g(-hi)}-{_g(-lo)} m/s"
    return f"its leader between {_g(-lo)} m/s slower and {_g(hi)} m/s faster"


def state_parts(disc: Discretization, s: int) -> tuple[int, int, int]:
    """(speed bin, relative-speed bin, gap bin) of state ``s`` (solver.discretize's order)."""
    n_dv = len(disc.dv_cuts_mps) + 1
    n_gap = len(disc.gap_cuts) + 1
    return s // (n_dv * n_gap), (s // n_gap) % n_dv, s % n_gap


def speed_words(disc: Discretization, i_v: int) -> str:
    """The speed bin in words; empty without speed cuts (one bin: every speed)."""
    if not disc.speed_cuts_mps:
        return ""
    text, lo, hi = bin_ranges(disc.speed_cuts_mps, "m/s")[i_v]
    return f"at speeds {text}" if lo == -np.inf else f"at {text}"


def gap_words(disc: Discretization, i_gap: int) -> str:
    """The gap bin in words; the top bin also holds the samples without a leader."""
    headway = disc.gap_mode == "headway"
    bins = bin_ranges(disc.gap_cuts, "s" if headway else "m")
    text, lo, hi = bins[i_gap]
    what = "a time headway" if headway else "a gap"
    words = f"{what} {text}" if lo == -np.inf else f"{what} of {text}"
    return words + (" (or no leader)" if i_gap == len(bins) - 1 else "")


def state_words(disc: Discretization, s: int) -> str:
    """E.g. "a gap of 100 m or more (or no leader) at 27-31 m/s, within 4 m/s of its
    leader's speed"."""
    i_v, i_dv, i_gap = state_parts(disc, s)
    _, lo, hi = bin_ranges(disc.dv_cuts_mps, "m/s")[i_dv]
    at = speed_words(disc, i_v)
    return f"{gap_words(disc, i_gap)}{' ' + at if at else ''}, {_dv_words(lo, hi)}"


def action_words(disc: Discretization, a: int, *, plural: bool = False) -> str:
    """E.g. "holds its speed (-0.5 to +0.5 m/s²) and keeps its lane"; ``plural``: "hold their
    speed ... keep their lane" (for "most drivers")."""
    lane_change, i_acc = divmod(a, disc.n_accel_bins)
    _, lo, hi = bin_ranges(disc.accel_cuts_mps2, "m/s²")[i_acc]
    if hi <= 0:
        verb = "brake" if plural else "brakes"
    elif lo >= 0:
        verb = "speed up" if plural else "speeds up"
    else:
        verb = "hold their speed" if plural else "holds its speed"
    if lo == -np.inf:
        rng = f"under {hi:+g} m/s²"
    elif hi == np.inf:
        rng = f"{lo:+g} m/s² or more"
    else:
        rng = f"{lo:+g} to {hi:+g} m/s²"
    if lane_change:
        lane = "change lane" if plural else "changes lane"
    else:
        lane = "keep their lane" if plural else "keeps its lane"
    return f"{verb} ({rng}) and {lane}"


@dataclass(frozen=True)
class Vocabulary:
    """Every label and phrase of one discretisation, built once (explaining 160 agents asks
    for them hundreds of times)."""

    labels: list[str]
    actions: list[str]
    states: list[str]  # state_words per state
    gaps: list[str]  # gap_words per gap bin
    acts: list[str]  # action_words per action
    acts_plural: list[str]
    parts: list[tuple[int, int, int]]  # state_parts per state
    grid: tuple[int, int, int]  # bins of speed, relative speed, gap


@functools.lru_cache(maxsize=16)
def vocabulary(disc: Discretization) -> Vocabulary:
    n, m = disc.n_states, disc.n_actions
    return Vocabulary(
        disc.state_labels(),
        disc.action_labels(),
        [state_words(disc, s) for s in range(n)],
        [gap_words(disc, g) for g in range(len(disc.gap_cuts) + 1)],
        [action_words(disc, a) for a in range(m)],
        [action_words(disc, a, plural=True) for a in range(m)],
        [state_parts(disc, s) for s in range(n)],
        (len(disc.speed_cuts_mps) + 1, len(disc.dv_cuts_mps) + 1, len(disc.gap_cuts) + 1),
    )
