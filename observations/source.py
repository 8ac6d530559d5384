"""A producer's name: the ``source`` of a batch of observations (``shared/CONTRACT.md``).

1-64 characters of letters, digits, ``.``, ``_`` and ``-``, starting with a letter or digit: no
``:``, which separates a producer, its run and a vehicle in the service's agent ids
(``NAME:RUN:ID``), nothing that needs quoting in a URL or a shell, and short enough to read in a
table. The tools that post (``tas simulate --post``, ``tas import --post``) check it before
they start; the service checks it on every batch.
"""

from __future__ import annotations

import re
import secrets

SOURCE_MAX = 64  # characters
SOURCE_PATTERN = rf"^[A-Za-z0-9][A-Za-z0-9._-]{{0,{SOURCE_MAX - 1}}}$"
_SOURCE = re.compile(SOURCE_PATTERN)
SOURCE_RULE = f"1-{SOURCE_MAX} letters, digits, '.', '_' or '-', starting with a letter or digit"


def is_source(name: object) -> bool:
    """Whether ``name`` is a producer's name."""
    return isinstance(name, str) and _SOURCE.match(name) is not None


def check_source_name(name: str) -> str:
    """``name`` when it is a producer's name, else ``ValueError`` saying the rule."""
    if not is_source(name):
        raise ValueError(f"must be {SOURCE_RULE}; got {name!r:.80}")
    return name


def fresh_source(prefix: str) -> str:
    """A name that differs between calls (``prefix-`` and 8 random hex digits), for a tool run
    that names no producer: each run of a command is a producer of its own."""
    return check_source_name(f"{prefix}-{secrets.token_hex(4)}")
