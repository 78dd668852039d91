"""Tasks: Jacobians and drifts against finite differences, gains, trajectories."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import gproj_qp as g

H = 1e-6


def _step(robot, q, v, h):
    return pin.integrate(robot.model, q, h * v)


def _tasks(robot):
    R = pin.rpy.rpyToMatrix(0.1, -0.2, 0.3)
    return [
        g.PostureTask("posture", robot, kp=5.0, kd=0.01),
        g.PostureTask("wrist", robot, [0.1, -0.2], joints=["j5", "j6"], kp=5.0, kd=0.01),
        g.PositionTask("ee", robot, "ee", [0.5, 0.1, 0.4], kp=300.0, kd=80.0),
        g.PositionTask("ee_xz", robot, "ee", [0.5, 0.1, 0.4], axes="xz", kp=300.0, kd=80.0),
        g.PositionTask("elbow", robot, "elbow", [0.1, 0.0, 0.7], kp=300.0, kd=80.0),
        g.OrientationTask("ee_rot", robot, "ee", R, kp=50.0, kd=5.0),
        g.PoseTask("ee_pose", robot, "link6", [0.5, 0.0, 0.5], R, kp=[300, 300, 300, 50, 50, 50], kd=10.0),
    ]


def test_jacobians_match_finite_differences(robot, rng):
    for q in random_configurations(robot, rng, 8, margin=0.2):
        v = rng.normal(size=robot.nv)
        s0, s1, s_1 = robot.state(q, v), robot.state(_step(robot, q, v, H), v), robot.state(_step(robot, q, v, -H), v)
        for task in _tasks(robot):
            t0 = task.compute(s0, 0.0)
            e_p = task.compute(s1, 0.0).error
            e_m = task.compute(s_1, 0.0).error
            if isinstance(task, g.OrientationTask | g.PoseTask):
                # rotation part: compare rotations, not log errors (their derivative is not -J v away from 0)
                fid = task.frame_id
                Rp, Rm = s1.frame_rotation(fid), s_1.frame_rotation(fid)
                w_fd = pin.log3(Rp @ Rm.T) / (2 * H)
                Jw = t0.jacobian[-3:]
                np.testing.assert_allclose(Jw @ v, w_fd, atol=1e-6, err_msg=task.name)
                if isinstance(task, g.PoseTask):
                    np.testing.assert_allclose(-(t0.jacobian[:3] @ v), (e_p[:3] - e_m[:3]) / (2 * H), atol=1e-6)
            else:
                # constant targets: de/dt = -J dq
                np.testing.assert_allclose(-(t0.jacobian @ v), (e_p - e_m) / (2 * H), atol=1e-6, err_msg=task.name)
            # the error rate is the velocity error
            np.testing.assert_allclose(t0.error_rate, -(t0.jacobian @ v), atol=1e-12, err_msg=task.name)


def test_drifts_match_finite_differences(robot, rng):
    for q in random_configurations(robot, rng, 8, margin=0.2):
        v = rng.normal(size=robot.nv)
        s0 = robot.state(q, v)
        sp, sm = robot.state(_step(robot, q, v, H), v), robot.state(_step(robot, q, v, -H), v)
        for task in _tasks(robot):
            drift = task.compute(s0, 0.0, with_drift=True).drift
            Jp = task.compute(sp, 0.0).jacobian
            Jm = task.compute(sm, 0.0).jacobian
            np.testing.assert_allclose(drift, (Jp - Jm) @ v / (2 * H), atol=1e-5, err_msg=task.name)
            assert task.compute(s0, 0.0).drift is None


def test_position_task_errors_are_desired_minus_actual(robot):
    s = robot.state()
    task = g.PositionTask("ee", robot, "ee", [0.6, 0.0, 0.35], kp=300.0, kd=80.0)
    e = task.compute(s, 0.0).error
    np.testing.assert_allclose(e, np.array([0.6, 0.0, 0.35]) - s.frame_position(robot.frame_id("ee")), atol=1e-15)
    w = task.wrench(task.compute(s, 0.0))
    np.testing.assert_allclose(w, 300.0 * e, atol=1e-12)


def test_orientation_error_is_the_rotation_vector_to_the_target(robot):
    s = robot.state()
    R = s.frame_rotation(robot.frame_id("ee"))
    Rd = pin.exp3(np.array([0.0, 0.0, 0.3])) @ R  # 0.3 rad about world z
    task = g.OrientationTask("rot", robot, "ee", Rd, kp=1.0, kd=1.0)
    np.testing.assert_allclose(task.compute(s, 0.0).error, [0.0, 0.0, 0.3], atol=1e-12)
    q = pin.Quaternion(Rd)
    task_q = g.OrientationTask("rot", robot, "ee", [q.w, q.x, q.y, q.z], kp=1.0, kd=1.0)
    np.testing.assert_allclose(task_q.target_rotation, Rd, atol=1e-12)


def test_matrix_gains_and_feedforward(robot):
    s = robot.state()
    Kp = np.diag([100.0, 200.0, 300.0])
    task = g.PositionTask("ee", robot, "ee", [0.6, 0.1, 0.3], kp=Kp, kd=[1.0, 2.0, 3.0], wrench_feedforward=[0, 0, 5.0])
    t = task.compute(s, 0.0)
    np.testing.assert_allclose(task.wrench(t), Kp @ t.error + [0, 0, 5.0], atol=1e-12)


def test_gains_are_replaced_validated_and_never_mutated(robot):
    task = g.PositionTask("ee", robot, "ee", [0.6, 0.1, 0.3], kp=100.0, kd=10.0)
    first = task.kp
    task.kp = 250.0  # a number, a diagonal or a matrix: validated into a new Gain
    assert task.kp is not first and task.kp.value == 250.0 and first.value == 100.0
    task.kd = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(task.kd.matrix, np.diag([1.0, 2.0, 3.0]))
    task.wrench_feedforward = [0.0, 0.0, 2.0]
    t = task.compute(robot.state(), 0.0)
    np.testing.assert_allclose(task.wrench(t), 250.0 * t.error + task.kd.matrix @ t.error_rate + [0, 0, 2.0])
    with pytest.raises(g.GainError, match="task 'ee': kp must be > 0"):
        task.kp = -1.0
    with pytest.raises(g.GainError, match="immutable; assign a new gain"):
        task.kp.value = 5.0
    with pytest.raises(g.ShapeError, match="wrench_feedforward"):
        task.wrench_feedforward = [1.0, 2.0]
    assert task.kp.value == 250.0
    task.target = [0.5, 0.0, 0.4]  # a point becomes a ConstantTarget
    assert isinstance(task.target, g.ConstantTarget)
    with pytest.raises(g.ShapeError, match="task 'ee': target"):
        task.target = [0.5, 0.0]
    with pytest.raises(g.RangeError, match="the trajectory has dimension 2, the task needs 3"):
        task.target = g.MinimumJerk([0.0, 0.0], [1.0, 1.0], 0.0, 1.0)
    tool = g.OrientationTask("tool", robot, "ee", np.eye(3), kp=1.0, kd=0.1)
    tool.target_rotation = [1.0, 0.0, 0.0, 0.0]  # a unit quaternion (w, x, y, z)
    np.testing.assert_array_equal(tool.target_rotation, np.eye(3))
    with pytest.raises(g.InputError, match="task 'tool': target: the matrix is not a rotation"):
        tool.target_rotation = 2.0 * np.eye(3)


@pytest.mark.parametrize(
    ("kp", "message"),
    [
        (-1.0, "kp must be > 0, got -1.0"),
        (0.0, "kp must be > 0, got 0.0"),
        ([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "kp must be symmetric"),
        (np.diag([1.0, -1.0, 1.0]), "kp must be positive definite; its smallest eigenvalue is -1"),
        (np.eye(2), r"got shape \(2, 2\)"),
        (float("nan"), "kp must be finite"),
        ("stiff", "kp must be a number or a 3 x 3 matrix"),
    ],
)
def test_bad_gains_are_refused(robot, kp, message):
    with pytest.raises(g.GainError, match=message):
        g.PositionTask("ee", robot, "ee", [0.6, 0.0, 0.3], kp=kp, kd=1.0)


def test_other_bad_task_input(robot):
    with pytest.raises(g.GainError, match="kd must be >= 0"):
        g.PostureTask("p", robot, kp=1.0, kd=-0.1)
    with pytest.raises(g.GainError, match="give both accel_kp and accel_kd"):
        g.PostureTask("p", robot, kp=1.0, kd=0.1, accel_kp=4.0)
    with pytest.raises(g.UnknownFrameError, match="unknown frame 'hand'"):
        g.PositionTask("p", robot, "hand", [0, 0, 0], kp=1.0, kd=0.1)
    with pytest.raises(g.UnknownNameError, match="unknown joint 'j9'"):
        g.PostureTask("p", robot, joints=["j1", "j9"], kp=1.0, kd=0.1)
    with pytest.raises(g.InputError, match="axes must be distinct letters of 'xyz'"):
        g.PositionTask("p", robot, "ee", [0, 0, 0], axes="xw", kp=1.0, kd=0.1)
    with pytest.raises(g.ShapeError, match=r"target must have shape \(3,\)"):
        g.PositionTask("p", robot, "ee", [0, 0], kp=1.0, kd=0.1)
    with pytest.raises(g.InputError, match="not a rotation"):
        g.OrientationTask("r", robot, "ee", np.ones((3, 3)), kp=1.0, kd=0.1)
    t = g.PostureTask("p", robot, kp=1.0, kd=0.1)
    terms = t.compute(robot.state(), 0.0)
    with pytest.raises(g.GainError, match="no acceleration gains"):
        t.acceleration(terms)


def test_lemniscate_derivatives_are_exact():
    traj = g.Lemniscate([0.6, 0.0, 0.4], 0.1, 2 * math.pi)
    h = 1e-5
    for t in np.linspace(0.0, 7.0, 23):
        p, v, a = traj.sample(t)
        pp, vp, _ = traj.sample(t + h)
        pm, vm, _ = traj.sample(t - h)
        np.testing.assert_allclose(v, (pp - pm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(p[0], 0.6, atol=1e-15)  # stays in the y-z plane
    # period 2 pi, starts at center + a u, figure of eight through the centre
    np.testing.assert_allclose(traj.sample(0.0)[0], [0.6, 0.1, 0.4], atol=1e-15)
    np.testing.assert_allclose(traj.sample(2 * math.pi)[0], traj.sample(0.0)[0], atol=1e-12)
    np.testing.assert_allclose(traj.sample(math.pi / 2)[0], [0.6, 0.0, 0.4], atol=1e-12)


def test_minimum_jerk_is_smooth_point_to_point():
    traj = g.MinimumJerk([0.0, 0.0], [1.0, -2.0], t0=1.0, duration=2.0)
    np.testing.assert_allclose(traj.sample(0.0)[0], [0, 0])
    np.testing.assert_allclose(traj.sample(5.0)[0], [1, -2])
    np.testing.assert_allclose(traj.sample(2.0)[0], [0.5, -1.0])
    for t in (1.0, 3.0):
        np.testing.assert_allclose(traj.sample(t)[1], 0.0, atol=1e-12)
        np.testing.assert_allclose(traj.sample(t)[2], 0.0, atol=1e-12)
    h = 1e-6
    for t in np.linspace(1.1, 2.9, 7):
        np.testing.assert_allclose(
            traj.sample(t)[1], (traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h), atol=1e-6
        )


def test_trajectories_feed_the_task(robot):
    traj = g.Lemniscate([0.6, 0.0, 0.4], 0.1)
    task = g.PositionTask("ee", robot, "ee", traj, kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0)
    s = robot.state()
    t = task.compute(s, 1.0, with_drift=True)
    p, v, a = traj.sample(1.0)
    np.testing.assert_allclose(t.error_rate, v - 0.0, atol=1e-12)  # arm at rest
    np.testing.assert_allclose(task.acceleration(t), a + 100.0 * t.error + 20.0 * t.error_rate, atol=1e-12)
    np.testing.assert_allclose(task.desired(1.0), p)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_users_trajectory_of_the_wrong_shape_is_a_clear_error(compiled):
    """A user's Trajectory subclass is sampled every cycle (in Python, on either path): an
    answer that is not three vectors of its dimension is a ShapeError naming the task, not
    a numpy broadcast error, and never reaches the core (which reads the task's size)."""
    from gproj_qp.trajectories import Trajectory

    class Short(Trajectory):
        dim = 3

        def sample(self, t):
            return np.array([0.5, 0.0]), np.zeros(2), np.zeros(2)

    class NotATriple(Trajectory):
        dim = 3

        def sample(self, t):
            return np.zeros(3)

    class Fine(Trajectory):
        dim = 3

        def sample(self, t):
            return [0.5, 0.0, 0.6], (0.0, 0.0, 0.0), np.zeros(3)  # sequences: converted

    sc = g.load_scenario("icra2015-static")
    ctrl = sc.controller("analytical", compiled_cycle=compiled)
    if compiled:
        from conftest import require_core

        require_core()
        assert ctrl.compiled_cycle
    ee = sc.stack.tasks[1]
    ee.target = Fine()
    res = ctrl.compute(sc.robot.q0, np.zeros(7), 1.0)
    assert res.ok and ctrl.compiled_cycle == compiled
    for bad, match in ((Short(), r"shapes \(2,\), \(2,\), \(2,\)"), (NotATriple(), "must return \\(p, v, a\\)")):
        ee.target = bad
        with pytest.raises(g.ShapeError, match=rf"task 'ee': target: {type(bad).__name__}\.sample\(t\).*{match}"):
            ctrl.compute(sc.robot.q0, np.zeros(7), 1.0)
