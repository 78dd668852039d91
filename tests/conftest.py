"""Shared fixtures: the LWR model (loaded once per session) and a random generator."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import gproj_qp as g


@pytest.fixture(scope="session", autouse=True)
def _outside_the_source_tree(tmp_path_factory):
    """Every test runs in a folder of its own, not the repository's root: a subprocess
    (``python -c``, ``python -m gproj_qp.cli``) would otherwise import the source tree's
    gproj_qp, which holds no compiled core (the installed package does), and run the
    reference implementation without a word; and relative output folders (runs/) stay out
    of the checkout."""
    here = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(here)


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


def _cxx_compiler_works() -> bool:
    """Whether a C++ compiler works here ($CXX or c++), by compiling a one-line program."""
    import shutil
    import subprocess
    import tempfile

    cxx = os.environ.get("CXX") or "c++"
    exe = shutil.which(cxx.split()[0]) if cxx else None
    if exe is None:
        return False
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "probe.cpp")
        with open(src, "w") as fh:
            fh.write("int main() { return 0; }\n")
        try:
            out = subprocess.run([*cxx.split(), "-o", os.path.join(d, "probe"), src], capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return False
        return out.returncode == 0


def core_expected() -> str | None:
    """Why the compiled core must be in use here (CI, or a working C++ compiler), or None.

    In CI it must be in use whatever else is set: GPROJ_QP_NATIVE=0 there would otherwise
    skip every test of the core and pass the suite on the reference path alone."""
    disabled = os.environ.get("GPROJ_QP_NATIVE", "1").strip().lower() in ("0", "false", "off", "no")
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        if disabled:
            return "CI=true, where GPROJ_QP_NATIVE=0 must not be set: unset it so that CI tests the compiled core"
        return "CI=true"
    if disabled:
        return None
    if _cxx_compiler_works():
        return "a C++ compiler works on this machine"
    return None


def require_core():
    """The compiled core for a test of it: a failure where it should have been built (CI, or
    a working compiler), else a skip; both say why it is missing (core.status())."""
    from gproj_qp import core

    mod = core.load()
    if mod is not None:
        return mod
    why = core_expected()
    if why is not None:
        pytest.fail(f"the compiled core should be in use ({why}) but is not: {core.status()}")
    pytest.skip(f"the compiled core is not in use: {core.status()}")
