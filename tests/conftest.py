"""Shared fixtures: a seeded random generator for every test; the ``tas_service`` fixture of
``traffic_anomaly.pytest_plugin`` (the installed entry point loads the same plugin), and
pytester for the tests of that plugin."""

from __future__ import annotations

import numpy as np
import pytest

pytest_plugins = ("pytester", "traffic_anomaly.pytest_plugin")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
