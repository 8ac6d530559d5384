"""observation_from_dict's one-pass fast path accepts only what the full check accepts, alike."""

from __future__ import annotations

import math
import types
from typing import Any

import numpy as np
import pytest

from observations.record import (
    BOUNDS,
    FIELDS,
    ObservationError,
    _checked,
    _plain_valid,
    observation_from_dict,
)

_MISSING = object()
_VALUES: list[Any] = [
    _MISSING, None, True, False, 0, -1, 3, 2**70, 10**400, 0.0, -0.0, 1.5, -2.5, math.nan,
    math.inf, -math.inf, "3", "", "v" * 128, "v" * 129, "veh9", [], {}, np.float64(2.0),
    np.int64(1), 255, 256, 150, 150.5, -50.0, 50, -50.5, 10_000.0, 10_000.5, 1e8, -1e8 - 1,
    10**10, -1e10, 1.5e10, 2**63, 1e308, -1e308,
]  # fmt: skip
_BASES: list[dict[str, Any]] = [
    {
        "agent_id": "veh1",
        "t": 3.0,
        "speed": 29.5,
        "accel": -0.25,
        "lane": 1,
        "leader_id": "veh2",
        "leader_speed": 28.0,
        "gap": 41.5,
    },
    {"agent_id": "veh1", "t": 4, "speed": 0, "lane": 0, "leader_id": None},
    {
        "agent_id": "veh1",
        "t": -2.0,
        "speed": 31.0,
        "lane": 2,
        "leader_id": None,
        "leader_speed": None,
        "gap": None,
        "accel": None,
    },
]
_KEYS = [*FIELDS, "z"]  # every field of the schema and one it does not know


def _outcome(d: Any) -> tuple[Any, ...]:
    try:
        return ("ok", _checked(d))
    except Exception as e:  # the full check's exception, whatever it is, is the reference
        return ("error", type(e), str(e))


def _public(d: Any) -> tuple[Any, ...]:
    try:
        return ("ok", observation_from_dict(d))
    except Exception as e:
        return ("error", type(e), str(e))


def test_the_fast_path_agrees_with_the_full_check(rng: np.random.Generator) -> None:
    accepted = 0
    for _ in range(20_000):
        d = dict(_BASES[int(rng.integers(len(_BASES)))])
        for _ in range(int(rng.integers(0, 3))):
            key = _KEYS[int(rng.integers(len(_KEYS)))]
            value = _VALUES[int(rng.integers(len(_VALUES)))]
            if value is _MISSING:
                d.pop(key, None)
            else:
                d[key] = value
        full = _outcome(d)
        fast = _plain_valid(d)
        if fast is not None:
            accepted += 1
            assert full == ("ok", fast), d
            assert all(type(v) in (float, type(None)) for v in (fast.t, fast.speed, fast.gap))
        assert _public(d) == full, d
    assert accepted > 3000  # the fast path does take the common case


def test_other_mappings_take_the_full_check() -> None:
    d = types.MappingProxyType(dict(_BASES[0]))
    assert _plain_valid(d) is None and observation_from_dict(d) == _checked(d)


def test_the_fast_path_shares_bounds_as_it_assumes() -> None:
    assert BOUNDS["leader_speed"] == BOUNDS["speed"]
    assert BOUNDS["y"] == BOUNDS["x"] and BOUNDS["pos"] == BOUNDS["x"]
    assert set(BOUNDS) == set(FIELDS) - {"agent_id", "leader_id"}


@pytest.mark.parametrize("field", sorted(BOUNDS))
def test_each_bound_is_inclusive_and_a_value_beyond_it_names_the_field(field: str) -> None:
    base = {
        "agent_id": "veh1",
        "t": 3.0,
        "speed": 29.5,
        "accel": -0.25,
        "lane": 1,
        "leader_id": "veh2",
        "leader_speed": 28.0,
        "gap": 41.5,
        "x": 1.0,
        "y": 2.0,
        "pos": 3.0,
    }
    lo, hi = BOUNDS[field]
    for ok in (lo, hi):
        assert getattr(observation_from_dict(dict(base, **{field: ok})), field) == ok
    step = 1 if field == "lane" else max(1.0, abs(hi) * 1e-9)
    for bad in (lo - step, hi + step, 2**63, 10**400, -(2**63)):
        with pytest.raises(ObservationError) as err:
            observation_from_dict(dict(base, **{field: bad}))
        assert err.value.field == field and "must be" in err.value.message
