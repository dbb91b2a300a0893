"""Shared fixtures: a private ROS domain for every graph test, seeded generators."""

from __future__ import annotations

import os
import random

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """A ROS_DOMAIN_ID of its own for one graph test (and the processes it starts)."""
    domain = random.SystemRandom().randint(100, 230)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")
    return domain


@pytest.fixture(autouse=True)
def _quiet_numba_threads() -> None:
    # Two cores: keep numba and BLAS from oversubscribing while node processes run.
    os.environ.setdefault("NUMBA_NUM_THREADS", "2")
