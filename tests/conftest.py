"""Shared fixtures: the LWR model (loaded once per session) and a random generator."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import gproj_qp as g


@pytest.fixture(scope="session")
def robot() -> g.Robot:
    return g.load_robot("lwr4")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20150526)


def random_configurations(robot: g.Robot, rng: np.random.Generator, count: int, margin: float = 0.05) -> np.ndarray:
    """Configurations drawn uniformly inside the joint limits (with a margin [rad])."""
    lo = robot.q_min + margin
    hi = robot.q_max - margin
    return lo + (hi - lo) * rng.random((count, robot.nv))
