import numpy as np
import pytest

from pcwmodel import Robot


@pytest.fixture(scope="session")
def default_robot() -> Robot:
    return Robot.default()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20050418)
