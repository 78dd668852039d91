"""Bring your own robot: URDF, MJCF with servos, a pair of models; the gain check; the
shipped Panda and UR5 running the paper's three-task stack on every backend."""

from __future__ import annotations

import copy
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import gproj_qp as g
from gproj_qp.gains import auto_gains, gain_margins, stable_gain_table
from gproj_qp.simulation import Simulation

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parents[1]
IIWA = DATA / "iiwa_servo.xml"
GPROJ = str(Path(sys.executable).with_name("gproj-qp"))


def _posture_stack(robot, **gains):
    st = g.TaskStack()
    st.add(g.PostureTask("posture", robot, **gains))
    st.set_priority(st.build_matrix("posture"))
    return st


# ------------------------------------------------------------------ the issue's iiwa
def test_iiwa_with_position_servos_loads_as_it_is_and_runs_at_the_plant_rate(caplog):
    caplog.set_level(logging.WARNING, logger="gproj_qp.robot")
    r = g.Robot.from_mjcf(IIWA)
    assert r.tau_max.tolist() == [320, 320, 176, 176, 110, 40, 40]
    servo_notes = [n for n in r.notes if "position servo" in n]
    assert len(servo_notes) == 7 and "+-40 N m (its forcerange)" in servo_notes[-1]
    # the plant commands torques now: one motor per joint, gain 1, no bias
    m = r.mj_model
    assert np.all(m.actuator_biastype == int(mujoco.mjtBias.mjBIAS_NONE))
    assert np.allclose(m.actuator_gainprm[:, 0], 1.0)
    # no velocity limits: said once, and unbounded
    assert np.isinf(r.v_max).all() and r.limit_sources["v_max"] == "none (unbounded)"
    assert caplog.text.count("gives no joint velocity limits") <= 1
    ctrl = g.make_controller("analytical", r, _posture_stack(r, kp=50.0, kd=0.5), check_gains="off")
    sim = Simulation(ctrl)
    assert sim.steps_per_cycle == 1 and sim.control_dt == pytest.approx(0.002)
    res = sim.run(0.2, log=False)
    assert res.cycles == 100


def test_the_issues_unstable_gain_is_refused_before_the_first_cycle():
    r = g.Robot.from_mjcf(IIWA)
    with pytest.raises(g.GainError) as err:
        g.make_controller("analytical", r, _posture_stack(r, kp=50.0, kd=5.0))
    msg = str(err.value)
    assert "task 'posture': kp = 50, kd = 5 at a control period of 2 ms are unstable" in msg
    kd_max = float(re.search(r"the largest stable kd with this kp is ([0-9.e+-]+)", msg).group(1).rstrip("."))
    assert 0.5 < kd_max < 1.0  # kd = 0.5 is the issue's stable value
    with pytest.raises(g.GainError, match="unstable"):
        g.make_controller("qp", r, _posture_stack(r, kp=50.0, kd=5.0))


def test_an_unstable_gain_run_anyway_is_counted_and_warned_once(caplog):
    r = g.Robot.from_mjcf(IIWA)
    st = _posture_stack(r, kp=50.0, kd=5.0)
    with caplog.at_level(logging.WARNING):
        ctrl = g.make_controller("analytical", r, st, check_gains="warn")
    assert "unstable" in caplog.text
    caplog.clear()
    sim = Simulation(ctrl)
    with caplog.at_level(logging.WARNING, logger="gproj_qp.simulation"):
        res = sim.run(0.5, log=False)
    tq = res.limits["torque"]
    assert "joint7" in tq and tq["joint7"]["max_ratio"] > 2.0 and tq["joint7"]["cycles"] > 10
    assert caplog.text.count("beyond its limit") == 1  # warned once, counted after
    # the same stack with the issue's stable kd: no exceedance
    st.tasks[0].kd = 0.5
    quiet = Simulation(g.make_controller("analytical", r, st, check_gains="off")).run(0.5, log=False)
    assert quiet.limits == {"torque": {}, "velocity": {}}


# ------------------------------------------------------------------ the bound itself
def test_the_stability_bound_matches_the_closed_form_without_plant_damping():
    r = g.Robot.from_mjcf(IIWA)  # no joint damping, no armature
    j7 = g.PostureTask("j7", r, joints=["joint7"], kp=1e-9, kd=1.0)
    gm = gain_margins(r, [j7], r.dt, configurations=0)[0]
    M = r.state().mass_matrix
    M = np.triu(M) + np.triu(M, 1).T
    lam = np.linalg.inv(M)[6, 6]  # the other joints free: the wrist's mobility
    assert gm.kd_max == pytest.approx(2.0 / (r.dt * lam), rel=1e-4)


@pytest.mark.parametrize(("factor", "bounded"), [(0.85, True), (1.2, False)])
def test_the_stability_bound_predicts_the_simulated_plant(robot, factor, bounded):
    """On the LWR (implicit joint damping) a posture kd just below the computed bound
    settles, just above it diverges: the check is neither loose nor needlessly strict."""
    st = _posture_stack(robot, kp=5.0, kd=0.01)
    near = robot.q0 + 0.05
    kd_max = gain_margins(robot, list(st.tasks), robot.dt, configurations=0, q0=near)[0].kd_max
    st.tasks[0].kd = factor * kd_max
    sim = Simulation(g.make_controller("analytical", robot, st, check_gains="off"), q0=near)
    res = sim.run(1.0)
    late = np.abs(res.log["dq"][-100:]).max()
    assert (late < 0.5) == bounded, f"kd = {factor} x {kd_max:.3f}: |dq| {late:.3g} rad/s in the last 0.1 s"


def test_the_dynamics_formulation_checks_its_acceleration_gains(robot):
    st = g.TaskStack()
    st.add(g.PostureTask("posture", robot, kp=5.0, kd=0.1, accel_kp=9.0, accel_kd=2500.0))
    st.set_priority(st.build_matrix("posture"))
    with pytest.raises(
        g.GainError,
        match=r"accel_kp = 9, accel_kd = 2500 .* unstable .*largest stable accel_kd with this accel_kp is 2000\.",
    ):
        g.make_controller("qp", robot, st, formulation="dynamics")
    g.make_controller("qp", robot, st, formulation="wrench")  # the torque-level gains are fine


def test_check_gains_modes_are_validated(robot):
    with pytest.raises(g.UnknownNameError, match="check_gains mode"):
        g.make_controller("analytical", robot, _posture_stack(robot, kp=5.0, kd=0.1), check_gains="never")


def test_auto_gains_make_a_critically_damped_task_scaled_to_the_robot():
    robot = g.load_robot("panda")  # lightly damped joints: the controller's damping dominates
    ee = g.PositionTask("ee", robot, "panda_hand_tcp", [0.0, 0.0, 0.0], gains="auto", bandwidth=8.0)
    p0 = robot.state().frame_position(robot.frame_id("panda_hand_tcp")).copy()
    ag = auto_gains(robot, ee, bandwidth=8.0)
    assert np.allclose(ee.kp.matrix, 64.0 * ag.inertia) and np.allclose(ee.kd.matrix, 16.0 * ag.inertia)
    assert ee.accel_kp.value == 64.0 and ee.accel_kd.value == 16.0
    # step response of the tcp: 5 cm along x, the posture below it
    ee.target = p0 + np.array([0.05, 0.0, 0.0])
    st = g.TaskStack()
    st.add(ee)
    st.add(g.PostureTask("posture", robot, gains="auto"))
    st.set_priority(st.build_matrix("ee > posture"))
    res = Simulation(g.make_controller("analytical", robot, st)).run(1.0)
    e = res.log["err_norm"][:, 0]
    t = res.log["t"]
    # a critically damped 8 rad/s step: (1 + w t) exp(-w t) of the step, 9 % at t = 0.5 s
    for tk in (0.25, 0.5):
        at = float(e[np.searchsorted(t, tk)]) / 0.05
        expect = (1 + 8 * tk) * np.exp(-8 * tk)
        assert abs(at - expect) < 0.08, (tk, at, expect)  # half or twice the bandwidth: off by > 0.3
    ex = res.log["err"][:, 0]  # x error of the tcp: critically damped, it does not pass the target
    assert ex.min() > -0.002, ex.min()
    with pytest.raises(g.GainError, match="gains='auto' computes kp, kd"):
        g.PositionTask("ee", robot, "panda_hand_tcp", p0, gains="auto", kp=100.0)
    with pytest.raises(g.GainError, match="give both kp and kd"):
        g.PositionTask("ee", robot, "panda_hand_tcp", p0, kp=100.0)


def test_auto_gains_of_a_pose_task_floor_its_metres_and_radians_apart():
    """A pose task's rows are in m and rad: the mobility floor (5 % of the largest) is taken
    in each group, not across them. Across them, the G1 foot's angular mobility (~97 rad/s^2
    per N m) floored its linear ones (0.11-0.74 m/s^2 per N) to 4.8: its position gains came
    out 6 to 45 times too low, and under the wrench formulation the swing foot hung 3 cm
    above its target. The floor still acts within a group, and a one-unit task is as before."""
    robot = g.load_robot("g1")
    pose = g.PoseTask("swing", robot, "right_sole", [0.0, 0.0, 0.0], np.eye(3), gains="auto", bandwidth=8.0)
    pos = g.PositionTask("p", robot, "right_sole", [0.0, 0.0, 0.0], gains="auto", bandwidth=8.0)
    ag_pose = auto_gains(robot, pose, bandwidth=8.0)
    ag_pos = auto_gains(robot, pos, bandwidth=8.0)
    lin = ag_pose.inertia[:3, :3]
    # the linear block of the pose task's inertia is of the position task's size (the 6 x 6
    # inverse couples them; unfloored, it is at least the 3 x 3 one's)
    ev_pose = np.linalg.eigvalsh(lin)
    ev_pos = np.linalg.eigvalsh(ag_pos.inertia)
    assert ev_pose.min() > 0.5 * ev_pos.min(), (ev_pose, ev_pos)
    assert ev_pose.max() < 20.0 * ev_pos.max()
    assert np.diag(pose.kp.matrix)[:3].min() > 64.0 * 0.5 * ev_pos.min()  # [N/m]: 116 .. 545 (13 before)
    # within one group the floor acts as before: the position task is 20 x at most
    assert ev_pos.max() / ev_pos.min() <= 20.0 + 1e-9


# ------------------------------------------------------------------ URDF, MJCF, models
@pytest.mark.parametrize(("name", "nv", "ee"), [("panda", 7, "panda_hand_tcp"), ("ur5", 6, "tool0")])
def test_shipped_urdf_arms_load_with_agreeing_models(name, nv, ee):
    r = g.load_robot(name)
    assert r.nv == nv and r.path.suffix == ".urdf" and ee in r.frame_names
    ag = r.agreement
    assert ag.mass_matrix < 1e-10 and ag.gravity < 1e-9 and ag.frame_position < 1e-12 and ag.frame_jacobian < 1e-12
    assert len(ag.frames) >= nv
    assert r.limit_sources["tau_max"] == "URDF effort" and r.limit_sources["v_max"] == "URDF velocity"
    assert np.all(np.isfinite(r.v_max)) and np.all(r.tau_max > 0)
    assert r.dt == 1e-3 and np.all(r.damping > 0)  # side file
    assert any("torque motors" in n for n in r.notes)
    # the home posture of the side file, inside the limits
    assert np.all(r.q0 >= r.q_min) and np.all(r.q0 <= r.q_max) and np.any(r.q0 != 0.0)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


_URDF = """<robot name="two">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="{e1}" velocity="3"/></joint>
  <link name="l1"><inertial><origin xyz="0.1 0 0"/><mass value="1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><mesh filename="{mesh}"/></geometry></collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="5" velocity="4"/><dynamics damping="0.3"/></joint>
  <link name="l2"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial></link>
</robot>"""


def test_from_urdf_builds_the_plant_from_the_same_file(tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    mesh = ROOT / "robots" / "panda" / "meshes" / "link7.stl"
    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    (tmp_path / "pkg" / "meshes" / "link.stl").write_bytes(mesh.read_bytes())
    (tmp_path / "urdf").mkdir()
    p = _write(tmp_path / "urdf", "two.urdf", _URDF.format(e1=7, mesh="package://pkg/meshes/link.stl"))
    r = g.Robot.from_urdf(p, package_dirs=[tmp_path], timestep=0.002)
    assert r.nv == 2 and r.tau_max.tolist() == [7.0, 5.0] and r.v_max.tolist() == [3.0, 4.0]
    assert r.dt == 0.002 and r.damping.tolist() == [0.0, 0.3]
    assert r.mj_model.ngeom >= 2  # the mesh (drawn) and the floor
    # the closed loop runs on it at the plant's rate
    res = Simulation(g.make_controller("analytical", r, _posture_stack(r, gains="auto"))).run(0.1, log=False)
    assert res.cycles == 50
    # found above the URDF without package_dirs; elsewhere, the error names the ways to point at it
    assert g.Robot.from_urdf(p).nv == 2
    (tmp_path / "pkg").rename(tmp_path / "elsewhere")
    with pytest.raises(
        g.ModelError,
        match=r"cannot find package 'pkg' of mesh 'package://pkg/meshes/link.stl'.*--package-dir DIR.*"
        r"package_dirs=\[DIR\].*ROS_PACKAGE_PATH=DIR.*package_dirs = \[\"DIR\"\] under \[robot\] in the side file",
    ):
        g.Robot.from_urdf(p)


def test_from_urdf_errors_say_what_is_missing(tmp_path):
    p = _write(
        tmp_path,
        "no_effort.urdf",
        _URDF.format(e1=0, mesh="x.stl").replace(
            '<collision><geometry><mesh filename="x.stl"/></geometry></collision>', ""
        ),
    )
    with pytest.raises(g.ModelError, match="joint 'j1' has no <limit effort>"):
        g.Robot.from_urdf(p)
    good = _write(
        tmp_path,
        "two.urdf",
        _URDF.format(e1=7, mesh="x.stl").replace(
            '<collision><geometry><mesh filename="x.stl"/></geometry></collision>', ""
        ),
    )
    _write(tmp_path, "two.toml", '[robot]\nhome = [0.1, 0.2]\ncolour = "red"\n')
    with pytest.raises(g.ModelError, match=r"two.toml: unknown key\(s\) \['colour'\] in \[robot\]"):
        g.Robot.from_urdf(good)
    _write(tmp_path, "two.toml", "[robot]\nhome = [0.1, 0.2]\nvelocity_limits = [1.0, 1.5]\ndamping = 0.2\n")
    r = g.Robot.from_urdf(good)
    assert r.q0.tolist() == [0.1, 0.2] and r.v_max.tolist() == [1.0, 1.5] and r.damping.tolist() == [0.2, 0.2]
    assert r.limit_sources["v_max"] == "side file two.toml"


def test_from_mjcf_servo_without_a_force_limit_says_what_to_add(tmp_path):
    text = IIWA.read_text().replace('forcerange="-40 40" ctrlrange="-3.05 3.05"', 'ctrlrange="-3.05 3.05"')
    p = _write(tmp_path, "nolimit.xml", text)
    with pytest.raises(
        g.ModelError, match=r"actuator 'actuator7' \(position servo\) has no force limit.*forcerange.*actuatorfrcrange"
    ):
        g.Robot.from_mjcf(p)


def test_from_models_checks_that_the_two_models_agree():
    r = g.load_robot("panda")
    both = g.Robot.from_models(r.model, r.mj_model, name="mine", q0=r.q0)
    assert both.agreement.mass_matrix < 1e-10 and both.path is None
    heavier = copy.deepcopy(r.mj_model)
    heavier.body_mass[5] *= 1.5
    with pytest.raises(g.ModelError, match="Pinocchio and MuJoCo disagree"):
        g.Robot.from_models(r.model, heavier)
    with pytest.raises(g.ModelError, match=r"model must be a pinocchio\.Model"):
        g.Robot.from_models("panda.urdf", r.mj_model)  # type: ignore[arg-type]
    assert isinstance(r.model, pin.Model)


def test_stable_gain_table_names_the_light_wrist():
    r = g.Robot.from_mjcf(IIWA)
    rows = {row.what: row for row in stable_gain_table(r)}
    assert rows["joint joint7"].kd_max < 1.0 < rows["joint joint1"].kd_max
    assert "frame attachment_site (position)" in rows


# ------------------------------------------------------------------ the shipped arms run the paper's stack
CASES = [
    ("panda-static", "analytical", {}),
    ("panda-static", "qp", {"formulation": "wrench"}),
    ("panda-static", "qp", {"formulation": "dynamics"}),
    ("ur5-static", "analytical", {}),
    ("ur5-static", "qp", {"formulation": "wrench"}),
    ("ur5-static", "qp", {"formulation": "dynamics"}),
]


@pytest.mark.parametrize(
    ("scenario", "backend", "opts"), CASES, ids=[f"{c[0]}-{c[1]}-{c[2].get('formulation', '')}" for c in CASES]
)
def test_the_three_task_stack_runs_on_every_shipped_arm_and_backend(tmp_path, scenario, backend, opts):
    from gproj_qp.experiment import run_scenario

    sc = g.load_scenario(scenario)
    out = run_scenario(sc, backend, tmp_path / "run", figures=False, controller_options=opts)
    m = out.metrics
    assert m["fallback_cycles"] == 0 and not m["partial"]
    phases = {ph["label"]: ph for ph in m["phases"]}
    for ph in m["phases"][1:]:
        top = ph["top_tasks"]
        assert len(top) == 1
        assert ph["steady_state_error"][top[0]] < 2e-3, (ph["label"], ph["steady_state_error"])
    # the targets conflict: the task below the top one stays away from its target
    assert phases["ee > elbow > posture"]["steady_state_error"]["elbow"] > 0.05
    assert phases["elbow > ee > posture"]["steady_state_error"]["ee"] > 0.05
    if backend == "qp":
        assert m["max_torque_ratio"] <= 1.0 + 1e-6
        assert m["max_velocity_ratio"] <= 1.0 + 1e-6
        assert m["limit_exceedances"] == {"torque": {}, "velocity": {}}


def test_check_robot_command_reports_and_renders(tmp_path):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    out = tmp_path / "panda.png"
    p = subprocess.run(
        [GPROJ, "check-robot", str(ROOT / "robots" / "panda" / "panda.urdf"), "--out", str(out)],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "Pinocchio and MuJoCo agree at 12 random configurations" in p.stdout
    assert "tau_max: URDF effort" in p.stdout and "panda_hand_tcp" in p.stdout
    assert "joint panda_joint7" in p.stdout and "kd <" in p.stdout
    assert out.is_file() and out.stat().st_size > 10_000
    bad = subprocess.run(
        [GPROJ, "check-robot", str(tmp_path / "nope.urdf")],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120,
    )  # fmt: skip
    assert bad.returncode != 0 and "Traceback" not in bad.stderr and "does not exist" in bad.stderr
