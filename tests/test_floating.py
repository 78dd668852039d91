"""Floating-base robots: the shipped G1 and Go2, and the one conversion between MuJoCo's
and Pinocchio's free-joint conventions."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import gproj_qp as g


@pytest.fixture(scope="module")
def g1() -> g.Robot:
    return g.load_robot("g1")


@pytest.mark.parametrize(("name", "n", "mass"), [("g1", 29, 33.341), ("go2", 12, 16.085)])
def test_shipped_floating_robots_load_with_agreeing_models(name, n, mass):
    r = g.load_robot(name)
    assert r.floating and r.n_joints == n and r.nv == n + 6 and r.nq == n + 7
    assert r.mass == pytest.approx(mass, abs=1e-3)
    assert len(r.joint_names) == n and r.tau_max.shape == (n,) and r.q0.shape == (n + 7,)
    assert r.limit_sources["v_max"] == "URDF velocity" and np.all(np.isfinite(r.v_max))
    ag = r.agreement  # at random base poses, through the conversion
    assert ag.mass_matrix < 1e-10 and ag.gravity < 1e-10 and ag.frame_jacobian < 1e-12
    # the home pose stands on the floor: the lowest contact sphere touches z = 0
    m = r.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = r.plant_state(r.q0, np.zeros(r.nv))[0]
    mujoco.mj_forward(m, d)
    feet = [k for k in range(m.ngeom) if m.geom_contype[k] == 2]
    assert feet and all(m.geom_type[k] == int(mujoco.mjtGeom.mjGEOM_SPHERE) for k in feet)
    lowest = min(d.geom_xpos[k][2] - m.geom_size[k][0] for k in feet)
    assert abs(lowest) < 1e-6


def test_the_free_joint_conversion_matches_the_plant_at_any_base_pose(g1):
    """A body's velocity computed by MuJoCo from (qpos, qvel) equals Pinocchio's from (q, v):
    the quaternion orders and the base velocity frames are converted (at yaw 90 deg the
    unconverted velocity would be wrong), and back again."""
    r = g1
    rng = np.random.default_rng(1)
    m = r.mj_model
    d = mujoco.MjData(m)
    data = r.model.createData()
    for yaw in (0.0, np.pi / 2, 2.3):
        q = np.array(r.q0)
        quat = pin.Quaternion(pin.rpy.rpyToMatrix(0.1, -0.2, yaw))
        q[3:7] = quat.coeffs()  # x y z w
        v = rng.normal(size=r.nv)
        qpos, qvel = r.plant_state(q, v)
        assert np.allclose(qpos[3:7], [quat.w, quat.x, quat.y, quat.z])
        back = r.model_state(qpos, qvel)
        assert np.allclose(back[0], q) and np.allclose(back[1], v)
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(m, d)
        pin.forwardKinematics(r.model, data, q, v)
        pin.updateFramePlacements(r.model, data)
        for body in ("pelvis", "right_ankle_roll_link", "left_rubber_hand"):
            b = m.body(body).id
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(
                m, d, mujoco.mjtObj.mjOBJ_XBODY, b, vel, 0
            )  # [ang; lin] at the body frame, world axes
            fid = r.frame_id(body)
            pv = pin.getFrameVelocity(r.model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(vel[3:], pv.linear, atol=1e-10)
            np.testing.assert_allclose(vel[:3], pv.angular, atol=1e-10)
        # kinetic energy is a scalar: both models give the same
        M = pin.crba(r.model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        Mmj = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, Mmj)
        assert 0.5 * v @ M @ v == pytest.approx(0.5 * qvel @ Mmj @ qvel, rel=1e-12)


def test_fixed_base_conversion_is_the_identity(robot):
    q, v = np.arange(7.0), -np.arange(7.0)
    assert np.array_equal(robot.model_state(q, v)[0], q) and np.array_equal(robot.plant_state(q, v)[1], v)
    assert not robot.floating and np.array_equal(robot.joint_v_index, np.arange(7))


@pytest.mark.parametrize("name", ["g1", "go2"])
def test_every_link_of_a_floating_plant_lands_on_the_floor_and_only_the_feet_touch_it_standing(name):
    """The plant's links without collision geometry get a box (their visual meshes' bounds)
    that touches the floor only: standing at home, the feet alone touch it; a G1 that cannot
    hold itself (torque limits x0.01) lands on its links instead of sinking through the
    floor (its base went to -0.5 m)."""
    robot = g.load_robot(name)
    m = robot.mj_model
    boxes = [i for i in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "").endswith("_box")]
    assert len(boxes) >= 7 and all(m.geom_contype[i] == 4 and m.geom_conaffinity[i] == 1 for i in boxes)
    assert all(m.geom_rgba[i][3] == 0.0 for i in boxes)  # not drawn
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = robot.plant_state(robot.q0, np.zeros(robot.nv))
    mujoco.mj_forward(m, d)
    assert not {int(d.contact[i].geom1) for i in range(d.ncon)} & set(boxes)
    assert not {int(d.contact[i].geom2) for i in range(d.ncon)} & set(boxes)
    if name == "g1":
        sc = g.load_scenario("g1-foot-switch")
        res = sc.simulation(sc.controller("qp", torque_limit_scale=0.01, solver_budget=None)).run(2.5)
        z = res.log["q"][:, 2]
        assert z.min() > 0.04  # [m]: the pelvis on the floor
        assert z[-1] < 0.3  # (it did fall)
