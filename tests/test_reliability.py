"""Reliability: faults at run time, singularities, model mismatch and noise, long runs,
bad input at every boundary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.controllers import make_controller
from gproj_qp.controllers.qp_problem import QPSolution
from gproj_qp.controllers.solvers import QPSolver
from gproj_qp.experiment import run_scenario
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario
from gproj_qp.simulation import PlantMismatch, Simulation
from gproj_qp.soak import soak

BACKENDS = [("analytical", {}), ("qp", {"formulation": "wrench"}), ("qp", {"formulation": "dynamics"})]


def _paper_stack(robot, ee_target=(0.6762, 0.047, 0.3781)):
    return g.TaskStack(
        [
            g.PostureTask("posture", robot, kp=5.0, kd=0.01, accel_kp=9.0, accel_kd=6.0),
            g.PositionTask("ee", robot, "ee", ee_target, kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0),
            g.PositionTask(
                "elbow", robot, "elbow", [0.0866, 0.0, 0.701], kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0
            ),
        ],
        priority="ee > elbow > posture",
    )


@pytest.mark.parametrize(("backend", "opts"), BACKENDS)
def test_non_finite_state_falls_back_and_never_sends_nan(robot, backend, opts):
    ctrl = make_controller(backend, robot, _paper_stack(robot), **opts)
    ok = ctrl.compute(robot.q0, np.zeros(7), 0.0)
    assert not ok.fallback
    q = robot.q0.copy()
    q[2] = np.nan
    res = ctrl.compute(q, np.zeros(7), 0.001)
    assert res.fallback
    assert res.status == "non-finite state"
    assert np.all(np.isfinite(res.tau))
    np.testing.assert_array_equal(res.tau, ok.tau)  # the last valid torque: one bad cycle, no jump
    res = ctrl.compute(robot.q0, np.full(7, np.inf), 0.002)
    assert res.fallback
    assert not ctrl.compute(robot.q0, np.zeros(7), 0.003).fallback  # recovers at once
    # after fault_hold_cycles failures in a row: gravity compensation at the last valid q
    gravity = np.clip(robot.state().gravity, -robot.tau_max, robot.tau_max)
    taus = [ctrl.compute(q, np.zeros(7), 0.004 + 0.001 * k).tau for k in range(ctrl.fault_hold_cycles + 1)]
    for tau in taus[:-1]:
        assert np.abs(tau - gravity).max() > 1e-3
    np.testing.assert_allclose(taus[-1], gravity)
    at_once = make_controller(backend, robot, _paper_stack(robot), fault_hold_cycles=0, **opts)
    at_once.compute(robot.q0, np.zeros(7), 0.0)
    np.testing.assert_allclose(at_once.compute(q, np.zeros(7), 0.001).tau, gravity)
    strict = make_controller(backend, robot, _paper_stack(robot), on_fault="raise", **opts)
    with pytest.raises(g.ControlFault, match="non-finite state"):
        strict.compute(q, np.zeros(7), 0.0)


class _GoesNaN(g.Trajectory):
    dim = 3

    def sample(self, t):
        p = np.array([0.6, 0.05, 0.4]) if not 0.5 <= t < 0.6 else np.full(3, np.nan)
        return p, np.zeros(3), np.zeros(3)


@pytest.mark.parametrize(("backend", "opts"), BACKENDS)
def test_a_non_finite_target_is_diagnosed_flagged_and_the_run_goes_on(tmp_path, robot, backend, opts):
    ctrl = make_controller(backend, robot, _paper_stack(robot, _GoesNaN()), **opts)
    messages = []

    def hook(t, res):
        if res.fallback:
            messages.append(res.message)

    log = Simulation(ctrl).run(1.0, out=tmp_path, on_cycle=hook).log
    assert len(messages) == 100  # [0.5, 0.6) s at 1 kHz
    assert "task 'ee' gave a non-finite error" in messages[0]
    assert np.all(np.isfinite(log["tau_cmd"]))
    assert np.all(np.isfinite(log["q"]))
    assert int(log["fallback"].sum()) == 100
    assert (tmp_path / "log.npz").exists()


class _BrokenSolver(QPSolver):
    """A solver that fails every solve (a user's solver may)."""

    name = "broken"

    def solve(self, problem, x0=None, *, deadline=None):
        out = QPSolution(None, False, "error", 0.0, 0)
        out.failure, out.reason = "error", "broken raised an internal error"
        return out


def test_a_run_with_failed_qps_still_writes_log_and_metrics(tmp_path):
    sc = load_scenario("icra2015-static")
    out = run_scenario(
        sc, "qp", tmp_path, duration=0.3, figures=False,
        controller_options={"solver": _BrokenSolver(), "skip_solve_when_feasible": False, "warm_active_set": False},
    )  # fmt: skip
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["fallback_cycles"] == 300 == out.metrics["fallback_cycles"]
    assert m["partial"] is False
    assert np.all(np.isfinite(load_log(tmp_path)["tau_cmd"]))


# --------------------------------------------------------------------------- singularities
def _stretch(robot):
    """ee target driven radially out beyond the arm's reach and back: the elbow (q4 -> 0)
    and the wrist straighten, the ee Jacobian loses rank."""
    S = np.array([0.0, 0.0, 0.3105])
    p0 = robot.state().frame_position(robot.frame_id("ee")).copy()
    far = S + (p0 - S) / np.linalg.norm(p0 - S) * 0.95
    out_, back = g.MinimumJerk(p0, far, 0.5, 2.0), g.MinimumJerk(far, p0, 3.0, 2.0)

    class Leg(g.Trajectory):
        dim = 3

        def sample(self, t):
            return (out_ if t < 3.0 else back).sample(t)

    return _paper_stack(robot, Leg())


def _shoulder(robot):
    """The elbow target passes over the shoulder axis: q2 through 0 (upright upper arm)."""
    e0 = robot.state().frame_position(robot.frame_id("elbow")).copy()
    traj = g.MinimumJerk(e0, np.array([-e0[0], 0.0, e0[2]]), 0.5, 3.0)
    return g.TaskStack(
        [
            g.PostureTask("posture", robot, kp=5.0, kd=0.01, accel_kp=9.0, accel_kd=6.0),
            g.PositionTask("elbow", robot, "elbow", traj, kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0),
        ],
        priority="elbow > posture",
    )


def _wrist(robot):
    """A joint-space move of the wrist through q6 = 0 (joints 5 and 7 aligned) under an
    ee task: the stacked Jacobian loses rank on the way."""
    q1 = robot.q0.copy()
    q1[5] = 0.6
    return g.TaskStack(
        [
            g.PostureTask(
                "posture", robot, g.MinimumJerk(robot.q0, q1, 0.5, 3.0), kp=30.0, kd=1.0, accel_kp=25.0, accel_kd=10.0
            ),
            g.PositionTask("ee", robot, "ee", [0.5, 0.0, 0.5], kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0),
        ],
        priority="posture > ee",
    )


@pytest.mark.parametrize("case", ["stretch", "shoulder", "wrist"])
@pytest.mark.parametrize(("backend", "opts"), BACKENDS)
def test_trajectories_through_singularities_keep_torques_finite_bounded_and_smooth(robot, case, backend, opts):
    stack = {"stretch": _stretch, "shoulder": _shoulder, "wrist": _wrist}[case](robot)
    opts = dict(opts, solver_budget=None) if backend == "qp" else opts  # no pause counts as a failure
    ctrl = make_controller(backend, robot, stack, **opts)
    sim = Simulation(ctrl)
    log = sim.run(5.5).log
    assert int(log["fallback"].sum()) == 0, sim.faults.sentences()
    q, tau = log["q"], log["tau_cmd"]
    # the trajectory did reach the singularity
    joint = {"stretch": 3, "shoulder": 1, "wrist": 5}[case]
    assert np.min(np.abs(q[:, joint])) < 0.035
    assert np.all(np.isfinite(tau))
    assert int(log["fallback"].sum()) == 0
    assert np.max(np.abs(tau) / robot.tau_max) < 1.0
    # no jump: the largest torque change per 1 ms cycle. The dynamics formulation's
    # acceleration-level ee task pulls hardest into the stretched arm; when the
    # straightening wrist reaches its velocity limit the QP caps it by changing the task
    # accelerations, which moves j2's torque by up to ~7 N m in a cycle (4 % of its range)
    step = np.max(np.abs(np.diff(tau, axis=0)))
    assert step < (10.0 if opts.get("formulation") == "dynamics" else 1.5), step


# --------------------------------------------------------------------------- mismatch
@pytest.mark.slow
@pytest.mark.parametrize(("backend", "opts"), BACKENDS[:2])
def test_model_mismatch_and_noise_stay_stable_through_the_paper_sequence(tmp_path, backend, opts):
    sc = load_scenario("icra2015-static")
    sc.mismatch = PlantMismatch(mass_scale=1.2, payload_mass=1.0, q_noise_std=1e-4, seed=3)
    opts = dict(opts, solver_budget=None) if backend == "qp" else opts  # no pause counts as a failure
    m = run_scenario(sc, backend, tmp_path, figures=False, controller_options=opts).metrics
    assert m["fallback_cycles"] == 0
    log = load_log(tmp_path)
    assert np.all(np.isfinite(log["tau_cmd"]))
    if backend == "qp":
        assert m["max_torque_ratio"] <= 1.0 + 1e-6
        # the sagging arm rests on joint 2's limit: the QP keeps it there to within the
        # position noise (its bounds see the noisy q and the nominal model)
        assert m["joint_limit_violation"] < 1e-3
    # gravity is compensated with the wrong masses and the paper's gains have no integral
    # action: every task sags (the top Cartesian task by ~7-9 cm, see the README), but it
    # stays bounded and the arm settles: no oscillation is left at the end of the run
    for ph in m["phases"]:
        for top in ph["top_tasks"]:
            assert ph["steady_state_error"][top] < (2.0 if top == "posture" else 0.15), (ph["label"], top)
    last = log["t"] > log["t"][-1] - 1.0
    assert np.max(np.abs(log["dq"][last])) < 0.02


def test_mismatch_changes_the_plant_not_the_model(robot):
    m0 = robot.mj_model.body_mass.copy()
    ctrl = make_controller("analytical", robot, _paper_stack(robot))
    sim = Simulation(ctrl, mismatch=PlantMismatch(mass_scale=1.2, payload_mass=1.0))
    np.testing.assert_allclose(sim.plant.body_mass[2:-1], 1.2 * m0[2:-1])  # the moving links
    assert sim.plant.body_mass[1] == m0[1]  # the fixed base is not part of the dynamics
    assert sim.plant.body_mass[-1] == pytest.approx(1.2 * m0[-1] + 1.0)
    np.testing.assert_array_equal(robot.mj_model.body_mass, m0)  # the model file's copy is untouched
    with pytest.raises(g.RangeError, match="mass_scale must be > 0"):
        PlantMismatch(mass_scale=0.0)


# --------------------------------------------------------------------------- long runs
@pytest.mark.parametrize(("backend", "formulation"), [("analytical", "wrench"), ("qp", "wrench"), ("qp", "dynamics")])
def test_short_soak(backend, formulation):
    # no solver budget: a pause of the shared machine must not count as a fallback here
    rep = soak(
        backend,
        30.0,
        seed=1,
        formulation=formulation,
        controller_options={"solver_budget": None} if backend == "qp" else None,
    )
    assert rep.cycles == 30000
    assert rep.events >= 4
    assert rep.non_finite_torques == 0
    assert rep.fallback_cycles == 0
    if backend == "qp":
        assert rep.max_torque_ratio <= 1.0 + 1e-6
        assert rep.max_joint_excursion <= 1e-8
    assert rep.max_joint_excursion < 1e-3
    assert len(rep.minute_rss_mb) >= 1
    assert len(rep.minute_p99_us) == len(rep.minute_median_us) >= 1
    assert all(p >= m > 0.0 for p, m in zip(rep.minute_p99_us, rep.minute_median_us))
    assert "p99" in rep.summary()


# --------------------------------------------------------------------------- bad input
def test_bad_input_at_the_python_boundary(robot):
    st = g.RobotState(robot)
    with pytest.raises(g.ShapeError, match=r"q must have shape \(7,\), got shape \(6,\)"):
        st.update(np.zeros(6), np.zeros(7))
    with pytest.raises(g.NonFiniteError, match=r"dq must be finite; entries \[0\]"):
        st.update(np.zeros(7), [np.nan, 0, 0, 0, 0, 0, 0])
    ctrl = make_controller("analytical", robot, _paper_stack(robot))
    with pytest.raises(g.InputError, match=r"q and dq must have shape \(7,\)"):
        ctrl.compute(np.zeros(3), np.zeros(7), 0.0)
    with pytest.raises(g.UnknownBackendError, match="unknown backend 'mpc'; valid backends are: 'analytical', 'qp'"):
        make_controller("mpc", robot, _paper_stack(robot))
    with pytest.raises(
        g.InputError,
        match=r"control_rate 700 Hz must be the plant rate 1000 Hz \(step 1 ms\) divided by a whole number: 1000, 500",
    ):
        Simulation(ctrl, control_rate=700.0)
    with pytest.raises(
        g.InputError, match=r"control_rate 500 Hz differs from the controller's control period 1 ms .*control_dt=0.002"
    ):
        Simulation(ctrl, control_rate=500.0)
    slow = make_controller("analytical", robot, _paper_stack(robot), control_dt=0.002)
    assert Simulation(slow).steps_per_cycle == 2
    with pytest.raises(g.RangeError, match="duration must be > 0"):
        Simulation(ctrl).run(-1.0)
    with pytest.raises(g.RangeError, match=r"torque_limit_scale must be <= 10"):
        make_controller("qp", robot, _paper_stack(robot), torque_limit_scale=50.0)
    with pytest.raises(g.InputError, match=r"stack must be a non-empty gproj_qp\.TaskStack"):
        make_controller("analytical", robot, g.TaskStack())
    with pytest.raises(g.InputError, match="on_fault must be 'fallback' or 'raise'"):
        make_controller("analytical", robot, _paper_stack(robot), on_fault="ignore")


def _cli(*args):
    exe = Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True)


def test_bad_input_at_the_cli(tmp_path):
    out = _cli("run", "icra2015-static", "--backend", "mpc")
    assert out.returncode == 2 and "invalid choice: 'mpc'" in out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[scenario]\nname = "x"\n[[tasks]]\nname = "p"\ntype = "posture"\nkp = -1.0\nkd = 0.1\n'
        '[[phases]]\npriority = "p"\nhold = 1.0\n'
    )
    out = _cli("run", str(bad), "--duration", "0.1")
    assert out.returncode == 2
    assert f"{bad}: [tasks[0] (p)] task 'p': kp must be > 0, got -1.0" in out.stderr
    out = _cli("run", "icra2015-static", "--duration", "-2")
    assert out.returncode == 2 and "duration must be > 0" in out.stderr
    out = _cli("info", "ur10")
    assert out.returncode == 2 and "unknown robot 'ur10'" in out.stderr
