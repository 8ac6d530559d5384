"""The short fixed-seed simulation of these tests, recorded once per session."""

from __future__ import annotations

import pytest
from short_run import Run, record


@pytest.fixture(scope="session")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return record(tmp_path_factory.mktemp("short-run"))
