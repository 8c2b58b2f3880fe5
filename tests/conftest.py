"""Shared fixtures: the nominal TA-40 and fixed-seed random configurations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ta40_pin import load_ta40

REPO = Path(__file__).resolve().parent.parent
SEED_TEXT = REPO.parent / "shared" / "seed" / "000_25d8bce8f91d90d7.txt"
UR5_DATA = REPO / "data" / "ur5_gts3800"


@pytest.fixture(scope="session")
def ta40():
    return load_ta40()


@pytest.fixture(scope="session")
def q1000(ta40):
    return ta40.random_configurations(1000, seed=12345)


@pytest.fixture
def rng():
    return np.random.default_rng(2024)
