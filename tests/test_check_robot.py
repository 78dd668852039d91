"""What check-robot and render say (issue 37): the source of a servo MJCF's torque limits,
a render that is black or shows no robot."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

import gproj_qp as g
from gproj_qp.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_check_robot_names_the_servos_as_the_source_of_the_torque_limits(capsys):
    robot = g.load_robot(ROOT / "tests" / "data" / "iiwa_servo.xml")
    assert robot.limit_sources["tau_max"] == "the actuators' forcerange (7 servos or geared motors made torque motors)"
    assert g.load_robot("lwr4").limit_sources["tau_max"] == "actuatorfrcrange of the joints / ctrlrange of the motors"
    assert main(["check-robot", str(ROOT / "tests" / "data" / "iiwa_servo.xml"), "--no-render"]) == 0
    assert "tau_max: the actuators' forcerange" in capsys.readouterr().out


_DARK = """<mujoco>
  <visual><headlight active="0" ambient="0 0 0" diffuse="0 0 0"/></visual>
  <worldbody>
    <body name="link1">
      <joint name="j1" type="hinge" axis="0 0 1" range="-1 1" actuatorfrcrange="-10 10"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="j1" ctrlrange="-10 10"/></actuator>
</mujoco>
"""


def test_a_black_render_or_one_without_the_robot_is_said_so(tmp_path, caplog):
    from gproj_qp.render import render_image

    (tmp_path / "dark.xml").write_text(_DARK)
    dark = g.load_robot(tmp_path / "dark.xml")
    with caplog.at_level(logging.WARNING, logger="gproj_qp.render"):
        render_image(dark, tmp_path / "dark.png", width=160, height=120)
    assert "dark.png is all but black (its brightest pixels at" in caplog.text and "no light" in caplog.text
    caplog.clear()
    lit = g.load_robot("lwr4")
    with caplog.at_level(logging.WARNING, logger="gproj_qp.render"):
        render_image(lit, tmp_path / "lwr4.png", width=160, height=120)
    assert caplog.text == ""
    # a camera that looks past the robot is said so too
    m = lit.mj_model
    cam = m.camera("overview").id
    saved = m.cam_pos[cam].copy()
    m.cam_pos[cam] = saved + np.array([0.0, 0.0, 50.0])  # looking past the robot
    try:
        with caplog.at_level(logging.WARNING, logger="gproj_qp.render"):
            render_image(lit, tmp_path / "none.png", width=160, height=120)
    finally:
        m.cam_pos[cam] = saved
    assert "none.png shows no robot" in caplog.text
