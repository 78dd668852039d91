"""The QP backend: exactness when unconstrained, limits in closed loop, the casadi oracle,
solvers and failures."""

from __future__ import annotations

import copy
import pathlib
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import random_configurations

import gproj_qp as g
from gproj_qp.controllers import LinearConstraint, QPController, make_controller, make_solver
from gproj_qp.experiment import scenario_metrics
from gproj_qp.projector import hierarchy_rank
from gproj_qp.scenario import load_scenario, scenario_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TIMES = (0.0, 6.5, 12.0, 21.5, 36.0, 45.0, 51.0, 60.0)  # strict, soft, removed, inserting


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("icra2015-static")


def _states(robot, rng, count):
    return [(q, rng.normal(0.0, 0.3, robot.nv)) for q in random_configurations(robot, rng, count, margin=0.4)]


def test_wrench_unconstrained_equals_the_analytical_torque(scenario, robot, rng):
    ana = make_controller("analytical", robot, scenario.stack)
    # random states may sit at a joint bound, and far targets ask for large torques
    free = {"position_limits": False, "velocity_limits": False, "torque_limit_scale": 10.0}
    exact = QPController(robot, scenario.stack, **free)
    solved = QPController(robot, scenario.stack, skip_solve_when_feasible=False, **free)
    for q, dq in _states(robot, rng, 6):
        for t in TIMES:
            ref = ana.compute(q, dq, t).tau
            a = exact.compute(q, dq, t)
            assert a.status == "unconstrained"
            np.testing.assert_allclose(a.tau, ref, atol=1e-9)
            b = solved.compute(q, dq, t)
            assert b.status == "ok"
            assert b.active == ()
            np.testing.assert_allclose(b.tau, ref, atol=1e-6)  # solver tolerance (eps_abs = 1e-9 on x)


def damped_pinv(J: np.ndarray, band: float) -> np.ndarray:
    """J^+ with the selective damping of the dynamics formulation: gain 1/s for s >= eps,
    s / eps^2 below (eps = band * s_max), 0 for a null direction."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    eps = band * s.max()
    gain = np.where(s >= eps, 1.0 / np.where(s > 0, s, 1.0), s / eps**2)
    gain[s <= 1e-12 * s.max()] = 0.0
    return (Vt.T * gain) @ U.T


def test_dynamics_unconstrained_is_the_closed_form(scenario, robot, rng):
    free = {"position_limits": False, "velocity_limits": False, "torque_limit_scale": 10.0}
    exact = QPController(robot, scenario.stack, formulation="dynamics", **free)
    solved = QPController(robot, scenario.stack, formulation="dynamics", skip_solve_when_feasible=False, **free)
    plain = QPController(robot, scenario.stack, formulation="dynamics", singularity_band=0.0, **free)
    D = np.diag(robot.damping)
    # with the damping off it is exactly the Moore-Penrose pseudo-inverse, at every state
    for q, dq in _states(robot, rng, 3):
        s = robot.state(q, dq)
        terms = [task.compute(s, 12.0, with_drift=True) for task in scenario.stack.tasks]
        P = g.task_projectors([tt.jacobian for tt in terms], scenario.stack.alpha_at(12.0), singular_band=1e-3)
        ddq = sum(
            P[i] @ np.linalg.pinv(tt.jacobian, rcond=1e-8) @ (task.acceleration(tt) - tt.drift)
            for i, (task, tt) in enumerate(zip(scenario.stack.tasks, terms))
        )
        np.testing.assert_allclose(plain.compute(q, dq, 12.0).ddq, ddq, atol=1e-8)
    for q, dq in _states(robot, rng, 5):
        for t in TIMES:
            s = robot.state(q, dq)
            terms = [task.compute(s, t, with_drift=True) for task in scenario.stack.tasks]
            P = g.task_projectors([tt.jacobian for tt in terms], scenario.stack.alpha_at(t), singular_band=1e-3)
            # J^+ (away from singularities: the selective damping only acts within 10 % of one)
            ddq = sum(
                P[i] @ damped_pinv(tt.jacobian, exact.singularity_band) @ (task.acceleration(tt) - tt.drift)
                for i, (task, tt) in enumerate(zip(scenario.stack.tasks, terms))
            )
            tau = (s.mass_matrix + robot.dt * D) @ ddq + s.nonlinear_effects + D @ dq
            a = exact.compute(q, dq, t)
            assert a.status == "unconstrained"
            np.testing.assert_allclose(a.ddq, ddq, atol=1e-8)
            np.testing.assert_allclose(a.tau, tau, atol=1e-8)
            b = solved.compute(q, dq, t)
            np.testing.assert_allclose(b.tau, tau, atol=1e-5)


def test_dynamics_lower_tasks_change_no_higher_task_acceleration(scenario, robot, rng):
    """J_h P_l = 0: a strictly lower task's acceleration never reaches a higher task."""
    # no active constraint (they would couple the tasks: see the closed-loop tests)
    free = {"position_limits": False, "velocity_limits": False, "torque_limit_scale": 10.0}
    ctrl = QPController(robot, scenario.stack, formulation="dynamics", singular_band=0.0, **free)
    q, dq = _states(robot, rng, 1)[0]
    t = 12.0  # ee > elbow > posture
    base = ctrl.compute(q, dq, t)
    J_ee = robot.state(q, dq).frame_jacobian(robot.frame_id("ee"))[:3]
    for name in ("elbow", "posture"):
        task = scenario.stack[name]
        old = task.accel_kp
        task.accel_kp = g.Gain(50 * old.value, task.dim, "probe", definite=True)
        try:
            moved = ctrl.compute(q, dq, t)
        finally:
            task.accel_kp = old
        assert moved.status == "unconstrained"
        assert np.linalg.norm(moved.ddq - base.ddq) > 1e-3  # the lower task did change the motion
        np.testing.assert_allclose(J_ee @ moved.ddq, J_ee @ base.ddq, atol=1e-9)


def _oracle_wrench(ctrl, q, dq, t, hard=True):
    """The wrench QP written independently with casadi Opti (qpOASES); ``hard``: the joint
    bounds held exactly (their slacks 0), as the controller does first."""
    robot, stack = ctrl.robot, ctrl.stack
    s = robot.state(q, dq)
    alpha = stack.alpha_at(t)
    terms = [task.compute(s, t) for task in stack.tasks]
    P = g.task_projectors([tt.jacobian for tt in terms], alpha, singular_band=1e-3)
    n = robot.nv
    D = np.diag(robot.damping)
    Mt = s.mass_matrix + ctrl.dt * D
    r = hierarchy_rank(alpha)
    e = np.clip((r - r.max()) / 2, -4, 0)
    factor = ctrl.priority_weight_ratio ** (e - e.min())
    opti = ca.Opti("conic")
    ws = [opti.variable(tt.error.shape[0]) for tt in terms]
    slack = opti.variable(n)
    tau = ca.DM(s.gravity)
    cost = 0
    weights = []
    for i, (task, tt) in enumerate(zip(stack.tasks, terms)):
        Gi = P[i] @ tt.jacobian.T
        tau = tau + ca.DM(Gi) @ ws[i]
        Wi = Gi.T @ np.linalg.solve(Mt, Gi)
        Wi = 0.5 * (Wi + Wi.T)
        ref = tt.jacobian @ np.linalg.solve(Mt, tt.jacobian.T)
        Wi = factor[i] * (Wi + ctrl.wrench_regularisation * np.trace(ref) / task.dim * np.eye(task.dim))
        weights.append(Wi)
        d = ws[i] - ca.DM(task.wrench(tt))
        cost = cost + ca.mtimes([d.T, ca.DM(Wi), d])
    wmax = max(float(np.max(np.diag(Wk))) for Wk in weights)
    ddq = ca.DM(np.linalg.inv(Mt)) @ (tau - ca.DM(s.nonlinear_effects + D @ dq))
    lo, hi = ctrl.joint_bounds.acceleration_bounds(q, dq)
    opti.subject_to(opti.bounded(-ctrl.tau_limit, tau, ctrl.tau_limit))
    opti.subject_to(opti.bounded(lo, ddq + slack, hi))
    if hard:
        opti.subject_to(slack == 0)
    opti.minimize(cost + ctrl.slack_weight * wmax * ca.sumsqr(slack))
    opti.solver("qpoases", {"printLevel": "none", "error_on_fail": True})
    sol = opti.solve()
    return np.array(sol.value(tau)).ravel()


def _oracle_dynamics(ctrl, q, dq, t, hard=True):
    """The dynamics QP in SPEC's variables [ddq; tau; ddq_1 .. ddq_nt], with casadi Opti;
    ``hard`` as for the wrench oracle."""
    robot, stack = ctrl.robot, ctrl.stack
    s = robot.state(q, dq)
    alpha = stack.alpha_at(t)
    terms = [task.compute(s, t, with_drift=True) for task in stack.tasks]
    P = g.task_projectors([tt.jacobian for tt in terms], alpha, singular_band=1e-3)
    n = robot.nv
    D = np.diag(robot.damping)
    r = hierarchy_rank(alpha)
    e = np.clip((r - r.max()) / 2, -4, 0)
    factor = ctrl.priority_weight_ratio ** (e - e.min())
    opti = ca.Opti("conic")
    ddq, tau, slack = opti.variable(n), opti.variable(n), opti.variable(n)
    ddqs = [opti.variable(n) for _ in terms]
    cost = 0
    hmax = 0.0
    for i, (task, tt) in enumerate(zip(stack.tasks, terms)):
        J = tt.jacobian
        W = factor[i] * task.weight.matrix
        res = ca.DM(J) @ ddqs[i] + ca.DM(tt.drift - task.acceleration(tt))
        N = np.eye(n) - np.linalg.pinv(J, rcond=1e-8) @ J
        eps = ctrl.nullspace_regularisation * np.trace(J.T @ W @ J) / task.dim
        cost = cost + ca.mtimes([res.T, ca.DM(W), res]) + eps * ca.sumsqr(ca.DM(N) @ ddqs[i])
        # selective damping of near-singular directions (singular values below the band)
        _, sv, Vt = np.linalg.svd(J, full_matrices=False)
        band = ctrl.singularity_band * sv.max()
        Hd = np.zeros((n, n))
        for s_k, v_k in zip(sv, Vt):
            if 1e-12 * sv.max() < s_k < band:
                Hd += factor[i] * task.weight.value * (band**2 - s_k**2) * np.outer(v_k, v_k)
        cost = cost + ca.mtimes([ddqs[i].T, ca.DM(Hd), ddqs[i]])
        hmax = max(hmax, float(np.max(np.diag(J.T @ W @ J + eps * N + Hd))))
    opti.subject_to(ca.DM(s.mass_matrix + ctrl.dt * D) @ ddq + ca.DM(s.nonlinear_effects + D @ dq) == tau)
    opti.subject_to(ddq == sum(ca.DM(P[i]) @ ddqs[i] for i in range(len(terms))))
    opti.subject_to(opti.bounded(-ctrl.tau_limit, tau, ctrl.tau_limit))
    lo, hi = ctrl.joint_bounds.acceleration_bounds(q, dq)
    opti.subject_to(opti.bounded(lo, ddq + slack, hi))
    if hard:
        opti.subject_to(slack == 0)
    opti.minimize(cost + ctrl.slack_weight * hmax * ca.sumsqr(slack))
    # the equations of motion and ddq = sum P_i ddq_i declared as equalities: as pairs of
    # bounds qpOASES failed ("conic process failed") on an instance whose projectors moved
    # by 1.7e-15 with the kernel's factorisation order
    opti.solver("qpoases", {"printLevel": "none", "error_on_fail": True, "enableEqualities": True})
    sol = opti.solve()
    return np.array(sol.value(tau)).ravel()


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
def test_casadi_oracle_and_proxqp_agree_on_random_constrained_instances(scenario, robot, rng, formulation):
    # no solver budget: the subject is the maths (random states are cold, hard solves)
    ctrl = QPController(robot, scenario.stack, formulation=formulation, torque_limit_scale=0.15, solver_budget=None)
    oracle = _oracle_wrench if formulation == "wrench" else _oracle_dynamics
    constrained = 0
    for q, dq in _states(robot, rng, 6):
        for t in (6.5, 12.0, 45.0):
            res = ctrl.compute(q, dq, t)
            assert not res.fallback, res.message
            # the bounds held exactly where they can ("ok"), relaxed by their slacks where not
            relaxed = res.status == "limited" and "cannot all hold" in res.message
            ref = oracle(ctrl, q, dq, t, hard=not relaxed)
            np.testing.assert_allclose(res.tau, ref, atol=1e-5, err_msg=f"t = {t}, active {res.active}")
            constrained += res.status in ("ok", "limited") and bool(res.active)
            assert np.all(np.abs(res.tau) <= ctrl.tau_limit)
    assert constrained >= 6  # the instances did exercise active constraints


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "casadi:qpoases"])
def test_other_solvers_give_the_same_torque(scenario, robot, rng, solver):
    ref = QPController(robot, scenario.stack, torque_limit_scale=0.15, solver_budget=None)
    other = QPController(robot, scenario.stack, torque_limit_scale=0.15, solver=solver, solver_budget=None)
    for q, dq in _states(robot, rng, 4):
        a, b = ref.compute(q, dq, 12.0), other.compute(q, dq, 12.0)
        np.testing.assert_allclose(b.tau, a.tau, atol=1e-6)


def test_unknown_solver_lists_the_installed_ones(scenario, robot):
    with pytest.raises(g.SolverNotFoundError) as err:
        QPController(robot, scenario.stack, solver="gurobi")
    msg = str(err.value)
    assert "unknown solver 'gurobi'" in msg
    assert "'proxqp'" in msg and "'daqp'" in msg and "'casadi:qpoases'" in msg
    with pytest.raises(g.SolverNotFoundError, match="unknown solver 'casadi:nope'"):
        make_solver("casadi:nope")
    with pytest.raises(g.UnknownNameError, match="unknown formulation 'kinematic'"):
        QPController(robot, scenario.stack, formulation="kinematic")


@pytest.mark.parametrize("compiled", [None, False])
def test_a_constraint_against_the_torque_limits_is_relaxed_not_failed(scenario, robot, compiled):
    """A user constraint that contradicts the torque limits (tau_1 >= 2 tau_max,1): the torque
    limits are hard, the constraint gives way by as little as it must. The cycle is solved
    ("limited", not a fallback, nothing raised with on_fault="raise"), the certificate and
    the miss are named, and the torque is the closest one within the limits."""
    impossible = LinearConstraint.make("impossible", "tau", np.eye(1, 7), 2 * robot.tau_max[0], np.inf, 7)
    for on_fault in ("fallback", "raise"):
        ctrl = QPController(robot, scenario.stack, constraints=[impossible], on_fault=on_fault, compiled_cycle=compiled)
        res = ctrl.compute(robot.q0, np.zeros(7), 0.0)
        assert not res.fallback and res.status == "limited" and ctrl.fallbacks == 0
        assert "(tau[j1], impossible[0])" in res.message  # the two rows that conflict
        assert "impossible[0] >= 352 N m missed by 176" in res.message
        assert res.tau[0] == pytest.approx(robot.tau_max[0])
        assert np.all(np.abs(res.tau) <= robot.tau_max + 1e-9)


def test_user_constraints_are_enforced(scenario, robot, rng):
    cap = LinearConstraint.make("cap_j4", "tau", np.eye(7)[[3]], -np.inf, 5.0, 7)
    slow = LinearConstraint.make("slow_j1", "ddq", np.eye(7)[[0]], -0.5, 0.5, 7)
    for form in ("wrench", "dynamics"):
        ctrl = QPController(robot, scenario.stack, formulation=form, constraints=[cap, slow], solver_budget=None)
        for q, dq in _states(robot, rng, 3):
            res = ctrl.compute(q, dq, 12.0)
            assert not res.fallback
            assert res.tau[3] <= 5.0 + 1e-7
            assert abs(res.ddq[0]) <= 0.5 + 1e-6
    with pytest.raises(g.InputError, match="'on' must be 'ddq' or 'tau'"):
        LinearConstraint.make("x", "q", np.eye(7), 0, 1, 7)


def _fast_paper_sequence(duration=None, scale=0.2):
    """The paper's sequence with 0.3 s transitions and torque limits x0.2: the limits bind."""
    path = pathlib.Path(load_scenario("icra2015-static").path)
    d = tomllib.loads(path.read_text())
    for ph in d["phases"][1:]:
        ph["transition"] = 0.3
    d["scenario"]["torque_limit_scale"] = scale
    if duration:
        d["scenario"]["duration"] = duration
    return scenario_from_dict(copy.deepcopy(d), path=path)


@pytest.mark.slow
@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
def test_closed_loop_with_binding_torque_limits(formulation):
    """Over the whole (fast) paper sequence the QP never exceeds the scaled torque limits
    nor a joint limit, and still reaches every top task; the analytical command exceeds."""
    sc = _fast_paper_sequence()
    # no solver budget: a pause of the shared machine must not count as a failure here
    # (tests/test_faults.py holds the budget itself)
    qp = sc.controller("qp", formulation=formulation, solver_budget=None)
    log = sc.simulation(qp).run(sc.duration).log
    m = scenario_metrics(sc, log, qp, {})
    assert m["max_torque_ratio"] <= 1.0 + 1e-6
    assert m["joint_limit_violation"] == 0.0
    assert m["max_velocity_ratio"] <= 1.0 + 1e-6
    assert m["fallback_cycles"] == 0
    assert np.sum(log["unconstrained"] == 0) > 100  # the constraints were active
    for ph in m["phases"]:
        for top in ph["top_tasks"]:
            assert ph["steady_state_error"][top] < 1e-4, ph
    if formulation == "wrench":
        ana = sc.controller("analytical")
        mana = scenario_metrics(sc, sc.simulation(ana).run(sc.duration).log, ana, {})
        assert mana["max_torque_ratio"] > 1.2


def test_joint_target_beyond_the_range_is_held_inside_by_the_qp(robot):
    q_target = robot.q0.copy()
    q_target[3] = robot.q_max[3] + 0.3  # 0.3 rad beyond the elbow's range
    results = {}
    for backend in ("analytical", "qp"):
        stack = g.TaskStack([g.PostureTask("posture", robot, q_target, kp=50.0, kd=1.0, accel_kp=25.0, accel_kd=10.0)])
        ctrl = make_controller(backend, robot, stack)
        from gproj_qp.simulation import Simulation

        log = Simulation(ctrl).run(3.0).log
        results[backend] = log["q"][:, 3].max() - robot.q_max[3]
    # the bound is exact up to the joint-bound slack (weight 1e6: violation ~1e-9 rad)
    assert results["qp"] <= 1e-8
    assert results["qp"] > -0.05  # but it does go close to it
    assert results["analytical"] > 1e-4  # the plant's limit stops the analytical one only past it


def test_cli_qp_options(tmp_path):
    import json
    import subprocess

    exe = pathlib.Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli"]
    out = subprocess.run(
        [
            *cmd,
            "run",
            "icra2015-static",
            "--backend",
            "qp",
            "--formulation",
            "dynamics",
            "--solver",
            "daqp",
            "--torque-limit-scale",
            "0.5",
            "--duration",
            "0.5",
            "--out",
            str(tmp_path),
            "--no-figures",
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["backend"] == "qp" and m["formulation"] == "dynamics" and m["solver"] == "daqp"
    np.testing.assert_allclose(m["torque_limits"], 0.5 * np.array([176, 176, 100, 100, 100, 38, 38]))


def test_position_limit_approach_bound_has_a_small_noise_gain():
    from gproj_qp.controllers import JointLimitBounds

    n, dt, T = 3, 1e-3, 0.05
    q_min, q_max = -np.ones(n), np.ones(n)
    args = (q_min, q_max, np.full(n, 2.0), np.full(n, 10.0), dt)
    hard = JointLimitBounds(*args)
    smooth = JointLimitBounds(*args, position_time_constant=T)
    dq = np.zeros(n)
    eps = 1e-6
    for d in (1e-5, 1e-4, 1e-3):  # at rest, d [rad] inside the upper limit
        q = q_max - d
        gains = []
        for b in (hard, smooth):
            hi0 = b.acceleration_bounds(q, dq)[1][0]
            hi1 = b.acceleration_bounds(q + eps, dq)[1][0]
            gains.append(abs(hi1 - hi0) / eps)
        assert gains[1] == pytest.approx(1.0 / T**2, rel=1e-6)  # omega^2, rad/s^2 per rad
        assert gains[0] > 100.0 * gains[1]
    # moving fast towards the limit: never asks more than a_max of braking, and the
    # viability bound stays in force (never looser than the hard one)
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(-1.0, 1.0, n)
        v = rng.uniform(-2.0, 2.0, n)
        lo_h, hi_h = hard.acceleration_bounds(q, v)
        lo_s, hi_s = smooth.acceleration_bounds(q, v)
        ok = (lo_h < hi_h) & (lo_s < hi_s)  # (where a pair crossed, both are its midpoint)
        assert np.all(hi_s[ok] <= hi_h[ok] + 1e-12) and np.all(lo_s[ok] >= lo_h[ok] - 1e-12)
        viable = (v <= hard.viability_bounds(q)[1]) & (v >= hard.viability_bounds(q)[0])
        # from a viable state, braking at a_max (or better) stays admissible
        assert np.all(hi_s[viable & (v > 0)] >= -10.0 - 1e-9)
        assert np.all(lo_s[viable & (v < 0)] <= 10.0 + 1e-9)
    with pytest.raises(g.InputError, match="position_time_constant"):
        JointLimitBounds(*args, position_time_constant=-1.0)


@pytest.mark.slow
def test_joint_resting_on_its_limit_with_position_noise_does_not_chatter():
    """Elbow pushed against its limit, 1e-4 rad noise on the measured positions."""
    sc = load_scenario("joint-limit")
    robot = sc.robot
    out = {}
    for T in (None, 0.05):
        ctrl = sc.controller("qp", position_limit_time_constant=T)
        sim = sc.simulation(ctrl, mismatch=g.PlantMismatch(q_noise_std=1e-4, seed=1))
        log = sim.run(5.0).log
        late = log["t"][1:] > 3.0  # settled on the limit
        jump = np.abs(np.diff(log["tau_cmd"], axis=0)).max(axis=1)[late].max()  # N m per cycle
        excursion = max(np.max(log["q"] - robot.q_max), np.max(robot.q_min - log["q"]), 0.0)
        out[T] = (jump, excursion)
    assert out[0.05][0] < 1.0  # N m per 1 ms cycle
    assert out[0.05][1] < 1e-4  # rad
    assert out[None][0] > 5.0 * out[0.05][0]  # the one-step bound alone chatters


@pytest.mark.parametrize("backend", ["analytical", "qp"])
def test_kernels_option_selects_the_numpy_path_with_the_same_torque(scenario, robot, rng, backend):
    """``kernels="numpy"`` runs the whole cycle in numpy and gives the compiled path's torque."""
    opts = {"solver_budget": None} if backend == "qp" else {}
    slow = make_controller(backend, robot, scenario.stack, kernels="numpy", torque_limit_scale=0.15, **opts)
    fast = make_controller(backend, robot, scenario.stack, torque_limit_scale=0.15, **opts)
    assert slow.projector.backend == "numpy" and not slow.compiled_cycle
    for q, dq in _states(robot, rng, 6):
        for t in (0.0, 6.5, 36.0):
            np.testing.assert_allclose(slow.compute(q, dq, t).tau, fast.compute(q, dq, t).tau, atol=1e-8)


def test_kernels_option_is_validated(scenario, robot):
    with pytest.raises(g.UnknownNameError, match="numpy"):
        make_controller("qp", robot, scenario.stack, kernels="fortran")


def term_by_term_bounds(jb, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The joint bounds written term by term from the module docstring's formulas: the
    viability bound, the critically damped approach, the velocity approach (the oracle)."""
    lo_v, hi_v = jb.viability_bounds(q)
    lo = (lo_v - dq) / jb.dt
    hi = (hi_v - dq) / jb.dt
    if jb.position and jb.position_time_constant is not None:
        w = 1.0 / jb.position_time_constant
        hi_s = np.maximum(w * w * (jb.q_max - q) - 2.0 * w * dq, -jb.a_max)
        lo_s = np.minimum(w * w * (jb.q_min - q) - 2.0 * w * dq, jb.a_max)
        hi_s[~np.isfinite(jb.q_max)] = np.inf
        lo_s[~np.isfinite(jb.q_min)] = -np.inf
        hi = np.minimum(hi, hi_s)
        lo = np.maximum(lo, lo_s)
    if jb.velocity:
        hi = np.minimum(hi, (jb.v_max - dq) / jb.time_constant)
        lo = np.maximum(lo, (-jb.v_max - dq) / jb.time_constant)
    crossed = lo > hi  # no acceleration meets both: their midpoint
    lo, hi = lo.copy(), hi.copy()
    lo[crossed] = hi[crossed] = 0.5 * (lo[crossed] + hi[crossed])
    return lo, hi


@pytest.mark.parametrize("position", [True, False])
@pytest.mark.parametrize("velocity", [True, False])
@pytest.mark.parametrize("T", [None, 0.05])
def test_signed_joint_bounds_equal_the_term_by_term_formulas(rng, position, velocity, T):
    """The vectorised (signed) joint bounds give the term-by-term formulas' numbers,
    also with joints that have no position or velocity limit (the compiled core's bounds
    equal these along the joint-limit runs of tests/test_core.py)."""
    from gproj_qp.controllers.joint_limits import JointLimitBounds

    n = 7
    q_min, q_max = -rng.uniform(1.0, 3.0, n), rng.uniform(1.0, 3.0, n)
    q_min[2], q_max[5] = -np.inf, np.inf
    v_max = rng.uniform(1.0, 2.0, n)
    v_max[4] = np.inf
    jb = JointLimitBounds(
        q_min,
        q_max,
        v_max,
        rng.uniform(5.0, 20.0, n),
        1e-3,
        position=position,
        velocity=velocity,
        time_constant=0.02,
        position_time_constant=T,
    )
    for _ in range(200):
        q = rng.uniform(q_min.clip(-4), q_max.clip(None, 4))
        q[rng.integers(0, n)] = q_max[0] if rng.random() < 0.3 else q[0]
        dq = rng.normal(scale=2.0, size=n)
        lo, hi = jb.acceleration_bounds(q, dq)
        lo_r, hi_r = term_by_term_bounds(jb, q, dq)
        np.testing.assert_allclose(lo, lo_r, rtol=1e-14, atol=1e-9)
        np.testing.assert_allclose(hi, hi_r, rtol=1e-14, atol=1e-9)


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
@pytest.mark.parametrize("compiled", [None, False])
def test_a_new_controller_has_solved_once_and_forgotten_it(scenario, robot, formulation, compiled):
    """The first real cycle must not pay for the solver's first cold solve (on the LWR in
    Python it alone took ~1 ms, twice the default budget): the controller solves the QP once
    at q0 when it is built, then forgets it -- counters, clock and fault state untouched."""
    stack = load_scenario("icra2015-static").stack
    stack._clock = 3.0
    ctrl = make_controller("qp", robot, stack, formulation=formulation, compiled_cycle=compiled)
    assert (ctrl.cycles, ctrl.fallbacks, ctrl.solves) == (0, 0, 0)
    assert stack._clock == 3.0
    assert ctrl._last_good_tau is None
    assert ctrl.skip_solve_when_feasible is True
    if ctrl.compiled_cycle:
        assert ctrl._cycle.c.solves == 1  # the core's own count: the priming solve
        assert ctrl._cycle.c.skip_solve_when_feasible is True
        assert ctrl._cycle.c.budget == pytest.approx(ctrl.solver_budget)
    else:
        assert ctrl.solver._qps  # the solver set up for this problem's shape
    res = ctrl.compute(robot.q0 + 0.1, np.full(robot.nv, 0.05), t=6.5)
    assert not res.fallback, res.message


def test_solver_settings_changed_after_construction_reach_the_compiled_cycle(scenario, robot):
    ctrl = make_controller("qp", robot, scenario.stack)
    if not ctrl.compiled_cycle:
        pytest.skip(f"the compiled cycle does not run here: {ctrl.compiled_cycle_reason}")
    ctrl.solver_budget = 2e-4
    ctrl.skip_solve_when_feasible = False
    assert ctrl._cycle.c.budget == pytest.approx(2e-4)
    assert ctrl._cycle.c.skip_solve_when_feasible is False
    ctrl.solver_budget = None
    assert ctrl._cycle.c.budget <= 0.0
    with pytest.raises(g.InputError, match="solver_budget"):
        ctrl.solver_budget = -1.0


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
@pytest.mark.parametrize("compiled", [None, False])
def test_task_deviation_says_which_task_paid_for_a_binding_limit(robot, formulation, compiled):
    """The limits bind at a random state: the deviation is the distance between the QP's
    command and the one the same controller gives without limits (an independent solve)."""
    sc = load_scenario("icra2015-tight-limits")
    opts = {"formulation": formulation, "solver_budget": None, "compiled_cycle": compiled}
    ctrl = sc.controller("qp", **opts)
    free = sc.controller("qp", torque_limits=False, position_limits=False, velocity_limits=False, **opts)
    rng = np.random.default_rng(5)
    paid = 0
    for _ in range(12):
        q = sc.robot.q0 + rng.normal(0.0, 0.3, 7)
        dq = rng.normal(0.0, 0.5, 7)
        a, b = ctrl.compute(q, dq, 6.5), free.compute(q, dq, 6.5)
        dev = a.task_deviation
        assert dev is not None and dev.shape == (3, 2)
        assert np.array_equal(b.task_deviation, np.zeros((3, 2)))  # nothing to yield to
        if a.status == "unconstrained":
            assert np.array_equal(dev, np.zeros((3, 2)))
            continue
        paid += 1
        J = ctrl.last_jacobian.copy()
        for i, r in enumerate(ctrl._rows):
            if formulation == "wrench":
                want = np.linalg.norm(a.task_commands[i] - b.task_commands[i])
                base = np.linalg.norm(b.task_commands[i])
            else:
                y, y0 = a.task_accelerations[i], b.task_accelerations[i]
                want, base = np.linalg.norm(J[r] @ (y - y0)), np.linalg.norm(J[r] @ y0)
            assert dev[i, 0] == pytest.approx(want, rel=1e-6, abs=1e-8)
            assert dev[i, 1] == pytest.approx(want / base, rel=1e-6, abs=1e-8)
        assert dev[:, 0].max() > 1e-3  # a binding limit moved some task
    assert paid >= 3
    ana = make_controller("analytical", robot, sc.stack)
    assert ana.compute(robot.q0, np.zeros(7), 0.0).task_deviation is None


def test_the_run_summary_names_the_tasks_the_limits_moved(tmp_path):
    sc = load_scenario("icra2015-tight-limits")
    m = g.experiment.run_scenario(sc, "qp", tmp_path, duration=25.0, figures=True).metrics
    assert (tmp_path / "task_deviation.png").stat().st_size > 20_000  # drawn because a task was moved
    dev = m["task_deviation"]
    assert set(dev) == {"posture", "ee", "elbow"}
    # the limits bind in the 0.3 s transitions: the Cartesian tasks pay (the posture, at the
    # bottom with one free direction left, cannot absorb a torque limit)
    assert dev["ee"]["cycles_moved"] > 50 and dev["elbow"]["cycles_moved"] > 50
    assert all(d["max"] is None or d["max"] >= 0.0 for d in dev.values())
    out = subprocess.run(
        [sys.executable, "-m", "gproj_qp", "run", "icra2015-tight-limits", "--backend", "qp", "--duration", "20",
         "--out", str(tmp_path / "cli"), "--no-figures", "--quiet"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert "the limits moved" in out.stdout


@pytest.mark.parametrize("use_core", [False, True])
def test_the_active_set_step_settles_on_a_degenerate_vertex(use_core, monkeypatch):
    """An unloaded contact point: f_z >= 0 and its four pyramid rows hold at f = 0, five rows
    on three forces (their multipliers are not unique). The dependent rows are found (the
    numpy reference and the core's LDLT alike) and set free; the step reaches the exact
    optimum, where a plain solve of the singular system gives up."""
    from gproj_qp.controllers import qp_problem as qpp

    if use_core:
        from conftest import require_core

        require_core()
    monkeypatch.setattr(qpp, "_core_rows", use_core)
    mu = 0.7 / np.sqrt(2.0)
    C = np.array([[0, 0, 1], [1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]], dtype=float)
    lo = np.array([0.0, -1e20, -1e20, -1e20, -1e20])
    hi = np.array([1e20, 0.0, 0.0, 0.0, 0.0])
    H = np.diag([1.0, 2.0, 3.0])
    g_ = -H @ np.array([0.3, -0.2, -1.0])  # the unconstrained optimum pulls the force below the floor
    problem = qpp.QPProblem(H, g_, C, lo, hi)
    side = np.array([-1, 1, 1, 1, 1])  # all five at their bound: the solver's answer x = 0
    out = qpp.active_set_solve(problem, side)
    assert out is not None
    x, side_out, _ = out
    np.testing.assert_allclose(x, 0.0, atol=1e-12)  # the optimum: no force
    # KKT with the rows kept: the multipliers of the kept rows have the right signs
    S = C[side_out != 0] @ np.linalg.inv(H) @ C[side_out != 0].T
    assert np.linalg.matrix_rank(S) == int(np.sum(side_out != 0))  # no dependent row left
    dep = qpp._dependent_rows(C @ np.linalg.inv(H) @ C.T)
    assert len(dep) == 2  # five rows of rank three
