"""``json_line`` writes what ``json.dumps`` of the contract's dict writes, byte for byte."""

from __future__ import annotations

import json

import numpy as np

from observations.jsonl import json_line
from observations.record import Observation, observation_from_dict


def test_json_line_is_json_dumps_of_to_dict(rng: np.random.Generator) -> None:
    ids = ["veh1", 'a"b', "h01-12", "é\\x", "us101-3-2"]
    for _ in range(2000):
        lead = rng.random() < 0.6
        o = Observation(
            str(rng.choice(ids)),
            float(rng.normal(0, 1e3)) * float(rng.choice([1.0, 1e6])),  # within t's bounds
            float(abs(rng.normal(25, 10))) * float(rng.choice([1.0, 1e-9, 1e-3])),
            int(rng.integers(0, 5)),
            None if rng.random() < 0.3 else float(rng.normal()),
            str(rng.choice(ids)) if lead else None,
            float(abs(rng.normal(25, 5))) if lead else None,
            float(abs(rng.normal(40, 30))) if lead else None,
            *(None if rng.random() < 0.5 else float(rng.normal(0, 100)) for _ in range(3)),
        )
        line = json_line(o)
        assert line == json.dumps(o.to_dict(), separators=(",", ":"))
        assert observation_from_dict(json.loads(line)) == o
