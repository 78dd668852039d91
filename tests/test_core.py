"""The compiled core (gproj_qp._core, C++ on Pinocchio and ProxQP, built at install): it
is built where it should be, refuses a mismatched Pinocchio, and its whole cycle gives the
reference implementation's torques, errors and statuses along closed-loop runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import core_expected, require_core

import gproj_qp as g
from gproj_qp import core
from gproj_qp.controllers.compiled import unsupported_reason
from gproj_qp.controllers.qp_controller import LinearConstraint
from gproj_qp.controllers.solvers import make_solver
from gproj_qp.scenario import load_scenario

DATA = Path(__file__).with_name("data")


def test_the_compiled_core_is_built_where_it_should_be():
    """In CI, or wherever a C++ compiler works, a core that did not build fails the suite
    (a pure-Python install would otherwise pass every test on the reference path)."""
    why = core_expected()
    if why is None:
        pytest.skip(
            f"the compiled core is not expected here (not CI, and no C++ compiler or disabled): {core.status()}"
        )
    assert core.available(), f"the compiled core should be in use ({why}) but is not: {core.status()}"
    assert "compiled core in use" in core.status()


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"CI": "true", "GPROJ_QP_NATIVE": "0"}, "GPROJ_QP_NATIVE=0 must not be set: unset it"),
        ({"CI": "1", "GPROJ_QP_NATIVE": "off"}, "GPROJ_QP_NATIVE=0 must not be set: unset it"),
    ],
)
def test_ci_without_the_core_fails_the_suite_whatever_disables_it(env, message):
    """CI=true GPROJ_QP_NATIVE=0 skipped the "core must be built in CI" test (and every test
    of the core): the suite passed on the reference path alone. It fails now, saying why."""
    test = "tests/test_core.py::test_the_compiled_core_is_built_where_it_should_be"
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA", test],
        capture_output=True, text=True, env=dict(os.environ, **env), timeout=300, cwd=root,
    )  # fmt: skip
    text = out.stdout + out.stderr
    assert out.returncode == 1 and "1 failed" in text, text[-3000:]
    assert "the compiled core should be in use (CI=true, where " in text and message in text
    assert "disabled by GPROJ_QP_NATIVE=0" in text  # core.status(): what is in use instead


def test_the_core_reports_the_versions_it_was_built_against():
    mod = require_core()
    assert pin.__version__ == mod.PINOCCHIO_VERSION
    assert not hasattr(mod, "PROXSUITE_VERSION")  # the core solves its QPs itself: no ProxSuite in it
    assert g.__version__ == mod.CORE_VERSION
    assert mod.BUILD_TYPE == "Release"


def _run_python(code: str, **env: str) -> subprocess.CompletedProcess:
    """``python -c code`` away from the source tree (its gproj_qp has no compiled core)."""
    full = dict(os.environ, **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full, timeout=300, cwd=DATA)


def test_a_mismatched_pinocchio_is_refused_before_the_core_is_imported(tmp_path):
    """A core built against one Pinocchio crashes inside another: it is not imported, the
    reference path runs, and the status names both versions."""
    require_core()
    code = (
        "import pinocchio\n"
        "pinocchio.__version__ = '4.0.0'\n"
        "import sys\n"
        "from gproj_qp import core\n"
        "print(core.status())\n"
        "print('gproj_qp._core' in sys.modules)\n"
        "import gproj_qp as g\n"
        "sc = g.load_scenario('icra2015-static')\n"
        "print(sc.controller('qp').compiled_cycle)\n"
    )
    out = _run_python(code)
    assert out.returncode == 0, out.stderr
    status, imported, compiled = out.stdout.strip().splitlines()
    assert "built against pinocchio 4.1.0" in status and "pinocchio 4.0.0" in status
    assert imported == "False" and compiled == "False"


def test_without_the_core_every_backend_runs_on_the_reference_path_with_the_same_torques():
    """GPROJ_QP_NATIVE=0: numpy and Pinocchio's Python API, the reason stated, the same
    torques as the compiled core (in a subprocess, so that this process keeps its core)."""
    require_core()
    code = (
        "import json, numpy as np, gproj_qp as g\n"
        "sc = g.load_scenario('icra2015-tight-limits')\n"
        "q, dq = sc.robot.q0 + 0.3, np.full(7, 0.2)\n"
        "out = []\n"
        "for be, o in (('analytical', {}), ('qp', {'solver_budget': None}),\n"
        "              ('qp', {'formulation': 'dynamics', 'solver_budget': None})):\n"
        "    c = sc.controller(be, **o)\n"
        "    out.append([c.compiled_cycle, c.compiled_cycle_reason, c.projector.backend,\n"
        "                [c.compute(q, dq, t).tau.tolist() for t in (0.0, 6.5, 25.0)]])\n"
        "print(json.dumps(out))\n"
    )
    out = _run_python(code, GPROJ_QP_NATIVE="0")
    assert out.returncode == 0, out.stderr
    sc = load_scenario("icra2015-tight-limits")
    q, dq = sc.robot.q0 + 0.3, np.full(7, 0.2)
    for (be, opts), (compiled, reason, proj_backend, taus) in zip(
        (
            ("analytical", {}),
            ("qp", {"solver_budget": None}),
            ("qp", {"formulation": "dynamics", "solver_budget": None}),
        ),
        json.loads(out.stdout),
        strict=True,
    ):
        assert not compiled and "GPROJ_QP_NATIVE=0" in reason and proj_backend == "numpy"
        fast = sc.controller(be, **opts)
        assert fast.compiled_cycle
        for t, tau in zip((0.0, 6.5, 25.0), taus, strict=True):
            np.testing.assert_allclose(fast.compute(q, dq, t).tau, tau, rtol=0, atol=1e-9)


def _exact(backend: str, opts: dict) -> dict:
    """Equality is about the maths: no solver budget (a shared machine's pauses would stop
    one path's solve and not the other's)."""
    return dict(opts, solver_budget=None) if backend == "qp" else opts


def _pair(backend: str, sc, **opts):
    require_core()  # a skip only where the core is not expected (GPROJ_QP_NATIVE=0, no compiler), saying why
    opts = _exact(backend, opts)
    fast = sc.controller(backend, **opts)  # with the scenario's options (its torque limits)
    ref = sc.controller(backend, compiled_cycle=False, **opts)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    assert not ref.compiled_cycle
    return fast, ref


def _assert_same(a: g.ControlResult, b: g.ControlResult, atol: float = 1e-9) -> None:
    assert a.status == b.status and a.fallback == b.fallback, (a.status, b.status, a.message, b.message)
    if not a.fallback:  # solved: "limited" says the same on both paths
        assert a.message == b.message
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=atol)
    for x, y in zip(a.task_errors, b.task_errors, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    for x, y in zip(a.task_commands, b.task_commands, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=max(atol, 1e-9))
    np.testing.assert_array_equal(a.alpha, b.alpha)
    if b.ddq is not None:
        np.testing.assert_allclose(a.ddq, b.ddq, rtol=0, atol=1e-8)
    assert set(a.active) == set(b.active)
    da, db = a.task_deviation, b.task_deviation
    assert (da is None) == (db is None)
    if da is not None:  # which task paid for the limits: the same on both paths
        np.testing.assert_allclose(da[:, 0], db[:, 0], rtol=1e-6, atol=1e-7)
        fin = np.isfinite(db[:, 1]) & (db[:, 0] > 1e-6)
        np.testing.assert_allclose(da[fin, 1], db[fin, 1], rtol=1e-5, atol=1e-8)


def _replay(sc, backend: str, fast, ref, seconds: float, every: int, **opts):
    """Drive the plant with a third controller and give both the same recorded states: the
    compiled and reference results are compared cycle by cycle (1e-9 N m)."""
    log = sc.simulation(sc.controller(backend, **_exact(backend, opts))).run(seconds).log
    solved = 0
    for q, dq, t in zip(log["q"][::every], log["dq"][::every], log["t"][::every], strict=True):
        a, b = fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t))
        _assert_same(a, b)
        solved += a.status in ("ok", "limited") and backend == "qp"
    return solved


@pytest.mark.parametrize(
    ("scenario", "backend", "opts"),
    [
        ("icra2015-static", "analytical", {}),
        ("icra2015-static", "qp", {}),
        ("icra2015-static", "qp", {"formulation": "dynamics"}),
        ("icra2015-lemniscate", "analytical", {}),  # a moving target, sampled every cycle
        ("icra2015-lemniscate", "qp", {"formulation": "dynamics"}),  # target acceleration, drifts
        ("icra2015-fast-swap", "qp", {}),
        ("icra2015-fast-swap", "qp", {"formulation": "dynamics"}),
        ("icra2015-tight-limits", "qp", {}),  # torque limits bind: the QP is solved
        ("icra2015-tight-limits", "qp", {"skip_solve_when_feasible": False}),
        ("icra2015-tight-limits", "qp", {"formulation": "dynamics"}),
        ("joint-limit", "qp", {}),  # the joint bounds bind
        ("joint-limit", "qp", {"formulation": "dynamics"}),
        # two other arms (URDF models): the Panda's joint-4 position and wrist speed limits bind
        ("panda-static", "analytical", {}),
        ("panda-static", "qp", {}),
        ("panda-static", "qp", {"formulation": "dynamics"}),
        ("ur5-static", "analytical", {}),
        ("ur5-static", "qp", {}),
        ("ur5-static", "qp", {"formulation": "dynamics"}),
    ],
)
def test_compiled_cycle_gives_the_reference_along_a_closed_loop_run(scenario, backend, opts):
    sc = load_scenario(scenario)
    fast, ref = _pair(backend, sc, **opts)
    seconds = {"icra2015-tight-limits": 25.0, "icra2015-fast-swap": 8.0, "panda-static": 16.0}.get(scenario, 9.0)
    solved = _replay(sc, backend, fast, ref, seconds, 5, **opts)
    if scenario in ("icra2015-tight-limits", "joint-limit") or (scenario, backend, opts) == ("panda-static", "qp", {}):
        assert solved > 50  # the constrained cycles were exercised
    if backend == "qp":
        assert fast.solves == ref.solves


@pytest.mark.parametrize("scenario", ["icra2015-static", "panda-static", "ur5-static"])
def test_compiled_gravity_and_own_null_spaces_are_pinocchios_and_the_references(scenario):
    """The wrench cycle's g from the CRBA's momentum matrix and the analytical cycle's from the
    joint Jacobians and the subtrees' masses (no gravity pass of their own) are Pinocchio's g;
    the dynamics cycle's per-task null spaces from each block's SVD (where it decides every
    direction as the unit rows' projector would) give the reference's torque, at random
    states, at a singular one (the arm stretched: the fallback decides) and near it (singular
    values within the band), the QP solved and, where the limits allow, skipped."""
    require_core()
    sc = load_scenario(scenario)
    rng = np.random.default_rng(3)
    wr = sc.controller("qp", formulation="wrench", solver_budget=None, skip_solve_when_feasible=False)
    an = sc.controller("analytical")
    fast = sc.controller("qp", formulation="dynamics", solver_budget=None, skip_solve_when_feasible=False)
    ref = sc.controller(
        "qp", formulation="dynamics", solver_budget=None, skip_solve_when_feasible=False, compiled_cycle=False
    )
    # and where the limits hold the unconstrained torque (the QP skipped): the per-task
    # accelerations from each block's singular values and vectors, no Hessian formed
    fast_skip = sc.controller("qp", formulation="dynamics", solver_budget=None)
    ref_skip = sc.controller("qp", formulation="dynamics", solver_budget=None, compiled_cycle=False)
    n = sc.robot.nv
    qs = [sc.robot.q0 + rng.uniform(-0.8, 0.8, n) for _ in range(6)] + [np.zeros(n)]
    # near the stretched arm: singular values within the singularity band, above the rank's
    qs += [rng.uniform(-s, s, n) for s in (3e-2, 1e-2, 1e-3, 1e-5)]
    skipped = 0
    for k, q in enumerate(qs):
        dq = rng.uniform(-0.5, 0.5, n)
        t = (1.0, 20.0, 35.0, 50.0)[k % 4]  # each task in turn at the top (the sequence's holds)
        wr.compute(q, dq, t)
        np.testing.assert_allclose(wr._cycle.c.gravity, sc.robot.state(q).gravity, rtol=0, atol=1e-12)
        np.testing.assert_allclose(wr._cycle.c.nle, sc.robot.state(q, dq).nonlinear_effects, rtol=0, atol=1e-12)
        an.compute(q, dq, t)
        np.testing.assert_allclose(an._cycle.c.gravity, sc.robot.state(q).gravity, rtol=0, atol=1e-12)
        for f, r in ((fast, ref), (fast_skip, ref_skip)):
            a, b = f.compute(q, dq, t), r.compute(q, dq, t)
            assert a.status == b.status, (a.status, b.status, a.message, b.message)
            np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)
            skipped += a.status == "unconstrained"
    assert skipped >= 3  # the unconstrained path too was compared (random states: limits often bind)


def _chain(joints: list) -> pin.Model:
    """A serial chain of the given Pinocchio joints, each body with its own inertia."""
    model = pin.Model()
    rng = np.random.default_rng(len(joints))
    parent = 0
    for k, joint in enumerate(joints):
        placement = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), rng.uniform(-0.3, 0.3, 3))
        parent = model.addJoint(parent, joint, placement, f"j{k}")
        inertia = pin.Inertia(rng.uniform(0.5, 3.0), rng.uniform(-0.1, 0.1, 3), np.diag(rng.uniform(0.01, 0.1, 3)))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    return model


def _axis() -> np.ndarray:
    return np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


@pytest.mark.parametrize(
    ("joints", "fast"),
    [
        # every joint type the cycles' own passes serve (a constant motion subspace, no bias)
        (
            lambda: [
                pin.JointModelFreeFlyer(),
                pin.JointModelRX(),
                pin.JointModelPY(),
                pin.JointModelRevoluteUnaligned(_axis()),
                pin.JointModelPrismaticUnaligned(_axis()),
                pin.JointModelRUBZ(),
                pin.JointModelRevoluteUnboundedUnaligned(),
                pin.JointModelHZ(0.05),
                pin.JointModelHelicalUnaligned(_axis(), 0.1),
                pin.JointModelSpherical(),
                pin.JointModelTranslation(),
                pin.JointModelRZ(),
            ],
            True,
        ),
        # a joint with a bias c(q, v) or a moving subspace: Pinocchio's nonLinearEffects
        (lambda: [pin.JointModelRX(), pin.JointModelSphericalZYX(), pin.JointModelRY()], False),
        (lambda: [pin.JointModelRX(), pin.JointModelUniversal(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))], False),
    ],
)
def test_the_cores_nonlinear_effects_are_pinocchios_for_every_joint_type(joints, fast):
    """h(q, v) from the CRBA's joint placements (the cycles' own Newton-Euler passes) is
    Pinocchio's nonLinearEffects, and a joint type they do not serve goes to Pinocchio."""
    require_core()
    model = _chain(joints())
    core_model = core.require().load_model(model.saveToString())
    data = model.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = pin.integrate(model, pin.neutral(model), rng.uniform(-1.5, 1.5, model.nv))
        v = rng.uniform(-3.0, 3.0, model.nv)
        h, used_own = core.require().nonlinear_effects(core_model, q, v)
        assert used_own is fast
        expected = pin.nonLinearEffects(model, data, q, v)
        np.testing.assert_allclose(h, expected, rtol=0, atol=1e-11 * max(1.0, np.abs(expected).max()))


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
def test_compiled_qp_is_the_reference_qp(formulation):
    """Where a limit binds, the core assembles the reference's QP (H, g, C, l, u) and the
    polished solutions agree to rounding."""
    sc = load_scenario("icra2015-tight-limits")
    fast, ref = _pair("qp", sc, formulation=formulation, skip_solve_when_feasible=False)
    rng = np.random.default_rng(3)
    for _ in range(8):
        q = sc.robot.q0 + rng.normal(0.0, 0.3, 7)
        dq = rng.normal(0.0, 0.5, 7)
        t = float(rng.choice([0.0, 6.5, 12.0, 36.0]))
        a, b = fast.compute(q, dq, t), ref.compute(q, dq, t)
        c, p = fast._cycle.c, ref.last_problem
        # the solve's figures travel in the result's buffer, read when asked: the core's own
        assert a.status in ("ok", "limited") and a.solve_time == c.solve_time > 0.0 and a.iterations == c.iterations
        assert a.n_active == c.n_active  # before the labels are built, then their count
        _assert_same(a, b)
        assert a.n_active == len(a.active)
        scale = np.abs(p.H).max()
        np.testing.assert_allclose(c.qp_H, p.H, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(c.qp_g, p.g, rtol=0, atol=1e-9 * (1 + np.abs(p.g).max()))
        np.testing.assert_allclose(c.qp_C, p.C, rtol=0, atol=1e-10)
        np.testing.assert_allclose(c.qp_l, p.l, rtol=0, atol=1e-10)
        np.testing.assert_allclose(c.qp_u, p.u, rtol=0, atol=1e-10)


@pytest.mark.parametrize("n", [7, 24])
def test_compiled_qp_of_a_long_chain_is_the_reference_qp(tmp_path, n):
    """The fixed-base cycle's small dense kernels (products and triangular solves evaluated
    coefficient by coefficient up to 16 joints, Eigen's blocked ones beyond): both sizes give
    the reference's torques where the torque limits bind, in both formulations."""
    require_core()
    from gproj_qp.bench import chain_mjcf

    path = tmp_path / f"chain{n}.xml"
    path.write_text(chain_mjcf(n))
    robot = g.Robot.from_mjcf(path)
    gains = {"accel_kp": 25.0, "accel_kd": 10.0}
    stack = g.TaskStack(
        [
            g.PositionTask("tip", robot, f"s{n - 1}", [0.3, 0.2, 0.3], kp=400.0, kd=20.0, **gains),
            g.PositionTask("mid", robot, f"s{n // 2}", [0.1, -0.1, 0.4], kp=100.0, kd=10.0, **gains),
            g.PostureTask("posture", robot, kp=5.0, kd=0.1, accel_kp=9.0, accel_kd=6.0),
        ],
        priority="tip > mid > posture",
    )
    rng = np.random.default_rng(n)
    for formulation in ("wrench", "dynamics"):
        opts = {"formulation": formulation, "skip_solve_when_feasible": False, "solver_budget": None,
                "torque_limit_scale": 0.005}  # fmt: skip
        fast = g.make_controller("qp", robot, stack, **opts)
        ref = g.make_controller("qp", robot, stack, compiled_cycle=False, **opts)
        assert fast.compiled_cycle, fast.compiled_cycle_reason
        bound = 0
        for _ in range(10):
            q, dq = robot.q0 + rng.normal(0.0, 0.3, n), rng.normal(0.0, 0.5, n)
            a, b = fast.compute(q, dq, 0.0), ref.compute(q, dq, 0.0)
            assert a.status in ("ok", "limited"), a.message  # limited: gravity beyond a tight limit
            _assert_same(a, b)
            bound += a.n_active > 0
        assert bound >= 8, bound  # the limits bound: the QP's rows were exercised


def test_compiled_cycle_serves_a_branched_robot():
    """A tree (a torso carrying two arms): Pinocchio's algorithms in the core serve any model
    it loads, not only serial chains."""
    require_core()
    robot = g.Robot.from_mjcf(DATA / "branched_arm.xml")
    assert list(robot.model.parents)[1:] == [0, 1, 2, 3, 1, 5, 6]  # two branches off the torso
    gains = {"accel_kp": 100.0, "accel_kd": 20.0}
    stack = g.TaskStack(
        [
            g.PositionTask("left", robot, "left_tool", [0.1, 0.5, 0.6], kp=200.0, kd=30.0, **gains),
            g.PositionTask("right", robot, "right_tool", [0.1, -0.5, 0.4], kp=200.0, kd=30.0, **gains),
            g.PostureTask("posture", robot, kp=5.0, kd=0.5, **gains),
        ],
        priority="left > right > posture",
    )
    stack.swap("left", "right", start=0.5, duration=0.5)
    for backend, options in (("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})):
        opts = _exact(backend, options)
        fast = g.make_controller(backend, robot, stack, **opts)
        ref = g.make_controller(backend, robot, stack, compiled_cycle=False, **opts)
        assert fast.compiled_cycle, fast.compiled_cycle_reason
        log = g.Simulation(g.make_controller(backend, robot, stack, **opts)).run(1.5).log
        for q, dq, t in zip(log["q"][::10], log["dq"][::10], log["t"][::10], strict=True):
            _assert_same(fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t)))


def test_cycle_state_is_the_compiled_cycles_own_input():
    """After a compiled cycle, cycle_state() is the model at the state the core measured
    (it keeps its own copy): a caller reusing its q and dq buffers in place changes
    nothing; on a floating base too (the centre of mass the simulation logs reads it)."""
    require_core()
    for name in ("icra2015-static", "g1-foot-switch"):
        sc = load_scenario(name)
        ctrl = sc.controller("qp", formulation="dynamics", solver_budget=None)
        assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
        robot = sc.robot
        q = np.array(robot.q0, dtype=float)
        dq = np.full(robot.nv, 0.05)
        if robot.nq == robot.nv:
            q += 0.1
        res = ctrl.compute(q, dq, 0.5)
        assert not res.fallback and ctrl._last_compiled
        q_meas, dq_meas = q.copy(), dq.copy()
        q[:] = 0.0  # the caller's buffers, reused before it reads the state
        dq[:] = 1.0
        st = ctrl.cycle_state()
        np.testing.assert_array_equal(st.q, q_meas)
        np.testing.assert_array_equal(st.dq, dq_meas)
        ref = robot.state(q_meas, dq_meas)
        np.testing.assert_allclose(st.com()[0], ref.com()[0], atol=1e-12)


def test_compiled_cycle_sees_gains_and_targets_replaced_on_the_tasks(robot):
    require_core()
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


def test_a_compiled_result_has_the_parts_of_its_cycle_and_none_of_the_others():
    """Every part a result splits from the core's one buffer is there for the cycle that has
    it and None where it has not (a fixed base has no contacts; eq. 5 predicts no ddq), on
    every layout the core makes."""
    require_core()
    sc = load_scenario("icra2015-static")
    q, dq = sc.robot.q0 + 0.1, np.full(7, 0.1)
    for backend, opts in (("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})):
        ctrl = sc.controller(backend, **_exact(backend, opts))
        assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
        res = ctrl.compute(q, dq, 0.5)
        assert res.contact_forces is None and res.activation is None
        assert (res.ddq is None) == (backend == "analytical")
        assert (res.task_accelerations is None) == (opts.get("formulation") != "dynamics")
        assert res.alpha.shape == (3, 3) and len(res.task_errors) == len(res.task_commands) == 3
    g1 = load_scenario("g1-foot-switch")
    ctrl = g1.controller("qp", solver_budget=None)
    res = ctrl.compute(g1.robot.q0, np.zeros(g1.robot.nv), 0.5)
    assert not res.fallback and ctrl._last_compiled
    assert set(res.contact_forces) == {c.name for c in g1.stack.contacts}
    assert all(f.shape == (c.n_points, 3) for c, f in zip(g1.stack.contacts, res.contact_forces.values(), strict=True))
    np.testing.assert_array_equal(res.activation, g1.stack.contact_activation(0.5))
    assert res.ddq.shape == (g1.robot.nv,) and res.task_accelerations is None


_RESULT_PARTS = (
    "tau", "status", "fallback", "iterations", "active", "message", "task_errors", "task_commands",
    "task_accelerations", "ddq", "alpha", "gravity_exceeds", "task_deviation", "contact_forces", "activation",
)  # fmt: skip


def _same_parts(a, b) -> None:
    solved = a.status in ("ok", "limited") and a.iterations > 0
    assert (a.solve_time > 0.0) == (b.solve_time > 0.0) == solved  # wall times
    for name in _RESULT_PARTS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, list | tuple) and x and isinstance(x[0], np.ndarray):
            assert len(x) == len(y), name
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(u, v, err_msg=name)
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x == y, (name, x, y)


@pytest.mark.parametrize(
    ("scenario", "backend", "opts"),
    [
        ("icra2015-static", "analytical", {}),
        ("icra2015-tight-limits", "qp", {}),
        ("icra2015-tight-limits", "qp", {"formulation": "dynamics"}),
    ],
)
def test_the_results_the_core_makes_are_the_ones_python_makes(scenario, backend, opts):
    """The core makes the result of a cycle that gave a torque (ResultMaker): every part of
    it, the QP solved and not, is the one the backend's _compiled_result makes from the same
    buffer, and the solves are counted alike; the torque is the result's own array."""
    require_core()
    sc = load_scenario(scenario)
    fast, slow = (sc.controller(backend, **_exact(backend, opts)) for _ in range(2))
    assert fast._cycle.maker is not None
    slow._cycle.maker = None  # the Python-made results, from (code, out)
    log = sc.simulation(sc.controller(backend, **_exact(backend, opts))).run(25.0).log  # the limits bind late
    statuses = set()
    last = None
    for q, dq, t in zip(log["q"][::5], log["dq"][::5], log["t"][::5], strict=True):
        a, b = fast.compute(q, dq, float(t)), slow.compute(q, dq, float(t))
        _same_parts(a, b)
        statuses.add(a.status)
        if last is not None:
            assert not np.shares_memory(a.tau, last.tau)  # each result's torque its own
        last = a
    assert getattr(fast, "solves", 0) == getattr(slow, "solves", 0) and fast.cycles == slow.cycles
    if backend == "qp":
        assert fast.solves > 10
    assert statuses == ({"ok"} if backend == "analytical" else {"ok", "unconstrained"})


def test_a_controller_whose_core_makes_its_results_is_freed_when_dropped():
    """The core's ResultMaker holds the rows, the deviation sources and the labeller, none of
    which refers back to the controller: no reference cycle through a C++ object (which the
    garbage collector cannot walk), so a dropped controller and its core are freed (a sweep
    builds thousands)."""
    require_core()
    import gc
    import weakref

    sc = load_scenario("icra2015-static")
    refs = []
    for backend, opts in (("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})):
        ctrl = sc.controller(backend, **opts)
        res = ctrl.compute(sc.robot.q0, np.zeros(7), 0.1)
        assert ctrl._cycle.maker is not None and not res.fallback
        refs.append(weakref.ref(ctrl))
        del ctrl, res
    gc.collect()
    assert all(r() is None for r in refs)


def test_a_result_maker_refuses_a_layout_outside_the_buffer():
    """A ResultMaker whose torque lies past the cycle's results is refused by the step, with
    the module's error naming the sizes (not a read past the buffer)."""
    require_core()
    sc = load_scenario("icra2015-static")
    ctrl = sc.controller("analytical")
    mod = core.require()
    lay = ctrl._cycle.layout
    size = len(ctrl._cycle.out)
    bad = mod.ResultMaker(g.ControlResult, lay, ctrl._rows, None, size - 3, 7, "ok", "ok", None, None, None)
    with pytest.raises(mod.ArgumentShapeError, match=f"{size + 4} > {size} entries"):
        ctrl._cycle.c.step_result(sc.robot.q0, np.zeros(7), 0.0, bad)
    with pytest.raises(TypeError, match="expected a class"):
        mod.ResultMaker(3, lay, ctrl._rows, None, 0, 7, "ok", "ok", None, None, None)


def _times(breaks, t_end: float) -> list[float]:
    """A grid of times and every breakpoint with its neighbours (inside and outside a window)."""
    ts = list(np.linspace(-0.5, t_end, 97))
    for b in breaks:
        ts += [b, np.nextafter(b, -np.inf), np.nextafter(b, np.inf), b - 1e-3, b + 1e-3]
    return sorted(float(t) for t in ts)


def test_the_cores_timeline_is_the_python_schedule_to_the_bit(robot):
    """The priority matrix the core samples at t is the stack's alpha_at(t), bit for bit, with
    transitions that overlap on disjoint entries, one under way after others ended, holds and
    every window's edges; a schedule changed after the controller was built (transitions
    dropped, others added, a new initial matrix) reaches the core at the next cycle."""
    require_core()
    stack = g.TaskStack(
        [
            g.PositionTask("ee", robot, "ee", [0.5, 0.1, 0.5], kp=200.0, kd=30.0),
            g.PositionTask("elbow", robot, "elbow", [0.1, 0.2, 0.6], kp=100.0, kd=10.0),
            g.OrientationTask("wrist", robot, "ee", np.eye(3), kp=5.0, kd=0.5),
            g.PostureTask("posture", robot, kp=5.0, kd=0.5),
        ],
        priority="ee > elbow > wrist > posture",
    )
    stack.swap("ee", "elbow", start=0.5, duration=1.0)
    stack.set_soft("wrist", "posture", 0.3, start=1.0, duration=0.7)  # overlaps, other entries
    stack.swap("ee", "elbow", start=2.0, duration=0.4)
    fast = g.AnalyticalController(robot, stack)
    ref = g.AnalyticalController(robot, stack, compiled_cycle=False)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    cyc = fast._cycle
    tl = cyc.timeline

    def check(t_end: float) -> None:
        for t in _times(stack.schedule.breakpoints(), t_end):
            tl.evaluate(t)
            np.testing.assert_array_equal(tl.alpha, stack.alpha_at(t), err_msg=f"t = {t!r}")

    check(3.0)
    q, dq = robot.q0 + 0.2, np.full(robot.nv, 0.1)
    # changed after the build: the later transitions dropped, one added in their place
    stack.schedule.drop_after(1.5)
    stack.set_soft("elbow", "wrist", 0.5, start=2.2, duration=0.3)
    for t in (1.2, 2.3, 2.6):
        a, b = fast.compute(q, dq, t), ref.compute(q, dq, t)
        _assert_same(a, b)
        np.testing.assert_array_equal(a.alpha, stack.alpha_at(t))
    check(3.0)
    assert tl.transitions == len(stack.schedule.transitions) == 3


def test_the_cores_contact_schedules_are_the_python_ones(monkeypatch):
    """A floating base's activations and which switches engage, sampled by the core at
    t - activation_lag, are the stack's, bit for bit, along the G1's release and engagement
    (their windows' edges included), with and without a lag."""
    require_core()
    sc = load_scenario("g1-foot-switch")
    ctrl = sc.controller("qp", solver_budget=None)
    assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
    tl = ctrl._cycle.timeline
    stack = sc.stack
    breaks = [x for c in stack.contacts for sw in stack.contact_schedule(c.name).switches for x in (sw.t1, sw.t2)]
    assert len(breaks) >= 4
    engaged = 0
    for lag in (0.0, 0.013):
        ctrl.activation_lag = lag
        for t in _times(breaks, sc.duration):
            tl.evaluate(t, lag)
            s = stack.contact_activation(t - lag)
            np.testing.assert_array_equal(tl.s, s, err_msg=f"t = {t!r}")
            eng = [1.0 if 0.0 < s[k] < 1.0 and ctrl._engaging(k, t) else 0.0 for k in range(len(s))]
            np.testing.assert_array_equal(tl.engaging, eng, err_msg=f"t = {t!r}")
            engaged += int(sum(eng))
    assert engaged > 10  # the engagement's window was sampled


class _Spiral(g.Trajectory):
    """A trajectory the core does not know: sampled in Python every cycle."""

    dim = 3

    def sample(self, t):
        w = 2.0
        p = np.array([0.4 + 0.05 * np.cos(w * t), 0.05 * np.sin(w * t), 0.5 + 0.01 * t])
        v = np.array([-0.1 * np.sin(w * t), 0.1 * np.cos(w * t), 0.01])
        a = np.array([-0.2 * np.cos(w * t), -0.2 * np.sin(w * t), 0.0])
        return p, v, a


def test_the_cores_target_paths_are_the_python_trajectories(robot):
    """Targets on minimum-jerk moves, waypoints and the lemniscate are sampled in the core as
    the trajectories sample them (to rounding of the C library's pow, sin, cos), edges of their
    moves included; another kind of trajectory is sampled in Python; the torques along them are
    the reference's."""
    require_core()
    jerk = g.MinimumJerk([0.5, 0.1, 0.5], [0.45, -0.1, 0.55], 0.3, 0.8)
    way = g.Waypoints([0.1, 0.2, 0.6], [(0.2, 0.5, [0.15, 0.2, 0.55]), (1.0, 0.6, [0.1, 0.25, 0.6])])
    lem = g.Lemniscate([0.0, 0.0, 0.6], 0.1, period=2.0, phase=0.3, t0=0.1)
    posture_goal = g.Waypoints(robot.q0, [(0.4, 0.5, robot.q0 + 0.1)])
    stack = g.TaskStack(
        [
            g.PositionTask("ee", robot, "ee", jerk, kp=200.0, kd=30.0),
            g.PositionTask("elbow", robot, "elbow", way, kp=100.0, kd=10.0),
            g.PositionTask("wrist", robot, "ee", lem, axes="yz", kp=50.0, kd=5.0),
            g.PostureTask("posture", robot, posture_goal, kp=5.0, kd=0.5),
        ],
        priority="ee > elbow > wrist > posture",
    )
    fast = g.AnalyticalController(robot, stack)
    ref = g.AnalyticalController(robot, stack, compiled_cycle=False)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    cyc = fast._cycle
    tl = cyc.timeline
    cyc.prepare(0.0)  # the tasks handed over (as at the first cycle)
    assert [tl.path_kind(i) for i in range(4)] == [1, 2, 3, 2] and not cyc._moving_tasks
    breaks = [0.3, 1.1, 0.2, 0.7, 1.0, 1.6, 0.4, 0.9]
    for t in _times(breaks, 2.5):
        tl.evaluate(t)
        for i, traj in enumerate((jerk, way, lem, posture_goal)):
            for x, y in zip(tl.target(i), traj.sample(t), strict=True):
                np.testing.assert_allclose(x, y, rtol=1e-14, atol=1e-15, err_msg=f"task {i}, t = {t!r}")
    q, dq = robot.q0 + 0.2, np.full(robot.nv, 0.1)
    for t in (0.0, 0.35, 0.75, 1.3, 2.0):
        _assert_same(fast.compute(q, dq, t), ref.compute(q, dq, t))
    # the core samples its own copy: the package's trajectories cannot be changed in place
    for traj, field, value in ((jerk, "goal", [0.4, 0.0, 0.5]), (way, "moves", ()), (lem, "period", 3.0)):
        with pytest.raises(g.errors.InputError, match="cannot be changed once made"):
            setattr(traj, field, value)
    stack["wrist"].target = _Spiral()  # replaced by one the core does not know
    for t in (0.5, 1.5):
        _assert_same(fast.compute(q, dq, t), ref.compute(q, dq, t))
    assert [i for i, _, _ in cyc._moving_tasks] == [2] and tl.path_kind(2) == 0


def test_compiled_cycle_faults_like_the_reference(robot):
    sc = load_scenario("icra2015-static")
    fast, ref = _pair("qp", sc)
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

    sc.stack["ee"].target = Unreachable()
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
            g.PoseTask("pose", robot, "ee", move, Rd, kp=[300] * 3 + [20] * 3, kd=[60] * 3 + [0.5] * 3, **gains),
            g.OrientationTask("tilt", robot, "link6", pin.exp3(np.array([0.0, 0.4, 0.0])), kp=10.0, kd=1.0, **gains),
            g.PositionTask("elbow", robot, "elbow", [0.05, 0.05, 0.65], axes="xz", kp=200.0, kd=30.0, **gains),
            g.PostureTask("posture", robot, kp=5.0, kd=0.5, **gains),
        ],
        priority="pose > tilt > elbow > posture",
    )
    stack.transition_to("tilt > pose > elbow > posture", start=1.0, duration=0.5)
    return stack


@pytest.mark.parametrize(("backend", "opts"), [("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})])
def test_compiled_cycle_with_pose_and_orientation_tasks_gives_the_reference(robot, backend, opts):
    require_core()
    opts = _exact(backend, opts)
    stack = _frame_stack(robot)
    fast = g.make_controller(backend, robot, stack, **opts)
    ref = g.make_controller(backend, robot, stack, compiled_cycle=False, **opts)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    log = g.Simulation(g.make_controller(backend, robot, stack, **opts)).run(2.0).log
    for q, dq, t in zip(log["q"][::10], log["dq"][::10], log["t"][::10], strict=True):
        _assert_same(fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t)))
    # an orientation error near pi takes the diagonal branch of the logarithm
    R6 = robot.state().frame_rotation(robot.frame_id("link6"))
    stack["tilt"].target_rotation = pin.exp3(np.array([0.0, 0.0, np.pi - 1e-3])) @ R6
    q0, dq0 = robot.q0.copy(), np.zeros(robot.nv)
    a, b = fast.compute(q0, dq0, 0.5), ref.compute(q0, dq0, 0.5)
    _assert_same(a, b)
    assert abs(np.linalg.norm(a.task_errors[1]) - (np.pi - 1e-3)) < 1e-9


def test_compiled_cycle_says_why_it_does_not_run(robot):
    require_core()
    scenario = load_scenario("icra2015-static")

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
    require_core()
    assert g.QPController(robot, scenario.stack, formulation="dynamics").compiled_cycle
    constrained = g.QPController(
        robot, scenario.stack, constraints=[LinearConstraint.make("cap", "tau", np.eye(7)[[3]], -np.inf, 5.0, 7)]
    )
    assert constrained.compiled_cycle  # user constraints run in the compiled cycle
    other = g.QPController(robot, scenario.stack, solver="daqp")
    assert not other.compiled_cycle and "daqp" in other.compiled_cycle_reason
    numpy_path = g.QPController(robot, scenario.stack, kernels="numpy")
    assert not numpy_path.compiled_cycle and "kernels='numpy'" in numpy_path.compiled_cycle_reason
    with pytest.raises(g.InputError, match="compiled_cycle must be"):
        g.AnalyticalController(robot, scenario.stack, compiled_cycle="yes")


def test_the_cores_step_reads_any_vector_and_refuses_wrong_ones():
    """The step reads numpy's float64 vectors where they lie (numpy's C API) or a float64
    buffer (the buffer protocol); a wrong length is a ValueError, anything else (another
    dtype, a strided view, a list: Controller.compute checks and converts those, refusing a
    complex or boolean array that a conversion here took without a word) a TypeError, naming
    the input. ``step_out`` hands back a new array each cycle, the results' buffer copied."""
    require_core()
    sc = load_scenario("icra2015-static")
    for backend in ("analytical", "qp"):
        c = sc.controller(backend)._cycle.c
        q, dq = sc.robot.q0 + 0.1, np.full(7, 0.2)
        assert c.step_at(q, dq, 6.0) >= 0
        tau = np.array(c.out[:7])
        code, out = c.step_out(q, dq, 6.0)
        assert code >= 0 and out.flags.owndata and out.dtype == np.float64
        np.testing.assert_array_equal(out, c.out)
        kept = out.copy()
        code2, out2 = c.step_out(q + 0.2, dq, 7.0)  # another cycle: a new array, the last one untouched
        assert code2 >= 0 and not np.shares_memory(out, out2) and not np.shares_memory(out2, c.out)
        np.testing.assert_array_equal(out, kept)
        assert np.abs(out2[:7] - out[:7]).max() > 1e-6
        import array

        assert c.step_at(array.array("d", q), dq, 6.0) >= 0  # a float64 buffer: read where it lies
        np.testing.assert_allclose(c.out[:7], tau, rtol=0, atol=1e-12)
        wide = np.zeros(14)
        wide[::2] = q
        for qq in (wide[::2], q.astype(np.float32), q.astype(complex), q > 0, list(q)):
            with pytest.raises(TypeError, match="q: expected a 1-D float64 array of 7 entries"):
                c.step_at(qq, dq, 6.0)
        with pytest.raises(ValueError, match="q: unexpected shape"):
            c.step_at(np.zeros(6), dq, 6.0)
        with pytest.raises(ValueError, match="dq: unexpected shape"):
            c.step_at(q, np.zeros((7, 1)), 6.0)
        for bad in ("not an array", q.astype(">f8"), None):  # (Controller.compute converts a big-endian q)
            with pytest.raises(TypeError, match="q: expected a 1-D float64 array of 7 entries"):
                c.step_at(bad, dq, 6.0)


@pytest.mark.parametrize(
    ("scenario", "backend", "opts"),
    [
        ("icra2015-static", "analytical", {}),
        ("icra2015-static", "qp", {"formulation": "wrench"}),
        ("icra2015-static", "qp", {"formulation": "dynamics"}),
        ("g1-foot-switch", "qp", {}),
    ],
)
def test_compute_hands_the_core_any_state_and_says_what_was_wrong(scenario, backend, opts):
    """The compiled path gives the core q and dq as they are (it checks them): a list or a
    big-endian array is converted, a wrong shape is the controller's ShapeError (no cycle
    counted, the stack's clock unmoved), and the safe torque after a long fault is gravity at
    the last valid cycle's q, whatever the caller did to its array since."""
    require_core()
    sc = load_scenario(scenario)
    extra = {"solver_budget": None} if backend == "qp" else {}
    ctrl = sc.controller(backend, fault_hold_cycles=0, **extra, **opts)
    assert ctrl.compiled_cycle
    q = np.array(sc.robot.q0, dtype=float)
    q[-3:] += 0.05
    dq = np.zeros(sc.robot.nv)
    ref = ctrl.compute(q, dq, 1.0).tau.copy()
    for qq in (q.tolist(), q.astype(">f8")):
        np.testing.assert_allclose(ctrl.compute(qq, list(dq), 1.0).tau, ref, rtol=0, atol=1e-9)
    cycles, clock = ctrl.cycles, ctrl.stack._clock
    with pytest.raises(g.ShapeError, match=rf"must have shape \({sc.robot.nq},\)"):
        ctrl.compute(q[:-1], dq, 2.0)
    with pytest.raises(g.ShapeError, match="dq"):
        ctrl.compute(q, np.zeros((sc.robot.nv, 1)), 2.0)
    unit = "base position m, quaternion x y z w, joints rad" if sc.robot.floating else "rad"
    with pytest.raises(
        g.InputError, match=rf"q must be a real 1-D array of {sc.robot.nq} floats \[{unit}\], got str: 'abc'"
    ):
        ctrl.compute("abc", dq, 2.0)
    with pytest.raises(
        g.InputError, match=r"dq must be a real 1-D array of \d+ floats \[.*\], got a list of dtype object: \[None"
    ):
        ctrl.compute(q, [None, "x"], 2.0)
    assert ctrl.cycles == cycles and ctrl.stack._clock == clock
    ref = ctrl.compute(q, dq, 1.0).tau.copy()
    assert ctrl._last_compiled
    q_valid = q.copy()
    q += 0.3  # the caller's buffer, reused after the cycle
    bad = q.copy()
    bad[-1] = np.nan
    res = ctrl.compute(bad, dq, 1.001)
    assert res.fallback and res.status == "non-finite state"
    if sc.robot.floating:  # no gravity compensation of its own: the last valid torque
        np.testing.assert_allclose(res.tau, ref, rtol=0, atol=1e-9)
    else:
        tau_safe = np.clip(sc.robot.state(q_valid).gravity, -ctrl.tau_limit, ctrl.tau_limit)
        np.testing.assert_allclose(res.tau, tau_safe, rtol=0, atol=1e-9)


def test_the_package_has_no_ctypes_and_writes_no_cache():
    """The run-time build, its cache and the ctypes mirrors are gone: one compiled core,
    built at install, and the reference."""
    root = Path(g.__file__).parent
    for path in root.rglob("*.py"):
        text = path.read_text()
        assert "import ctypes" not in text, path
        assert "XDG_CACHE_HOME" not in text and "GPROJ_QP_CACHE" not in text, path
    assert not (root / "native").exists()


def test_the_cores_symmetric_eigendecomposition_is_numpys():
    """core.symmetric_eig (Eigen, one thread; numpy's threaded LAPACK stalled a humanoid's
    cycle on a busy machine) gives numpy's eigenvalues and a valid eigenbasis, refuses
    wrong shapes, and the whole-body cycle gives the same torque with it and with numpy."""
    import gproj_qp as g
    from gproj_qp import core

    mod = require_core()
    rng = np.random.default_rng(5)
    for n in (1, 3, 6, 29, 35):
        A = rng.normal(size=(n, n))
        A = A @ A.T
        w, V = core.symmetric_eig(A)
        w0 = np.linalg.eigvalsh(A)
        assert np.all(np.diff(w) >= 0.0)
        assert np.abs(w - w0).max() <= 1e-12 * np.abs(w0).max()
        assert np.abs(V @ np.diag(w) @ V.T - A).max() <= 1e-12 * np.abs(A).max()
        assert np.abs(V.T @ V - np.eye(n)).max() < 1e-12
    with pytest.raises(ValueError, match="square"):
        mod.sym_eig(np.zeros((2, 3)), np.empty(2), np.empty((2, 2)))
    with pytest.raises(ValueError, match="w"):
        mod.sym_eig(np.eye(3), np.empty(2), np.empty((3, 3)))
    sc = g.load_scenario("g1-foot-switch")
    q = sc.robot.q0.copy()
    q[7:] += rng.uniform(-0.05, 0.05, sc.robot.nv - 6)
    v = rng.uniform(-0.2, 0.2, sc.robot.nv)
    taus = []
    for kernels in ("auto", "numpy"):
        ctrl = sc.controller("qp", solver_budget=None, kernels=kernels)
        res = ctrl.compute(q, v, 1.5)
        assert res.status == "ok", res.message
        taus.append(res.tau)
    assert np.abs(taus[0] - taus[1]).max() < 1e-7  # [N m]; the solver's tolerance, 1e-9 in its variables


# ---------------------------------------------------------------------- floating base
def _assert_same_wholebody(a: g.ControlResult, b: g.ControlResult, atol: float) -> float:
    """Both paths polish their QP's solution to the exact optimum of its active set and then
    agree to rounding (2e-13 N m standing); where the polish does not settle in one of them
    (degenerate rows: an unloaded contact point's five on its three forces) the solver's
    tolerance decides (measured <= 1.7e-6 N m). Returns the largest torque difference [N m]."""
    assert a.status == b.status and a.fallback == b.fallback, (a.status, b.status, a.message, b.message)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=atol)
    np.testing.assert_allclose(a.ddq, b.ddq, rtol=0, atol=10 * atol)
    assert a.contact_forces.keys() == b.contact_forces.keys()
    for name in a.contact_forces:
        np.testing.assert_allclose(a.contact_forces[name], b.contact_forces[name], rtol=0, atol=10 * atol)
    np.testing.assert_array_equal(a.activation, b.activation)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    for x, y in zip(a.task_errors, b.task_errors, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    for x, y in zip(a.task_commands, b.task_commands, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    # the compiled QP has no rows for the contacts' kinematic constraints (never bounded in
    # this formulation); every other active row is the same
    if float(np.max(np.abs(a.tau - b.tau))) < 1e-9:  # both exact: the same active rows
        assert set(a.active) == {r for r in b.active if not r.startswith("contact[")}
    return float(np.max(np.abs(a.tau - b.tau)))


@pytest.mark.parametrize(("scenario", "seconds"), [("g1-foot-switch", 6.6), ("go2-stand-lift", 6.4)])
def test_compiled_floating_base_cycle_gives_the_reference_along_a_closed_loop_run(scenario, seconds):
    """Through a weight shift, a foot's release (blended: two QPs a cycle) and its
    engagement, the G1 (two soles of 4 points) and the Go2 (four point feet)."""
    require_core()
    sc = load_scenario(scenario)
    fast = sc.controller("qp", solver_budget=None)
    ref = sc.controller("qp", solver_budget=None, compiled_cycle=False)
    assert fast.compiled_cycle, fast.compiled_cycle_reason
    assert not ref.compiled_cycle
    log = sc.simulation(sc.controller("qp", solver_budget=None)).run(seconds).log
    switching = 0
    diffs = []
    for q, dq, t in zip(log["q"][::5], log["dq"][::5], log["t"][::5], strict=True):
        a, b = fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t))
        assert not a.fallback, a.message
        diffs.append(_assert_same_wholebody(a, b, atol=1e-5))
        h = sc.robot.state(q, dq).nonlinear_effects  # the free-flyer's h from the CRBA's placements
        np.testing.assert_allclose(fast._cycle.c.nle, h, rtol=0, atol=1e-11 * max(1.0, np.abs(h).max()))
        switching += bool(np.any((a.activation > 0.0) & (a.activation < 1.0)))
    assert switching > 100  # both switches' blends were exercised (0.5 s or 0.3 s each, every 5th cycle)
    assert np.mean(np.asarray(diffs) < 1e-9) > 0.75  # mostly both polished: equal to rounding (measured 85-97 %)
    assert fast.solves == ref.solves


def test_compiled_floating_base_cycle_fails_safely_and_says_why():
    """A budget no solve can meet, in the middle of the G1's blended release, from a cold
    start: the compiled cycle fails as the reference does (the same status and message,
    which end), flagged, with the safe torque; with its budget back the next cycle solves."""
    require_core()
    sc = load_scenario("g1-foot-switch")
    sim = sc.simulation(sc.controller("qp", solver_budget=None))
    sim.run(2.6, log=False)  # the release runs at 2.5-3.0 s
    q, dq = sc.robot.model_state(sim.data.qpos, sim.data.qvel)
    fast = sc.controller("qp", solver_budget=1e-9)
    ref = sc.controller("qp", solver_budget=1e-9, compiled_cycle=False)
    assert fast.compiled_cycle
    for c in (fast, ref):
        c.reset()  # no warm start: ProxQP runs (its first min_outer iterations), then the budget stops it
    a, b = fast.compute(q, dq, 2.6), ref.compute(q, dq, 2.6)
    assert a.fallback and b.fallback
    assert a.status == b.status == "QP budget exceeded", (a.status, b.status)
    assert a.message == b.message and "end s = [1.0, 0.0]" in a.message, (a.message, b.message)
    np.testing.assert_array_equal(a.tau, fast._initial_tau)  # no valid cycle yet: the priming cycle's
    assert fast.fallbacks == 1
    fast.solver_budget = None
    assert not fast.compute(q, dq, 2.601).fallback


def test_a_floating_base_counts_its_solves_one_per_end_and_forgets_them_at_reset():
    """The compiled cycle's solves are counted by the core (two in a cycle of a blended
    switch, one otherwise), the Python path's on top when a replaced solver runs it, and a
    reset clears the count."""
    require_core()
    sc = load_scenario("g1-foot-switch")
    sim = sc.simulation(sc.controller("qp", solver_budget=None))
    sim.run(2.6, log=False)  # the release runs at 2.5-3.0 s
    q, dq = sc.robot.model_state(sim.data.qpos, sim.data.qvel)
    ctrl = sc.controller("qp", solver_budget=None)
    assert ctrl.compiled_cycle
    ctrl.reset()
    assert ctrl.solves == 0
    ctrl.compute(q, dq, 2.6)  # in the blend: a QP at each end
    assert ctrl.solves == 2
    ctrl.compute(q, dq, 2.0)  # double support: one
    assert ctrl.solves == 3
    original = ctrl.solver
    ctrl.solver = make_solver("proxqp")  # another object: the Python path runs, and counts
    assert not ctrl.compiled_cycle
    ctrl.compute(q, dq, 2.601)
    assert ctrl.solves == 5
    ctrl.solver = original
    ctrl.compute(q, dq, 2.602)
    assert ctrl.solves == 7
    ctrl.reset()
    assert ctrl.solves == 0


def test_compiled_floating_base_cycle_says_why_it_does_not_run():
    require_core()
    sc = load_scenario("g1-foot-switch")
    wrench = sc.controller("qp", formulation="wrench")
    assert not wrench.compiled_cycle and "wrench" in wrench.compiled_cycle_reason
    interp = sc.controller("qp", contact_switching="interpolate")
    assert not interp.compiled_cycle and "interpolate" in interp.compiled_cycle_reason
    with pytest.raises(g.InputError, match=r"compiled_cycle=True.*wrench"):
        sc.controller("qp", formulation="wrench", compiled_cycle=True)
    ctrl = sc.controller("qp")
    assert ctrl.compiled_cycle
    original = ctrl.solver
    ctrl.solver = make_solver("daqp")  # the Python path runs it
    assert not ctrl.compiled_cycle and "replaced" in ctrl.compiled_cycle_reason
    q, dq = sc.robot.q0.copy(), np.zeros(sc.robot.nv)
    assert not ctrl.compute(q, dq, 0.1).fallback
    ctrl.solver = original
    assert ctrl.compiled_cycle and ctrl.compiled_cycle_reason == "in use"


def test_a_compiled_floating_base_run_reports_the_reference_runs_metrics(tmp_path):
    """The run's contact metrics read the model at each cycle's state: a compiled cycle does
    not update controller.state (the slip and load figures were silently empty before)."""
    require_core()
    from gproj_qp.experiment import run_scenario

    support = []
    for compiled in (True, False):
        sc = load_scenario("g1-foot-switch")
        opts = {"compiled_cycle": compiled, "solver_budget": None}
        out = run_scenario(sc, "qp", tmp_path / str(compiled), duration=0.8, figures=False, controller_options=opts)
        support.append(json.loads((out.folder / "metrics.json").read_text())["support"])
    a, b = support
    assert a["double_support_load_ratio"] is not None and a["max_slip_m"] > 0.0
    # (two closed loops: the mass estimate's measured accelerations, velocity changes over a
    # millisecond, amplify the two paths' rounding a thousandfold: they agree to 1e-6)
    np.testing.assert_allclose(a["double_support_load_ratio"], b["double_support_load_ratio"], rtol=1e-6)
    for key in ("base_height_deviation_m", "max_slip_m", "min_cone_margin", "min_cop_margin_m"):
        assert a[key] == pytest.approx(b[key], rel=1e-6, abs=1e-9), key


def test_the_cores_target_setter_checks_the_tasks_size():
    """set_target reads the task's own number of entries: a vector of another size is a
    ValueError, not a read past its end."""
    require_core()
    sc = load_scenario("icra2015-static")
    c = sc.controller("analytical")._cycle.c
    c.set_target(1, np.array([0.5, 0.0, 0.6]), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"target p: unexpected shape \(expected 3 entries\)"):
        c.set_target(1, np.array([0.5, 0.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match=r"target a: unexpected shape \(expected 3 entries\)"):
        c.set_target(1, np.zeros(3), np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"target p: unexpected shape \(expected 7 entries\)"):
        c.set_target(0, np.zeros(6), np.zeros(6), np.zeros(6))


def test_the_private_bindings_refuse_wrong_indices_and_sizes():
    """The core's own calls check what they read: a gain of another task's size, a task or
    path index out of range (each read memory past its buffer before), a QP whose bounds cross
    (certified infeasible, naming the row: it was 'solved') or whose Hessian is not positive
    definite (its own outcome, not 'no convergence')."""
    require_core()
    mod = core.require()
    sc = load_scenario("icra2015-static")
    c = sc.controller("qp")._cycle.c  # tasks: posture (7 rows), ee (3), elbow (3)
    c.set_gains(1, np.eye(3), np.eye(3), None, None, np.zeros(3))  # the right size: taken
    for d in (2, 7, 50):
        with pytest.raises(ValueError, match="unexpected shape"):
            c.set_gains(1, np.eye(d), np.eye(d), None, None, np.zeros(d))
    with pytest.raises(ValueError, match="unexpected shape"):
        c.set_gains(1, np.eye(2), np.eye(2), None, None, np.zeros(3))
    for i in (-1, 3):
        with pytest.raises(IndexError):
            c.set_gains(i, np.eye(3), np.eye(3), None, None, np.zeros(3))
        with pytest.raises(IndexError):
            c.timeline.path_kind(i)
    qp = mod.DenseQP(3, 0, 1, [(0, 3)])
    none = (np.zeros((0, 3)), np.zeros(0))
    assert qp.solve(np.eye(3), np.ones(3), *none, np.ones((1, 3)), np.ones(1), -np.ones(1), 1.0) == 3
    assert list(qp.conflict) == [0]
    for H in (-np.eye(3), np.full((3, 3), np.nan)):
        assert qp.solve(H, np.ones(3), *none, np.ones((1, 3)), np.zeros(1), np.ones(1), 1.0) == 4
