"""The LWR 4+ model: Pinocchio (controller model) and MuJoCo (plant) agree, and the file
carries the facts' limits."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import gproj_qp as g

DEG = np.pi / 180.0


def test_limits_equal_the_facts_table(robot):
    np.testing.assert_allclose(robot.q_max, np.array([170, 120, 170, 120, 170, 120, 170]) * DEG, atol=1e-7)
    np.testing.assert_allclose(robot.q_min, -robot.q_max)
    np.testing.assert_allclose(robot.v_max, np.array([110, 110, 128, 128, 204, 184, 184]) * DEG, atol=1e-7)
    np.testing.assert_array_equal(robot.tau_max, [176, 176, 100, 100, 100, 38, 38])
    np.testing.assert_allclose(robot.q0, np.array([0, -40, 0, 80, 0, -60, 0]) * DEG, atol=1e-7)
    assert robot.nq == robot.nv == 7
    assert robot.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6", "j7")
    assert robot.dt == pytest.approx(1e-3)


def test_limit_arrays_are_read_only(robot):
    with pytest.raises(ValueError, match="read-only"):
        robot.tau_max[0] = 1.0


def test_kinematics_at_home_match_the_facts(robot):
    s = robot.state(robot.q0)
    np.testing.assert_allclose(s.frame_position(robot.frame_id("elbow")), [0.2571, 0.0, 0.6169], atol=1e-4)
    np.testing.assert_allclose(s.frame_position(robot.frame_id("ee")), [0.5949, 0.0, 0.3439], atol=1e-4)
    # the flange points straight down: its z axis is -z of the world
    np.testing.assert_allclose(s.frame_rotation(robot.frame_id("ee"))[:, 2], [0, 0, -1], atol=1e-7)
    assert np.max(np.abs(s.gravity)) <= 30.0


def test_inertials_total_mass(robot):
    masses = [robot.model.inertias[j].mass for j in range(1, robot.model.njoints)]
    assert sum(masses) == pytest.approx(12.4, abs=0.05)


def _mujoco_terms(robot, q, v):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    d.qvel[:] = v
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    bias = d.qfrc_bias.copy()  # C(q, v) v + g(q)
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    grav = d.qfrc_bias.copy()
    sites = {}
    for name in ("ee", "elbow"):
        jp = np.zeros((3, m.nv))
        jr = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, m.site(name).id)
        sites[name] = (d.site_xpos[m.site(name).id].copy(), d.site_xmat[m.site(name).id].reshape(3, 3).copy(), jp, jr)
    return M, bias, grav, sites


def test_pinocchio_and_mujoco_agree(robot, rng):
    for q in random_configurations(robot, rng, 25):
        v = rng.normal(0.0, 1.0, robot.nv)
        M, bias, grav, sites = _mujoco_terms(robot, q, v)
        s = robot.state(q, v)
        np.testing.assert_allclose(s.mass_matrix, M, atol=1e-9)
        np.testing.assert_allclose(s.nonlinear_effects, bias, atol=1e-9)
        np.testing.assert_allclose(s.gravity, grav, atol=1e-9)
        for name, (pos, rot, jp, jr) in sites.items():
            fid = robot.frame_id(name)
            np.testing.assert_allclose(s.frame_position(fid), pos, atol=1e-9)
            np.testing.assert_allclose(s.frame_rotation(fid), rot, atol=1e-9)
            J = s.frame_jacobian(fid)
            np.testing.assert_allclose(J[:3], jp, atol=1e-9)
            np.testing.assert_allclose(J[3:], jr, atol=1e-9)


def test_mass_matrix_symmetric_positive_definite(robot, rng):
    for q in random_configurations(robot, rng, 20):
        M = robot.state(q).mass_matrix
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0.0


@pytest.mark.parametrize("order", ["g first", "M first", "frames only, then h"])
def test_lazy_dynamics_state_equals_the_eager_one(robot, rng, order):
    """RobotState(dynamics=False) runs the kinematics in update() and M, h, g on request:
    whatever is asked first, every quantity equals the one-pass state's, cycle after cycle."""
    from gproj_qp.state import RobotState

    eager, lazy = RobotState(robot), RobotState(robot, dynamics=False)
    fid = robot.frame_id("ee")
    for q in random_configurations(robot, rng, 6):
        v = rng.normal(size=robot.nv)
        eager.update(q, v)
        lazy.update(q, v)
        np.testing.assert_array_equal(lazy.frame_jacobian(fid), eager.frame_jacobian(fid))
        np.testing.assert_array_equal(lazy.frame_position(fid), eager.frame_position(fid))
        if order == "g first":
            np.testing.assert_allclose(lazy.gravity, eager.gravity, rtol=0, atol=1e-12)
        if order == "M first":
            np.testing.assert_array_equal(lazy.mass_matrix, eager.mass_matrix)
        np.testing.assert_array_equal(lazy.nonlinear_effects, eager.nonlinear_effects)
        np.testing.assert_array_equal(lazy.mass_matrix, eager.mass_matrix)
        np.testing.assert_allclose(lazy.gravity, eager.gravity, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(lazy.frame_jacobian(fid), eager.frame_jacobian(fid))
        np.testing.assert_array_equal(lazy.frame_drift(fid), eager.frame_drift(fid))


def test_coriolis_term_is_velocity_quadratic(robot, rng):
    # C(q, v) v - g is quadratic in v: doubling v multiplies it by 4
    q = random_configurations(robot, rng, 1)[0]
    v = rng.normal(size=robot.nv)
    c1 = robot.state(q, v).nonlinear_effects - robot.state(q).gravity
    c2 = robot.state(q, 2 * v).nonlinear_effects - robot.state(q).gravity
    np.testing.assert_allclose(c2, 4 * c1, atol=1e-9)


def test_elbow_position_jacobian_has_rank_two(robot, rng):
    fid = robot.frame_id("elbow")
    for q in random_configurations(robot, rng, 20, margin=0.2):
        J = robot.state(q).frame_jacobian(fid)[:3]
        s = np.linalg.svd(J, compute_uv=False)
        assert np.linalg.matrix_rank(J, tol=1e-9) == 2
        np.testing.assert_allclose(s[:2], sorted([0.4, 0.4 * abs(np.sin(q[1]))], reverse=True), atol=1e-9)
        # only q1 and q2 move the elbow
        np.testing.assert_allclose(J[:, 2:], 0.0, atol=1e-12)


def test_gravity_hold_at_home_drifts_less_than_a_microradian(robot):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.q0
    mujoco.mj_forward(m, d)
    s = g.RobotState(robot)
    for _ in range(2000):  # 2 s at 1 ms
        s.update(d.qpos, d.qvel)
        d.ctrl[:] = s.gravity
        mujoco.mj_step(m, d)
    assert np.max(np.abs(d.qpos - robot.q0)) < 1e-6


def test_frame_lookup_lists_valid_names(robot):
    with pytest.raises(g.UnknownFrameError) as err:
        robot.frame_id("flange")
    msg = str(err.value)
    assert "unknown frame 'flange'" in msg
    assert "'ee'" in msg
    assert "'elbow'" in msg
    assert robot.frame("ee").kind == "site"


def test_unknown_robot_lists_shipped_robots():
    with pytest.raises(g.UnknownRobotError, match=r"unknown robot 'kuka'.*'lwr4'"):
        g.load_robot("kuka")


def test_from_mjcf_reads_any_path(robot):
    again = g.Robot.from_mjcf(robot.path)
    assert again.nv == 7
    assert again.name == "lwr4"


def test_from_mjcf_accepts_a_free_joint_at_the_root_only(tmp_path):
    body = '<inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>'
    path = tmp_path / "floating.xml"
    path.write_text(f'<mujoco><worldbody><body name="b"><freejoint/>{body}</body></worldbody></mujoco>')
    r = g.Robot.from_mjcf(path)  # a floating rigid body: no actuated joint
    assert r.floating and r.nq == 7 and r.nv == 6 and r.n_joints == 0
    nested = tmp_path / "nested.xml"
    nested.write_text(
        f'<mujoco><worldbody><body name="a"><joint name="j" axis="0 0 1" range="-1 1" actuatorfrcrange="-5 5"/>{body}'
        f'<body name="b"><joint name="ball" type="ball"/>{body}</body></body></worldbody>'
        '<actuator><motor joint="j" ctrlrange="-5 5"/></actuator></mujoco>'
    )
    with pytest.raises(g.ModelError, match="only hinge and slide joints are supported below the root"):
        g.Robot.from_mjcf(nested)


def test_from_mjcf_rejects_a_moved_root_body(tmp_path):
    path = tmp_path / "moved.xml"
    path.write_text(
        """<mujoco><worldbody><body name="base" pos="0 0 0.5"><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
        <body name="l1"><joint name="j" axis="0 0 1" range="-1 1" actuatorfrcrange="-5 5"/>
        <inertial pos="0 0 0.1" mass="1" diaginertia="0.1 0.1 0.1"/></body></body></worldbody>
        <actuator><motor joint="j" ctrlrange="-5 5"/></actuator></mujoco>"""
    )
    with pytest.raises(g.ModelError, match="identity pose"):
        g.Robot.from_mjcf(path)


def test_from_mjcf_without_velocity_limits_warns_and_is_unbounded(tmp_path, caplog):
    path = tmp_path / "one.xml"
    path.write_text(
        """<mujoco><compiler angle="radian"/><worldbody>
        <body name="base"><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
        <body name="l1"><joint name="j" axis="0 0 1" range="-1 1" actuatorfrcrange="-5 5"/>
        <inertial pos="0 0 0.1" mass="1" diaginertia="0.1 0.1 0.1"/></body></body></worldbody>
        <actuator><motor joint="j" ctrlrange="-5 5"/></actuator></mujoco>"""
    )
    r = g.Robot.from_mjcf(path)
    assert np.isinf(r.v_max).all()
    assert r.tau_max[0] == 5.0
    assert "gives no joint velocity limits" in caplog.text


def test_everything_in_all_resolves():
    for name in g.__all__:
        assert getattr(g, name) is not None, name
    import gproj_qp.controllers as c

    for name in c.__all__:
        assert getattr(c, name) is not None, name


def test_installed_package_finds_its_robot_from_another_directory(tmp_path):
    code = "import gproj_qp as g; r = g.load_robot('lwr4'); print(r.nv, r.tau_max.astype(int).tolist())"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "7 [176, 176, 100, 100, 100, 38, 38]"


def test_model_file_states_damping_and_armature_choice(robot):
    text = Path(robot.path).read_text()
    assert "Joint damping D" in text
    assert "Armature" in text
    np.testing.assert_array_equal(robot.damping, robot.model.damping)
    assert np.all(robot.damping > 0)
    assert np.all(pin.neutral(robot.model) == 0.0)


def test_generated_urdf_gives_the_same_pinocchio_model(robot, rng, tmp_path):
    from gproj_qp.urdf import mjcf_to_urdf

    text = mjcf_to_urdf(robot)
    shipped = Path(robot.path).with_suffix(".urdf")
    # the same text up to the last digits of its numbers (an inertia's principal axes come
    # from an eigendecomposition, whose last bits vary with numpy's LAPACK)
    number = re.compile(r"-?\d+\.?\d*(?:e-?\d+)?")
    old, new = shipped.read_text(), text
    stale = "robots/lwr4/lwr4.urdf is stale: run gproj-qp urdf lwr4 --out robots/lwr4/lwr4.urdf"
    assert number.sub("#", old) == number.sub("#", new), stale
    np.testing.assert_allclose(
        [float(x) for x in number.findall(old)],
        [float(x) for x in number.findall(new)],
        rtol=1e-12,
        atol=1e-12,
        err_msg=stale,
    )
    path = tmp_path / "lwr4.urdf"
    path.write_text(text)
    mu = pin.buildModelFromUrdf(str(path))
    assert [mu.names[i] for i in range(1, mu.njoints)] == list(robot.joint_names)
    np.testing.assert_array_equal(mu.lowerPositionLimit, robot.q_min)
    np.testing.assert_array_equal(mu.upperPositionLimit, robot.q_max)
    np.testing.assert_array_equal(mu.effortLimit, robot.tau_max)
    np.testing.assert_array_equal(mu.velocityLimit, robot.v_max)
    np.testing.assert_array_equal(mu.damping, robot.damping)
    du, dm = mu.createData(), robot.model.createData()
    for q in random_configurations(robot, rng, 20):
        v, a = rng.normal(size=7), rng.normal(size=7)
        np.testing.assert_allclose(pin.crba(mu, du, q), pin.crba(robot.model, dm, q), atol=1e-12)
        np.testing.assert_allclose(pin.rnea(mu, du, q, v, a), pin.rnea(robot.model, dm, q, v, a), atol=1e-11)
        pin.framesForwardKinematics(mu, du, q)
        pin.framesForwardKinematics(robot.model, dm, q)
        for f in ("ee", "elbow"):
            np.testing.assert_allclose(
                du.oMf[mu.getFrameId(f)].homogeneous, dm.oMf[robot.model.getFrameId(f)].homogeneous, atol=1e-12
            )


# ---------------------------------------------------------------- model files sized before parsing
_INERTIAL = '<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'


def _chain_urdf(n: int, *, star: bool = False) -> str:
    """n links, each on a revolute joint to the previous one (or all to the first: a star)."""
    out = ['<?xml version="1.0"?>', '<robot name="chain">', f'<link name="l0">{_INERTIAL}</link>']
    for k in range(1, n):
        parent = 0 if star else k - 1
        out.append(f'<link name="l{k}">{_INERTIAL}</link>')
        out.append(
            f'<joint name="j{k}" type="revolute"><parent link="l{parent}"/><child link="l{k}"/>'
            '<origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>'
        )
    return "\n".join([*out, "</robot>"])


def test_a_10000_link_urdf_is_refused_at_once_not_a_crash(tmp_path):
    # Pinocchio's parser crashed the process on it (SIGSEGV): the check runs in a child
    p = tmp_path / "chain.urdf"
    p.write_text(_chain_urdf(10_000))
    code = (
        "import sys, time, gproj_qp as g\n"
        "t0 = time.perf_counter()\n"
        "try:\n"
        f"    g.Robot.from_urdf({str(p)!r})\n"
        "except g.ModelError as exc:\n"
        "    print(f'{time.perf_counter() - t0:.3f}', exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    seconds, _, message = out.stdout.strip().partition(" ")
    assert "10,000 links (URDF links or MJCF bodies), more than the limit of 500" in message
    assert 'GPROJ_QP_MODEL_LIMITS="links=10000"' in message and str(p) in message
    assert float(seconds) < 1.0  # the brief's bound: streamed and counted, never parsed


def _mjcf(body: str) -> str:
    return f'<mujoco model="m"><worldbody>{body}</worldbody></mujoco>'


def _nested_bodies(n: int) -> str:
    return "".join(f'<body name="b{k}"><geom size="0.1" mass="1"/>' for k in range(n)) + "</body>" * n


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("star.urdf", _chain_urdf(202, star=True), r"201 moving joints, more than the limit of 200"),
        ("deep.xml", _mjcf(_nested_bodies(201)), r"a depth of 201 links from the root .* limit of 200"),
        (
            "many.xml",
            _mjcf("".join(f'<body name="b{k}"><geom size="0.1"/></body>' for k in range(150)))
            .replace("<worldbody>", '<worldbody><replicate count="4" offset="1 0 0">')
            .replace("</worldbody>", "</replicate></worldbody>"),
            r"600 links .* limit of 500",  # <replicate> copies counted
        ),
        ("big.urdf", _chain_urdf(3) + "<!--" + "x" * 5_000_001 + "-->", r"5,000,\d+ bytes of XML .* 5,000,000"),
        ("bomb.urdf", '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><robot name="r"/>', r"XML entities"),
        ("broken.urdf", "<robot><link></robot>", r"not valid XML"),
    ],
)
def test_model_files_past_the_stated_limits_are_refused(tmp_path, name, text, message):
    from gproj_qp.model_size import size_model_file

    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(g.ModelError, match=message):
        size_model_file(p)
    with pytest.raises(g.ModelError, match=message):  # before either parser reads it
        g.Robot.from_file(p)


def test_model_size_limits_are_stated_and_can_be_raised(tmp_path, monkeypatch):
    from gproj_qp import model_size as ms

    assert ms.ModelLimits(bytes=5_000_000, links=500, joints=200, depth=200) == ms.DEFAULT_LIMITS
    from gproj_qp.resources import robots_dir

    sizes = {r: ms.size_model_file(robots_dir() / r / f"{r}.urdf") for r in ("lwr4", "g1", "go2")}
    assert (sizes["g1"].links, sizes["g1"].joints, sizes["g1"].depth) == (43, 29, 13)
    assert sizes["lwr4"].joints == 7 and sizes["go2"].joints == 12
    p = tmp_path / "star.urdf"
    p.write_text(_chain_urdf(202, star=True))
    assert ms.size_model_file(p, {"joints": 300}).joints == 201  # raised by the caller
    monkeypatch.setenv(ms.LIMITS_ENV, "joints=300, depth=400")
    assert ms.model_limits() == ms.ModelLimits(joints=300, depth=400)
    assert ms.size_model_file(p).links == 202  # raised by the environment
    inc = tmp_path / "part.xml"
    inc.write_text(f"<mujoco>{_nested_bodies(3)}</mujoco>")
    main = tmp_path / "main.xml"
    main.write_text(_mjcf('<body name="root"><include file="part.xml"/></body>'))
    assert ms.size_model_file(main) == ms.ModelSize(main.stat().st_size + inc.stat().st_size, 4, 0, 4, 2)
    monkeypatch.setenv(ms.LIMITS_ENV, "links=lots")
    with pytest.raises(g.ModelError, match=r"GPROJ_QP_MODEL_LIMITS links must be a whole number >= 1, got 'lots'"):
        ms.size_model_file(p)
    monkeypatch.setenv(ms.LIMITS_ENV, "legs=4")
    with pytest.raises(g.ModelError, match=r"<limit> one of \['bytes', 'links', 'joints', 'depth'\], got 'legs=4'"):
        ms.size_model_file(p)
