"""The QP's lexicographic priority mode: strict levels under binding limits.

What is checked: the levels of a priority matrix and the convex decomposition of a
transition; that the mode is the weighted mode exactly when no limit binds (a hold); that
its top level is the optimum of an independent QP that holds only the limits and the top
task (built here from the model, solved by another solver); that the torque meets the
limits and has no step where a transition begins or ends; the CLI switch.
"""

from __future__ import annotations

import numpy as np
import pytest
from lexicographic_oracle import best_level_wrench

import gproj_qp as g
from gproj_qp.cli import main
from gproj_qp.priority import PriorityMatrix
from gproj_qp.scenario import load_scenario
from gproj_qp.simulation import Simulation
from gproj_qp.transitions import PrioritySchedule

NAMES = ("posture", "ee", "elbow")


def test_levels_follow_the_strict_relations():
    assert PriorityMatrix.from_order("ee > elbow > posture", names=NAMES).levels() == ((1,), (2,), (0,))
    A = PriorityMatrix.from_spec(NAMES, "ee > posture", removed=["elbow"])
    assert A.levels() == ((1,), (0,), (2,))  # the removed task comes last
    free = PriorityMatrix.from_spec(NAMES, "ee > posture, elbow")  # elbow free of both
    assert free.levels() == ((1, 2), (0,))
    soft = PriorityMatrix.from_order("ee > elbow > posture", names=NAMES).with_soft("elbow", "ee", 0.4)
    assert soft.levels() == ((1, 2), (0,))  # a soft pair shares a level


def test_a_transition_is_a_convex_combination_of_its_ends():
    s = PrioritySchedule(PriorityMatrix.from_order("posture > ee > elbow", names=NAMES))
    s.add(PriorityMatrix.from_order("ee > elbow > posture", names=NAMES), 1.0, 2.0)
    for t in (0.5, 1.0, 1.3, 1.999, 2.0, 3.0):
        parts = s.vertices_at(t)
        assert sum(w for w, _ in parts) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(sum(w * A for w, A in parts), s.values_at(t), atol=1e-15)
        assert len(parts) == (2 if 1.0 < t < 2.0 else 1)
        for _, A in parts:  # every end is a strict matrix with levels
            assert set(np.unique(A)) <= {0.0, 1.0}


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
def test_lexicographic_is_the_weighted_mode_when_no_limit_binds(formulation):
    sc = load_scenario("icra2015-static")
    logs = {}
    for mode in ("weighted", "lexicographic"):
        ctrl = sc.controller("qp", formulation=formulation, priority_mode=mode, compiled_cycle=False)
        logs[mode] = Simulation(ctrl).run(1.0).log  # the first hold: the limits are far
    assert not logs["weighted"]["n_active"].any()
    np.testing.assert_array_equal(logs["lexicographic"]["tau_cmd"], logs["weighted"]["tau_cmd"])


@pytest.fixture(scope="module")
def tight_runs():
    """The tight-limits swap (ee goes on top at 5.0-5.3 s while the limits bind), both modes."""
    sc = load_scenario("icra2015-tight-limits")
    out = {}
    for mode in ("weighted", "lexicographic"):
        ctrl = sc.controller("qp", priority_mode=mode, compiled_cycle=False, solver_budget=None)
        out[mode] = (ctrl, Simulation(ctrl).run(5.6).log)
    return sc, out


def test_the_torque_meets_the_limits_and_has_no_step_at_the_transition_ends(tight_runs):
    _, runs = tight_runs
    ctrl, log = runs["lexicographic"]
    assert not log["fallback"].any()
    assert np.max(np.abs(log["tau_cmd"]) - ctrl.tau_limit) <= 1e-9
    t = log["t"]
    assert (log["n_active"][(t > 5.0) & (t < 5.3)] > 0).any(), "the limits must bind during the swap"
    step = np.abs(np.diff(log["tau_cmd"], axis=0)).max(axis=1)  # step[k]: from cycle k to k + 1
    for edge in (5.0, 5.3):  # the cycles around where the blend starts and ends
        k = int(np.searchsorted(t, edge))
        around = step[k - 3 : k + 3]
        assert around.max() < 0.2, f"torque step {around.max():.3g} N m at the transition's edge {edge} s"


def test_the_top_level_is_the_optimum_of_an_independent_qp(tight_runs, robot):
    """In the hold after the swap's end matrix (ee > elbow > posture) the top task ee gets what
    an independent QP with only the limits and ee gives it, at states where the limits bind."""
    sc, runs = tight_runs
    _, log = runs["weighted"]
    t = log["t"]
    final = sc.stack.build_matrix("ee > elbow > posture")
    stack = g.TaskStack([sc.stack.task(n) for n in sc.stack.names], priority=final)
    lex = g.make_controller(
        "qp", robot, stack, priority_mode="lexicographic", solver_budget=None, torque_limit_scale=0.2, singular_band=0.0
    )
    wtd = g.make_controller(
        "qp", robot, stack, solver_budget=None, torque_limit_scale=0.2, compiled_cycle=False, singular_band=0.0
    )
    k_ee = stack.index("ee")
    checked = worse = 0
    for k in np.flatnonzero((t > 5.0) & (t < 5.5))[::10]:
        q, dq, tk = log["q"][k], log["dq"][k], float(t[k])
        r = lex.compute(q, dq, tk)
        assert not r.fallback
        if not r.active:
            continue
        w_oracle, w_star = best_level_wrench(robot, lex, stack, q, dq, tk, ["ee", "elbow", "posture"], {})
        if w_oracle is None:
            continue
        w_lex = r.task_commands[k_ee]
        scale = 1.0 + np.linalg.norm(w_star)
        assert np.linalg.norm(w_lex - w_oracle) <= 1e-5 * scale, (tk, w_lex, w_oracle, w_star)
        w_wtd = wtd.compute(q, dq, tk).task_commands[k_ee]
        worse += np.linalg.norm(w_wtd - w_oracle) > 1e-3 * scale
        checked += 1
    assert checked >= 5, f"only {checked} states with binding limits were checked"
    assert worse >= 1, "the weighted mode should give the top task less than its best at some state"


def test_the_priority_mode_is_a_cli_and_scenario_option(tmp_path, capsys):
    assert main(["run", "icra2015-static", "--priority-mode", "lexicographic", "--duration", "0.05",
                 "--out", str(tmp_path / "r"), "--no-figures"]) == 0  # fmt: skip
    import json

    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["backend"] == "qp" and m["priority_mode"] == "lexicographic"
    assert "selects the QP backend" in capsys.readouterr().err
    sc = load_scenario("icra2015-tight-limits-lexicographic")
    assert sc.controller("qp").priority_mode == "lexicographic"
    with pytest.raises(g.GprojError, match="priority mode"):
        sc.controller("qp", priority_mode="strict")


def test_the_log_metrics_and_summary_name_the_active_constraints(tmp_path, capsys):
    """The run log keeps which constraint row was active at which bound, metrics.json who
    paid for each, the summary says it, and task_deviation.png draws the rows."""
    import json

    out = tmp_path / "r"
    assert main(["run", "icra2015-tight-limits", "--backend", "qp", "--duration", "17.7", "--out", str(out)]) == 0
    from gproj_qp.runlog import load_log

    log = load_log(out)
    schema = json.loads((out / "log_schema.json").read_text())
    labels = schema["meta"]["active_labels"]
    assert labels[:7] == [f"tau[j{k}]" for k in range(1, 8)] and len(labels) == log["active"].shape[1] == 14
    j2 = labels.index("tau[j2]")
    on = log["active"][:, j2] == 1.0
    assert on.sum() > 100 and np.all((log["t"][on] > 17.3) & (log["t"][on] < 17.7))
    np.testing.assert_array_equal(np.abs(log["active"]).sum(axis=1)[~log["fallback"].astype(bool)],
                                  log["n_active"][~log["fallback"].astype(bool)])  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    entry = m["active_constraints"]["tau[j2]<="]
    assert entry["cycles"] == int(on.sum()) and entry["tasks_moved"]["ee"] > 0 and entry["tasks_moved"]["posture"] == 0
    assert "active constraints: tau[j2]<= in" in capsys.readouterr().out
    assert (out / "task_deviation.png").exists()


def test_an_infeasible_problem_names_the_smallest_conflicting_set(robot):
    from gproj_qp.controllers.qp_controller import LinearConstraint
    from gproj_qp.controllers.qp_problem import QPProblem, conflicting_set

    # rows: x0 >= 1, x0 + x1 <= 0, x1 >= 0 (these three conflict), x1 <= 5 (not part of it)
    C = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    p = QPProblem(
        np.eye(2), np.zeros(2), C, np.array([1.0, -np.inf, 0.0, -np.inf]), np.array([np.inf, 0.0, np.inf, 5.0])
    )
    assert sorted(conflicting_set(p)) == [(0, -1), (1, 1), (2, -1)]
    p.u[1] = 2.0  # now they can hold
    assert conflicting_set(p) is None

    sc = load_scenario("icra2015-static")
    impossible = LinearConstraint.make("impossible", "tau", np.eye(1, 7), 2 * robot.tau_max[0], np.inf, 7)
    ctrl = sc.controller("qp", constraints=[impossible])
    res = sc.simulation(ctrl).run(0.02)
    assert not res.faults["by_status"]  # solved: the constraint relaxed ("limited"), the limits held
    why = res.faults["limited"]["conflict"]
    assert "constraint(s) cannot hold together" in why and "user constraint impossible[0] >= 352 N m" in why
    counters = (ctrl.cycles, ctrl.solves, ctrl.fallbacks)
    assert ctrl.explain_infeasible(robot.q0, np.zeros(7), 0.5) == why
    assert (ctrl.cycles, ctrl.solves, ctrl.fallbacks) == counters  # a diagnosis leaves no trace
    fine = sc.controller("qp")
    assert fine.explain_infeasible(robot.q0, np.zeros(7), 0.5) == ""


def test_the_shipped_scenario_where_the_weighted_mode_sacrifices_the_top_task(robot):
    """icra2015-ee-on-top-tight-limits, 1 s closed loop in each mode: at every cycle where a
    limit binds, the ee's wrench against the best an independent QP holding only the limits
    allows it. Lexicographic: within 1e-6 m of equivalent position error (|dw| / kp);
    weighted: visibly short of it (more than 1 N, i.e. over 3 mm equivalent)."""
    sc = load_scenario("icra2015-ee-on-top-tight-limits")
    kp = 300.0  # the ee's gain [N/m]
    k_ee = sc.stack.index("ee")
    short = {}
    for mode in ("weighted", "lexicographic"):
        ctrl = sc.controller("qp", priority_mode=mode, singular_band=0.0, solver_budget=None, compiled_cycle=False)
        log = Simulation(ctrl).run(1.0).log
        gaps = []
        for k in np.flatnonzero(log["n_active"] > 0):
            q, dq, tk = log["q"][k], log["dq"][k], float(log["t"][k])
            r = ctrl.compute(q, dq, tk)  # the cycle again, at the run's own state
            best, _ = best_level_wrench(robot, ctrl, sc.stack, q, dq, tk, ["ee", "elbow", "posture"], {})
            assert best is not None
            gaps.append(float(np.linalg.norm(r.task_commands[k_ee] - best)))
        assert len(gaps) >= 20, f"{mode}: only {len(gaps)} binding cycles"
        short[mode] = max(gaps)
    assert short["lexicographic"] / kp <= 1e-6, short
    assert short["weighted"] > 1.0, short


def test_the_joint_limit_run_names_j4s_bound_while_it_is_active(tmp_path, capsys):
    import json

    out = tmp_path / "jl"
    assert main(["run", "joint-limit", "--backend", "qp", "--duration", "2", "--out", str(out), "--no-figures"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    entry = m["active_constraints"]["ddq[j4]<="]
    assert entry["limit"] == "q_max[j4]" and entry["limit_kind"] == "position limit, viability"
    assert entry["cycles"] > 1000 and entry["tasks_moved"]["posture"] > 1000
    assert "ddq[j4]<= (q_max[j4]: position limit, viability) in" in capsys.readouterr().out


def test_the_dynamics_formulation_cascade_meets_the_limits_while_a_joint_bound_binds():
    sc = load_scenario("joint-limit")  # the posture pushes j4 into its position limit
    ctrl = sc.controller("qp", formulation="dynamics", priority_mode="lexicographic", solver_budget=None)
    log = Simulation(ctrl).run(1.0).log
    assert not log["fallback"].any()
    assert (log["n_active"] > 0).sum() >= 5, "the limits must bind"
    assert np.max(np.abs(log["tau_cmd"]) - ctrl.tau_limit) <= 1e-9
    assert ctrl.solves >= int((log["n_active"] > 0).sum())
    assert np.max(log["q"][:, 3]) <= sc.robot.q_max[3] + 1e-6  # the bound holds


def test_a_cascade_out_of_its_budget_fails_the_cycle_safely(robot):
    """The budget is checked after each level: out of it, the cycle fails like any solve out
    of its budget (flagged, the safe torque), the stop counted; the default budget of the
    mode is a 20 ms stall guard."""
    sc = load_scenario("icra2015-ee-on-top-tight-limits")
    log = Simulation(sc.controller("qp")).run(0.02).log
    k = int(np.flatnonzero(log["n_active"] > 0)[0])
    q, dq, t = log["q"][k], log["dq"][k], float(log["t"][k])
    assert sc.controller("qp", priority_mode="lexicographic").solver_budget == 2e-2
    full = sc.controller("qp", priority_mode="lexicographic", solver_budget=None)
    tight = sc.controller("qp", priority_mode="lexicographic", solver_budget=1e-9)
    a, b = full.compute(q, dq, t), tight.compute(q, dq, t)
    assert not a.fallback and a.active
    assert b.fallback and b.status == "qp failed (budget exceeded)" and "after level 1 of 3" in b.message
    assert (full.cascades_stopped, tight.cascades_stopped) == (0, 1)
    np.testing.assert_array_equal(b.tau, tight.safe_torque())
