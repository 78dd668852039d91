"""Scenarios written for --robot (issue 37): frame = "@tip" / "@base", contacts = "feet"
(round mesh feet are points, soles surfaces), arm-reach and stand; an SRDF posture turned
into the joints' ranges."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp import erd
from gproj_qp.cli import main
from gproj_qp.scenario import base_frame, load_scenario, tip_frame

ROOT = Path(__file__).resolve().parents[1]

try:
    erd.erd_robots_dir()
    HAVE_ERD = True
except g.ModelError:  # pragma: no cover - an optional package
    HAVE_ERD = False
needs_erd = pytest.mark.skipif(not HAVE_ERD, reason="example-robot-data is not installed (pip install 'gproj-qp[erd]')")


def test_tip_and_base_name_frames_without_knowing_the_robot():
    assert tip_frame(g.load_robot("ur5")) == "tool0"
    assert tip_frame(g.load_robot("panda")) == "panda_hand_tcp"  # past the fixed hand, not a finger
    assert base_frame(g.load_robot("go2")) == "base"
    with pytest.raises(g.ScenarioError, match="has a fixed base: '@base' names a floating base's link"):
        base_frame(g.load_robot("ur5"))


def test_arm_reach_runs_on_a_shipped_arm_with_robot(tmp_path, capsys):
    out = tmp_path / "panda"
    args = ["run", "arm-reach", "--robot", "panda", "--quiet", "--no-figures", "--out", str(out)]
    assert main(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "arm-reach" and m["fallback_cycles"] == 0
    assert m["phases"][-1]["steady_state_error"]["tip"] < 1e-3  # [m]: the tip went its 5 cm down


def test_stand_finds_the_feet_and_a_fixed_base_is_refused(tmp_path):
    sc = load_scenario("stand")  # the shipped Go2: its four point feet, found
    assert [(c.name, c.kind) for c in sc.stack.contacts] == [
        ("FL_foot", "point"),
        ("FR_foot", "point"),
        ("RL_foot", "point"),
        ("RR_foot", "point"),
    ]
    with pytest.raises(g.ScenarioError, match=r"\[tasks\[1\] \(base\).frame\] ur5 has a fixed base: '@base'"):
        load_scenario("stand", robot="ur5")
    arm = (ROOT / "tasks" / "arm_reach.toml").read_text().replace('robot = "ur5"', 'robot = "ur5"\ncontacts = "feet"')
    (tmp_path / "arm.toml").write_text(arm)
    with pytest.raises(g.ScenarioError, match=r'\[contacts\] "feet": ur5 has a fixed base, nothing stands'):
        load_scenario(tmp_path / "arm.toml")
    text = (ROOT / "tasks" / "stand.toml").read_text().replace('contacts = "feet"', 'contacts = "hands"')
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(g.ScenarioError, match=r'\[scenario.contacts\] must be "feet"'):
        load_scenario(tmp_path / "s.toml")


@needs_erd
def test_round_mesh_feet_are_points_and_a_posture_is_turned_into_its_range():
    go2 = g.load_robot("erd:go2")  # COLLADA ball feet: a mesh, not a sphere
    assert {c["kind"] for c in go2.floor_contacts()} == {"point"}
    talos = g.load_robot("erd:talos")  # flat soles stay surfaces
    assert {c["kind"] for c in talos.floor_contacts()} == {"surface"}
    kinova = g.load_robot("erd:kinova")  # its SRDF's arm_up has -pi/2 for a joint limited to [0.33, 5.95]
    k = kinova.joint_index("j2s6s200_joint_3")
    assert kinova.q0[k] == pytest.approx(-1.5707 + 2 * np.pi)
    assert np.all(kinova.q0 >= kinova.q_min) and np.all(kinova.q0 <= kinova.q_max)


@needs_erd
def test_a_humanoid_of_ones_own_stands_from_its_side_file_alone(tmp_path, capsys):
    """docs/floating_base_robot.md's steps on example-robot-data's Talos, copied out of its
    package as a user's robot: a URDF, a side file (floating_base, home by joint name,
    package_dirs), no base_position, no contacts written by hand."""
    root = erd.erd_robots_dir()
    (tmp_path / "mine").mkdir()
    urdf = tmp_path / "mine" / "my_robot.urdf"
    urdf.write_text((root / "talos_data" / "robots" / "talos_reduced.urdf").read_text())
    home = erd.srdf_posture(root / "talos_data" / "srdf" / "talos.srdf", "half_sitting")
    rows = ", ".join(f"{k} = {v!r}" for k, v in home.items() if k.startswith(("leg_", "torso_", "arm_")))
    (tmp_path / "mine" / "my_robot.toml").write_text(
        f'[robot]\nfloating_base = true\nhome = {{ {rows} }}\npackage_dirs = ["{root.parent.parent}"]\n'
    )
    robot = g.load_robot(urdf)
    assert robot.floating and robot.name == "my_robot"
    note = next(n for n in robot.notes if "no base_position" in n)
    assert "leg_" in note and "touches the floor (z = 0)" in note
    assert main(["check-robot", str(urdf), "--no-render"]) == 0
    out = capsys.readouterr().out
    assert out.count("[[contacts]]") == 2 and 'frame = "leg_left_6_link"' in out and 'kind = "surface"' in out
    run = tmp_path / "run"
    args = ["run", "stand", "--robot", str(urdf), "--duration", "0.6", "--quiet", "--no-figures", "--out", str(run)]
    assert main(args) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["backend"] == "qp" and m["fallback_cycles"] == 0
    s = m["support"]
    assert not s["fell"] and s["base_height_deviation_m"] < 0.02 and s["max_slip_m"] < 0.002, s
