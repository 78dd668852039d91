"""Robots from example-robot-data by name (erd:<name>) in Python, in scenarios and on the
command line; what a robot is when something else is given; --package-dir and --robot;
a floating-base robot that is not shipped (the upstream Talos) standing on its own feet."""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp import erd
from gproj_qp.cli import main
from gproj_qp.robot import ROBOT_FORMS
from gproj_qp.scenario import scenario_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]

try:
    ERD = erd.erd_robots_dir()
except g.ModelError:  # pragma: no cover - an optional package
    ERD = None
needs_erd = pytest.mark.skipif(ERD is None, reason="example-robot-data is not installed (pip install 'gproj-qp[erd]')")


@pytest.fixture(autouse=True)
def _quiet(caplog):
    caplog.set_level(logging.ERROR, logger="gproj_qp")


# ------------------------------------------------------------------ by name
@needs_erd
def test_an_erd_robot_loads_by_name_with_its_home_and_notes():
    r = g.load_robot("erd:ur10")
    assert r.name == "erd:ur10" and r.nv == 6 and not r.floating
    assert r.path == (ERD / "ur_description" / "urdf" / "ur10_robot.urdf").resolve()
    np.testing.assert_allclose(r.q0, [0.0, -1.2, 1.6, -1.97, -1.5708, 0.0])
    assert r.notes[0] == "example-robot-data's 'ur10' (arm): ur_description/urdf/ur10_robot.urdf"
    k = g.load_robot("erd:kinova")  # COLLADA collision meshes, continuous joints, the SRDF's posture
    assert any("read by trimesh" in n and ".dae" in n for n in k.notes)
    assert "home: the SRDF's 'arm_up' posture (kinova.srdf)" in k.notes
    assert k.q0[0] == pytest.approx(1.5707) and k.q0[1] == pytest.approx(2.618)
    assert not any("friction" in n for n in r.notes)  # the UR10's URDF has none
    z1 = g.load_robot("erd:z1")  # its URDF's <dynamics friction="1.0">: said, not cancelled
    np.testing.assert_allclose(z1.mj_model.dof_frictionloss, [1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert any(n.startswith("plant joint friction (URDF <dynamics friction>") and "up to 2 N m" in n for n in z1.notes)


@needs_erd
def test_an_unknown_erd_name_lists_the_installed_ones():
    with pytest.raises(g.UnknownRobotError) as err:
        g.load_robot("erd:ur11")
    assert "unknown robot 'erd:ur11'" in str(err.value)
    assert "'erd:ur10'" in str(err.value) and "'erd:talos'" in str(err.value) and "'erd:go1'" in str(err.value)
    assert set(err.value.valid) == {f"erd:{n}" for n in erd.erd_names()}


def test_without_example_robot_data_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setattr(erd, "_candidates", list)
    with pytest.raises(g.ModelError, match=r"example-robot-data is not installed.*pip install 'gproj-qp\[erd\]'"):
        g.load_robot("erd:talos")
    assert main(["list"]) == 0  # the list says so too, and does not fail


# ------------------------------------------------------------------ what a robot is
def test_a_folder_a_mesh_or_another_file_given_as_a_robot_says_what_a_robot_is(tmp_path):
    with pytest.raises(g.ModelError) as err:
        g.load_robot(ROOT / "robots" / "ur5")
    assert "is a folder, not a robot; it holds ur5.urdf: pass one of them" in str(err.value)
    assert ROBOT_FORMS in str(err.value)
    with pytest.raises(g.ModelError, match=r"is a mesh \(a link's shape\), not a robot: pass the URDF or MJCF"):
        g.load_robot(ROOT / "robots" / "panda" / "meshes" / "link7.stl")
    for name, what in (("a.xacro", "xacro macro: expand it first"), ("a.srdf", "an SRDF"), ("a.sdf", "not a robot")):
        (tmp_path / name).write_text("<robot/>")
        with pytest.raises(g.ModelError, match=what):
            g.load_robot(tmp_path / name)
    with pytest.raises(g.UnknownRobotError) as err:
        g.load_robot("panda_arm")
    assert "valid robots are: 'g1', 'go2', 'lwr4', 'panda', 'ur5'" in str(err.value)
    assert ROBOT_FORMS in str(err.value) and "erd:<name>" in str(err.value)


def test_the_command_line_says_what_a_robot_is(capsys):
    assert main(["check-robot", str(ROOT / "robots" / "go2" / "meshes"), "--no-render"]) == 2
    err = capsys.readouterr().err
    assert "is a folder, not a robot" in err and "erd:<name>" in err


# ------------------------------------------------------------------ --package-dir, scenarios, --robot
def _packaged_arm(tmp_path: Path) -> Path:
    """The shipped UR5's URDF with its meshes as package://ur5_meshes/..., the package elsewhere."""
    src = ROOT / "robots" / "ur5"
    shutil.copytree(src / "meshes", tmp_path / "ws" / "ur5_meshes" / "meshes")
    text = (src / "ur5.urdf").read_text().replace('filename="meshes/', 'filename="package://ur5_meshes/meshes/')
    (tmp_path / "arm").mkdir()
    (tmp_path / "arm" / "ur5.urdf").write_text(text)
    shutil.copy(src / "ur5.toml", tmp_path / "arm" / "ur5.toml")
    return tmp_path / "arm" / "ur5.urdf"


def test_package_dir_on_the_command_line(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    urdf = _packaged_arm(tmp_path)
    assert main(["info", str(urdf)]) == 2
    err = capsys.readouterr().err
    assert "cannot find package 'ur5_meshes'" in err and "--package-dir DIR" in err
    for cmd in (["info"], ["check-robot", "--no-render"], ["urdf"], ["render", "--out", str(tmp_path / "a.png")]):
        assert main([cmd[0], str(urdf), "--package-dir", str(tmp_path / "ws"), *cmd[1:]]) == 0, cmd
    assert (tmp_path / "a.png").is_file()
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws"))
    assert main(["info", str(urdf)]) == 0


def test_a_scenario_names_its_package_folders_and_the_command_line_its_robot(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    urdf = _packaged_arm(tmp_path)
    text = (ROOT / "tasks" / "ur5_static.toml").read_text().replace('robot = "ur5"', 'robot = "arm/ur5.urdf"')
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(g.ScenarioError, match=r"\[scenario.robot\] .*cannot find package 'ur5_meshes'"):
        g.load_scenario(tmp_path / "s.toml")
    assert g.load_scenario(tmp_path / "s.toml", package_dirs=[tmp_path / "ws"]).robot.path == urdf.resolve()
    (tmp_path / "s.toml").write_text(
        text.replace('robot = "arm/ur5.urdf"', 'robot = "arm/ur5.urdf"\npackage_dirs = ["ws"]')
    )
    assert g.load_scenario(tmp_path / "s.toml").robot.nv == 6
    # --robot runs a scenario on another robot (a path is the caller's, not the scenario file's)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    args = ["run", "ur5-static", "--robot", "arm/ur5.urdf", "--package-dir", "ws", "--duration", "0.05"]
    assert main([*args, "--backend", "qp", "--out", str(out), "--no-figures", "--quiet"]) == 0
    assert (out / "metrics.json").is_file()


@needs_erd
def test_a_scenario_names_an_erd_robot():
    text = (ROOT / "tasks" / "ur5_static.toml").read_text().replace('robot = "ur5"', 'robot = "erd:ur5"')
    sc = scenario_from_dict(tomllib.loads(text), path=None)
    assert sc.robot.name == "erd:ur5" and sc.robot.nv == 6
    bad = text.replace('robot = "erd:ur5"', 'robot = "erd:ur6"')
    with pytest.raises(g.ScenarioError, match=r"\[scenario.robot\] unknown robot 'erd:ur6'; valid robots are"):
        scenario_from_dict(tomllib.loads(bad), path=None)


# ------------------------------------------------------------------ a floating base of one's own
_STAND = """
[scenario]
name = "talos-stand"
robot = "erd:talos"
[qp]
formulation = "dynamics"
{contacts}
[[tasks]]
name = "com"
type = "com"
gains = "auto"
target = "initial"
[[tasks]]
name = "torso"
type = "orientation"
frame = "torso_2_link"
gains = "auto"
target = "initial"
[[tasks]]
name = "posture"
type = "posture"
gains = "auto"
target = "initial"
[[phases]]
priority = "com > torso > posture"
hold = 0.3
"""


def _contacts_toml(robot: g.Robot) -> str:
    rows = []
    for c in robot.floor_contacts():
        rows.append(f'[[contacts]]\nname = "{c["name"]}"\nframe = "{c["frame"]}"\nkind = "{c["kind"]}"\nmu = 0.7')
        if "points" in c:
            rows[-1] += f"\npoints = {c['points']}"
    return "\n".join(rows)


@needs_erd
def test_the_upstream_talos_stands_on_its_feet_from_its_side_keys_alone(tmp_path):
    robot = g.load_robot("erd:talos")
    assert robot.floating and robot.n_joints == 32
    note = next(n for n in robot.notes if "no base_position" in n)
    assert "leg_" in note and "touches the floor (z = 0)" in note
    feet = robot.floor_contacts()
    assert [c["frame"] for c in feet] == ["leg_left_6_link", "leg_right_6_link"]
    assert all(c["kind"] == "surface" and len(c["points"]) == 4 for c in feet)
    # at q0 the soles touch the floor: the plant's contacts at rest carry the weight, the base stays up
    (tmp_path / "stand.toml").write_text(_STAND.format(contacts=_contacts_toml(robot)))
    sc = g.load_scenario(tmp_path / "stand.toml")
    z0 = float(sc.robot.q0[2])
    res = g.Simulation(sc.controller("qp")).run(0.3, out=tmp_path / "run")
    assert res.fallback_cycles == 0 and res.log is not None
    base_z = np.asarray(res.log["q"])[:, 2]
    assert abs(base_z[0] - z0) < 1e-3
    assert np.all(np.abs(base_z - z0) < 0.01), (base_z.min(), base_z.max(), z0)  # no sinking, no jump
