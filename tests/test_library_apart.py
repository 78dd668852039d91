"""The controller library apart from the lab: importing gproj_qp loads none of the harness
(scenarios, the simulation, sweeps, run logs, figures, the viewer), nor matplotlib, nor
MuJoCo; the harness's names still resolve from the package when a program uses them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HARNESS = (
    "gproj_qp.scenario",
    "gproj_qp.simulation",
    "gproj_qp.sweep",
    "gproj_qp.runlog",
    "gproj_qp.figures",
    "gproj_qp.viewer",
    "gproj_qp.experiment",
    "gproj_qp.bench",
    "gproj_qp.cli",
    "matplotlib",
)


def _loaded_after(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"import sys, json\n{code}\nprint(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_loads_no_harness_and_no_mujoco():
    """MuJoCo too is imported only when a robot's plant is made (gproj_qp._lazy)."""
    loaded = set(_loaded_after("import gproj_qp"))
    assert not loaded & {*HARNESS, "mujoco"}, sorted(loaded & {*HARNESS, "mujoco"})


def test_a_controller_without_the_harness():
    """A robot, a stack, a controller and a cycle: still none of the harness."""
    code = """
import numpy as np
import gproj_qp as g
robot = g.load_robot("lwr4")
posture = g.PostureTask("posture", robot, kp=5.0, kd=0.01)
ee = g.PositionTask("ee", robot, "ee", [0.6762, 0.047, 0.3781], kp=300.0, kd=80.0)
stack = g.TaskStack([posture, ee], priority="posture > ee")
for backend in ("analytical", "qp"):
    res = g.make_controller(backend, robot, stack).compute(robot.q0, np.zeros(robot.nv), 0.0)
    assert np.all(np.isfinite(res.tau))
"""
    loaded = set(_loaded_after(code))
    assert not loaded & set(HARNESS), sorted(loaded & set(HARNESS))


def test_the_harness_names_still_resolve():
    import gproj_qp as g

    assert g.load_scenario("icra2015-static").name == "icra2015-static"
    assert "load_scenario" in dir(g) and callable(g.Simulation) and callable(g.run_sweep)
    with pytest.raises(AttributeError, match="no_such_name"):
        g.no_such_name  # noqa: B018


def test_a_harness_submodule_by_attribute():
    """``gproj_qp.sweep`` and its kin as attributes, imported when first named."""
    loaded = _loaded_after("import gproj_qp as g\nassert g.sweep.MAX_RUNS > 0 and g.scenario.Scenario")
    assert "gproj_qp.sweep" in loaded and "gproj_qp.scenario" in loaded
