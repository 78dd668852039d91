"""gproj_qp.export_controller's refusals: what cannot be written for the C++ library is an
InputError (gproj_qp.errors) that says why, and no file is written. (The files it writes,
loaded and run in C++, are tested in test_cpp_library.py.)"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp import cmake
from gproj_qp.errors import GprojError, InputError
from gproj_qp.trajectories import Trajectory


def _fast_swap(**options):
    return g.load_scenario("icra2015-fast-swap").controller("qp", **options)


class _Circle(Trajectory):
    """A trajectory of the user's own (sampled in Python at every cycle)."""

    dim = 3

    def sample(self, t: float):
        return np.array([0.6 + 0.05 * np.cos(t), 0.05 * np.sin(t), 0.4]), np.zeros(3), np.zeros(3)


def _user_trajectory():
    ctrl = _fast_swap()
    next(t for t in ctrl.stack.tasks if t.name == "ee").target = _Circle()
    return ctrl


def _task_renamed():
    ctrl = _fast_swap()
    ctrl.stack.tasks[1].name = "my ee"
    return ctrl


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda: _fast_swap(priority_mode="lexicographic"), "does not run compiled (priority_mode='lexicographic'"),
        (lambda: _fast_swap(kernels="numpy"), "does not run compiled (kernels='numpy'"),
        (lambda: _fast_swap(compiled_cycle=False), "does not run compiled"),
        (_user_trajectory, "the target of task(s) ['ee'] is a trajectory of your own"),
        (_task_renamed, "the task 'my ee' cannot be written: the file's names are single words"),
        (lambda: g.load_scenario("icra2015-fast-swap"), "expected a controller"),
        (lambda: None, "expected a controller (such as load_scenario(name).controller('qp')), got NoneType"),
    ],
    ids=["lexicographic", "reference-kernels", "compiled-cycle-off", "user-trajectory", "name-with-space",
         "a-scenario", "none"],
)  # fmt: skip
def test_what_cannot_be_written_is_refused(tmp_path, make, says):
    path = tmp_path / "c.gpc"
    with pytest.raises(InputError) as err:
        g.export_controller(make(), path)
    assert says in str(err.value)
    assert not path.exists()


def test_a_label_with_a_space_is_refused(tmp_path):
    with pytest.raises(InputError, match="name must have no spaces"):
        g.export_controller(_fast_swap(), tmp_path / "c.gpc", name="paper run")


def test_cmake_prefix_says_when_the_library_is_missing(monkeypatch, tmp_path, capsys):
    """``python -m gproj_qp.cmake`` where the gproj_qp imported has no C++ library (a source
    checkout's, imported from the current folder): a GprojError that says so, exit 1, not a
    prefix CMake then fails on."""
    fake = tmp_path / "gproj_qp" / "_core.so"
    fake.parent.mkdir()

    class Spec:
        origin = str(fake)

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: Spec() if n == "gproj_qp._core" else real(n, *a))
    with pytest.raises(GprojError, match=r"gproj_qp's C\+\+ library is not installed: no .*gproj_qpConfig\.cmake"):
        cmake.prefix_path()
    assert cmake.main() == 1
    assert "gproj_qp.cmake: gproj_qp's C++ library is not installed" in capsys.readouterr().err
    # no compiled module at all: the sources of a checkout (here, a package folder without one)
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "gproj_qp._core" else real(n, *a))
    monkeypatch.setattr(cmake, "__file__", str(fake.parent / "cmake.py"))
    with pytest.raises(GprojError, match="run this from outside a source checkout"):
        cmake.prefix_path()


def test_cmake_prefix_finds_the_installed_package():
    first = cmake.prefix_path().split(";")[0]
    assert (Path(first) / "gproj_qp" / "gproj_qpConfig.cmake").is_file()
