"""Observations as ``.jsonl`` lines, fast: a converted recording has millions of them.

``json_line(o)`` is byte for byte ``json.dumps(o.to_dict(), separators=(",", ":"))`` (the json
module writes floats with ``float.__repr__`` as well), without building the dict.
"""

from __future__ import annotations

from json.encoder import encode_basestring_ascii as _string

from observations.record import Observation


def json_line(o: Observation) -> str:
    """One compact JSON object, without the newline."""
    head = f'{{"agent_id":{_string(o.agent_id)},"t":{o.t!r},"speed":{o.speed!r},"accel":'
    accel = "null" if o.accel is None else repr(o.accel)
    if o.leader_id is None:
        lead = ',"leader_id":null,"leader_speed":null,"gap":null'
    else:
        lead = (
            f',"leader_id":{_string(o.leader_id)},"leader_speed":{o.leader_speed!r},"gap":{o.gap!r}'
        )
    tail = ""
    if o.x is not None:
        tail += f',"x":{o.x!r}'
    if o.y is not None:
        tail += f',"y":{o.y!r}'
    if o.pos is not None:
        tail += f',"pos":{o.pos!r}'
    return f'{head}{accel},"lane":{o.lane}{lead}{tail}}}'
