"""The compiled control cycle (gproj_qp/native/cycle.c): its serial-chain model equals
Pinocchio, and the whole cycle gives the Python path's torques, errors and statuses."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import gproj_qp as g
from gproj_qp import native
from gproj_qp.controllers.compiled import CompiledModel, model_unsupported_reason, unsupported_reason
from gproj_qp.controllers.qp_controller import LinearConstraint
from gproj_qp.scenario import load_scenario

pytestmark = pytest.mark.skipif(not native.available(), reason="no C compiler: the native kernels are not built")


def _lib():
    return native.load()


@pytest.fixture
def scenario():
    return load_scenario("icra2015-static")


def test_compiled_model_equals_pinocchio_on_the_lwr(robot, rng):
    cm = CompiledModel(robot.model, _lib(), dynamics=True)
    data = robot.model.createData()
    for q in random_configurations(robot, rng, 25, margin=0.0):
        dq = rng.normal(0.0, 2.0, robot.nv)
        cm.update(q, dq)
        pin.computeAllTerms(robot.model, data, q, dq)
        np.testing.assert_allclose(cm.g, data.g, rtol=0, atol=1e-11)
        np.testing.assert_allclose(cm.M, data.M, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cm.h, data.nle, rtol=0, atol=1e-11)
        for k in range(robot.nv):  # joint frames
            np.testing.assert_allclose(cm.R[k], data.oMi[k + 1].rotation, atol=1e-14)
            np.testing.assert_allclose(cm.o[k], data.oMi[k + 1].translation, atol=1e-14)


def _synthetic_chain(rng: np.random.Generator) -> pin.Model:
    """Every supported joint type, tilted placements, off-centre inertias, armature."""
    model = pin.Model()
    model.name = "synthetic"
    joints = [
        pin.JointModelRX(),
        pin.JointModelPY(),
        pin.JointModelRevoluteUnaligned(*(np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5]))),
        pin.JointModelRZ(),
        pin.JointModelPrismaticUnaligned(*(np.array([0.3, 0.4, -1.0]) / np.linalg.norm([0.3, 0.4, -1.0]))),
        pin.JointModelRY(),
        pin.JointModelPX(),
        pin.JointModelPZ(),
    ]
    parent = 0
    for k, jm in enumerate(joints):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(0.0, 0.2, 3))
        parent = model.addJoint(parent, jm, placement, f"j{k}")
        A = rng.normal(size=(3, 3))
        inertia = pin.Inertia(float(rng.uniform(0.5, 3.0)), rng.normal(0.0, 0.1, 3), A @ A.T + 0.1 * np.eye(3))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    model.armature = rng.uniform(0.0, 0.2, model.nv)
    return model


def test_compiled_model_equals_pinocchio_on_every_joint_type(rng):
    model = _synthetic_chain(rng)
    assert model_unsupported_reason(model) is None
    data = model.createData()
    cm = CompiledModel(model, _lib(), dynamics=True)
    for _ in range(25):
        q = rng.uniform(-2.0, 2.0, model.nv)
        dq = rng.normal(0.0, 2.0, model.nv)
        cm.update(q, dq)
        pin.computeAllTerms(model, data, q, dq)
        np.testing.assert_allclose(cm.g, data.g, rtol=0, atol=1e-10)
        np.testing.assert_allclose(cm.M, data.M, rtol=0, atol=1e-11)
        np.testing.assert_allclose(cm.h, data.nle, rtol=0, atol=1e-10)
    gravity_only = CompiledModel(model, _lib(), dynamics=False)
    gravity_only.update(q, dq)
    np.testing.assert_allclose(gravity_only.g, data.g, rtol=0, atol=1e-10)


def test_models_the_compiled_cycle_cannot_represent_are_named():
    branched = pin.Model()
    a = branched.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    branched.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "b")
    branched.addJoint(a, pin.JointModelRZ(), pin.SE3.Identity(), "c")
    assert "not a serial chain" in model_unsupported_reason(branched)
    spherical = pin.Model()
    spherical.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    assert "more than one degree of freedom" in model_unsupported_reason(spherical)
    with pytest.raises(g.ModelError, match="cannot represent"):
        CompiledModel(spherical, _lib(), dynamics=False)


def _pair(backend: str, sc, **opts):
    fast = sc.controller(backend, **opts)  # with the scenario's options (its torque limits)
    ref = sc.controller(backend, compiled_cycle=False, **opts)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    assert not ref.compiled_cycle
    return fast, ref


def _assert_same(a: g.ControlResult, b: g.ControlResult, atol: float = 1e-10) -> None:
    assert a.status == b.status and a.fallback == b.fallback
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=atol)
    for x, y in zip(a.task_errors, b.task_errors, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    for x, y in zip(a.task_commands, b.task_commands, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=atol)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    if b.ddq is not None:
        np.testing.assert_allclose(a.ddq, b.ddq, rtol=0, atol=1e-8)


@pytest.mark.parametrize(
    ("scenario", "backend", "opts"),
    [
        ("icra2015-static", "analytical", {}),
        ("icra2015-static", "qp", {}),
        ("icra2015-lemniscate", "analytical", {}),  # a moving target, sampled every cycle
        ("icra2015-tight-limits", "qp", {}),  # torque limits bind: the QP is solved
        ("icra2015-tight-limits", "qp", {"skip_solve_when_feasible": False}),
        ("joint-limit", "qp", {}),  # the joint bounds bind
        ("icra2015-lemniscate", "qp", {"formulation": "dynamics"}),  # target acceleration, drifts
        ("icra2015-tight-limits", "qp", {"formulation": "dynamics"}),
        ("joint-limit", "qp", {"formulation": "dynamics"}),
    ],
)
def test_compiled_cycle_gives_the_python_path_along_a_closed_loop_run(scenario, backend, opts):
    sc = load_scenario(scenario)
    fast, ref = _pair(backend, sc, **opts)
    seconds = 20.0 if scenario == "icra2015-tight-limits" else 9.0  # its limits bind from the second swap on
    log = sc.simulation(sc.controller(backend, **opts)).run(seconds).log
    solved = 0
    for q, dq, t in zip(log["q"][::5], log["dq"][::5], log["t"][::5], strict=True):
        a, b = fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t))
        _assert_same(a, b, atol=1e-8 if a.status == "ok" and backend == "qp" else 1e-10)
        solved += a.status == "ok" and backend == "qp"
    if scenario in ("icra2015-tight-limits", "joint-limit"):
        assert solved > 0  # the constrained cycles were exercised
    if backend == "qp":
        assert fast.solves == ref.solves


def test_compiled_cycle_sees_gains_and_targets_replaced_on_the_tasks(robot):
    stack = g.TaskStack(
        [
            g.PostureTask("posture", robot, kp=5.0, kd=0.5, joints=["j2", "j4", "j6"]),
            g.PositionTask("ee", robot, "ee", [0.5, 0.1, 0.5], axes="xz", kp=[200.0, 300.0], kd=40.0),
            g.PositionTask("elbow", robot, "elbow", [0.1, 0.2, 0.6], kp=100.0, kd=10.0, wrench_feedforward=[1, 2, 3]),
        ],
        priority="ee > elbow > posture",
    )
    fast = g.AnalyticalController(robot, stack)
    ref = g.AnalyticalController(robot, stack, compiled_cycle=False)
    assert fast.compiled_cycle
    q, dq = robot.q0 + 0.2, np.full(robot.nv, 0.1)
    _assert_same(fast.compute(q, dq, 0.0), ref.compute(q, dq, 0.0))
    stack["ee"].kp = g.Gain([[250.0, 20.0], [20.0, 120.0]], 2, "kp", definite=True)
    stack["elbow"].target = g.MinimumJerk([0.1, 0.2, 0.6], [0.2, 0.1, 0.5], 0.0, 2.0)
    stack["posture"].wrench_feedforward = np.array([0.5, -0.5, 0.25])
    for t in (0.3, 1.0, 1.7):
        _assert_same(fast.compute(q, dq, t), ref.compute(q, dq, t))
    assert np.abs(fast.compute(q, dq, 1.0).tau - fast.compute(q, dq, 0.3).tau).max() > 1e-3


def test_compiled_cycle_faults_like_the_python_path(scenario, robot):
    fast, ref = _pair("qp", scenario)
    q = robot.q0.copy()
    bad = q.copy()
    bad[2] = np.nan
    a, b = fast.compute(bad, np.zeros(7), 1.0), ref.compute(bad, np.zeros(7), 1.0)
    assert a.fallback and a.status == b.status == "non-finite state"
    np.testing.assert_array_equal(a.tau, b.tau)

    class Unreachable(g.Trajectory):
        dim = 3

        def sample(self, t):
            return np.array([np.inf, 0.0, 0.5]), np.zeros(3), np.zeros(3)

    scenario.stack["ee"].target = Unreachable()
    a, b = fast.compute(q, np.zeros(7), 1.0), ref.compute(q, np.zeros(7), 1.0)
    assert a.fallback and a.status == b.status == "non-finite task" and "'ee'" in a.message
    assert np.all(np.isfinite(a.tau))


def _frame_stack(robot):
    """Pose, orientation and position tasks (a moving target, an axis subset), a posture."""
    gains = {"accel_kp": 25.0, "accel_kd": 10.0}
    R0 = robot.state().frame_rotation(robot.frame_id("ee"))
    Rd = pin.exp3(np.array([0.3, -0.2, 0.1])) @ R0
    move = g.MinimumJerk([0.5, 0.0, 0.5], [0.45, 0.1, 0.55], 0.0, 1.5)
    stack = g.TaskStack(
        [
            g.PoseTask("pose", robot, "ee", move, Rd, kp=[300] * 3 + [20] * 3, kd=[60] * 3 + [2] * 3, **gains),
            g.OrientationTask("tilt", robot, "link6", pin.exp3(np.array([0.0, 0.4, 0.0])), kp=10.0, kd=1.0, **gains),
            g.PositionTask("elbow", robot, "elbow", [0.05, 0.05, 0.65], axes="xz", kp=200.0, kd=30.0, **gains),
            g.PostureTask("posture", robot, kp=5.0, kd=0.5, **gains),
        ],
        priority="pose > tilt > elbow > posture",
    )
    stack.transition_to("tilt > pose > elbow > posture", start=1.0, duration=0.5)
    return stack


@pytest.mark.parametrize(("backend", "opts"), [("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})])
def test_compiled_cycle_with_pose_and_orientation_tasks_gives_the_python_path(robot, backend, opts):
    stack = _frame_stack(robot)
    fast = g.make_controller(backend, robot, stack, **opts)
    ref = g.make_controller(backend, robot, stack, compiled_cycle=False, **opts)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    log = g.Simulation(g.make_controller(backend, robot, stack, **opts)).run(2.0).log
    for q, dq, t in zip(log["q"][::10], log["dq"][::10], log["t"][::10], strict=True):
        a, b = fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t))
        # where a limit binds, both solve a QP (equal to rounding) to the solver's tolerance
        _assert_same(a, b, atol=1e-6 if a.status == "ok" and backend == "qp" else 1e-10)
    # an orientation error near pi takes the diagonal branch of the logarithm
    R6 = robot.state().frame_rotation(robot.frame_id("link6"))
    stack["tilt"].target_rotation = pin.exp3(np.array([0.0, 0.0, np.pi - 1e-3])) @ R6
    q0, dq0 = robot.q0.copy(), np.zeros(robot.nv)
    a, b = fast.compute(q0, dq0, 0.5), ref.compute(q0, dq0, 0.5)
    _assert_same(a, b, atol=1e-8)
    assert abs(np.linalg.norm(a.task_errors[1]) - (np.pi - 1e-3)) < 1e-9


def test_compiled_cycle_says_why_it_does_not_run(robot, scenario):
    class Custom(g.PositionTask):  # a subclass may compute anything: the Python path runs it
        pass

    stack = g.TaskStack(
        [
            g.PostureTask("posture", robot, kp=5.0, kd=0.5),
            Custom("tool", robot, "ee", [0.5, 0.0, 0.5], kp=5.0, kd=1.0),
        ],
        priority="tool > posture",
    )
    ctrl = g.AnalyticalController(robot, stack)
    assert not ctrl.compiled_cycle and "is a Custom" in ctrl.compiled_cycle_reason
    assert "Custom" in unsupported_reason(robot, stack)
    with pytest.raises(g.InputError, match=r"compiled_cycle=True.*Custom"):
        g.AnalyticalController(robot, stack, compiled_cycle=True)
    damped = g.QPController(robot, scenario.stack, formulation="dynamics", task_damping=0.5)
    assert not damped.compiled_cycle and "task_damping" in damped.compiled_cycle_reason
    assert g.QPController(robot, scenario.stack, formulation="dynamics").compiled_cycle
    constrained = g.QPController(
        robot, scenario.stack, constraints=[LinearConstraint.make("cap", "tau", np.eye(7)[[3]], -np.inf, 5.0, 7)]
    )
    assert not constrained.compiled_cycle and "user constraints" in constrained.compiled_cycle_reason
    numpy_path = g.QPController(robot, scenario.stack, kernels="numpy")
    assert not numpy_path.compiled_cycle and "native kernels" in numpy_path.compiled_cycle_reason
    with pytest.raises(g.InputError, match="compiled_cycle must be"):
        g.AnalyticalController(robot, scenario.stack, compiled_cycle="yes")
