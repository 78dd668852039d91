"""Strict priorities are recovered: by the projectors, by every backend at every cycle,
and in closed loop against an independent lexicographic solution.

What is guaranteed, precisely (and tested here):

* projector level: with binary alphas, ``P_i = I - J_H^+ J_H`` (``J_H``: the tasks
  strictly above ``i``), on the LWR's own Jacobians along trajectories;
* controller level, at every cycle, with or without active torque and joint limits:
  for every strict pair ``h > l``, the lower task's contribution has no component in the
  higher task's row space -- ``J_h P_l J_l^T w_l = 0`` for the analytical and ``wrench``
  backends (whatever wrench ``w_l`` the QP chose), ``J_h P_l ddq_l = 0`` for ``dynamics``
  (the lower task changes no higher task's acceleration). This is exact up to rounding
  (which near a singular configuration is ~eps/rtol, 1e-8 relative); with the
  controllers' default singular band ``b`` (1e-3) it holds up to ``||D_h J_h P_l|| <= b``
  (``D_h`` normalises the rows of ``J_h``): only directions that the higher task can
  barely act on leak;
* closed loop: every phase drives its top task to ~0, and the lower tasks settle where a
  lexicographic optimisation of the same static problem puts them.

What the limits change: the QP meets them by changing the task commands (wrenches or
accelerations), weighting each strict level 10 times more than the level below; so a
higher task gives way only where the lower ones cannot make room, and the structure above
still holds for whatever commands result.
"""

from __future__ import annotations

import copy
import pathlib
import sys

import numpy as np
import pytest
from lexicographic_oracle import lexicographic_solution

import gproj_qp as g
from gproj_qp.experiment import run_scenario
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario, scenario_from_dict
from gproj_qp.simulation import Simulation

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def classical(JH: np.ndarray) -> np.ndarray:
    return np.eye(JH.shape[1]) - np.linalg.pinv(JH, rcond=1e-10) @ JH


def strict_pairs(alpha: np.ndarray) -> list[tuple[int, int]]:
    """(h, l) with l strictly below h and both active."""
    nt = alpha.shape[0]
    return [
        (h, l)
        for l in range(nt)
        for h in range(nt)
        if h != l and alpha[l, h] == 1.0 and alpha[l, l] == 0.0 and alpha[h, h] == 0.0
    ]


def test_binary_alphas_give_classical_projectors_along_an_lwr_trajectory(robot):
    sc = load_scenario("icra2015-lemniscate")
    log = Simulation(sc.controller("analytical")).run(12.0).log
    sp = g.StackProjector(sc.stack.block_sizes, robot.nv)
    orders = ["posture > ee > elbow", "ee > elbow > posture", "elbow > ee > posture", "ee > posture, elbow > posture"]
    st = g.RobotState(robot)
    checked = 0
    for k in range(0, log["t"].size, 60):
        st.update(log["q"][k], log["dq"][k])
        Js = [t.compute(st, log["t"][k]).jacobian for t in sc.stack.tasks]
        J = np.vstack(Js)
        for spec in orders:
            A = sc.stack.build_matrix(spec).values
            P = sp.compute(J, A)
            for i in range(3):
                above = [j for j in range(3) if A[i, j] == 1.0]
                expected = classical(np.vstack([Js[j] for j in above])) if above else np.eye(7)
                np.testing.assert_allclose(P[i], expected, atol=1e-9)
                checked += 1
    assert checked > 2000


def _fast_binding_scenario(duration: float) -> g.scenario.Scenario:
    """The paper's sequence with 0.3 s transitions and torque limits x0.2 (they bind)."""
    path = pathlib.Path(load_scenario("icra2015-static").path)
    d = tomllib.loads(path.read_text())
    for ph in d["phases"][1:]:
        ph["transition"] = 0.3
    d["scenario"]["torque_limit_scale"] = 0.2
    d["scenario"]["duration"] = duration
    return scenario_from_dict(copy.deepcopy(d), path=path)


def _row_normalised(J: np.ndarray) -> np.ndarray:
    return J / np.linalg.norm(J, axis=1, keepdims=True)


@pytest.mark.parametrize(
    ("backend", "options"),
    [("analytical", {}), ("qp", {"formulation": "wrench"}), ("qp", {"formulation": "dynamics"})],
)
@pytest.mark.parametrize("band", [0.0, 1e-3])
def test_lower_tasks_never_act_on_higher_ones_at_any_cycle(backend, options, band):
    sc = _fast_binding_scenario(duration=19.0)  # phases 1-2 and the swap to elbow on top
    # no solver budget: a pause of the shared machine must not count as a failure here
    opts = dict(options, solver_budget=None) if backend == "qp" else options
    ctrl = sc.controller(backend, singular_band=band, **opts)
    rows = ctrl._rows
    stats = {"pairs": 0, "active": 0, "worst": 0.0}

    def check(t, res):
        if res.fallback:
            raise AssertionError(f"fallback at t = {t}")
        alpha = res.alpha
        J = ctrl.last_jacobian
        P = ctrl.last_projectors
        for h, l in strict_pairs(alpha):
            Jh, Jl = J[rows[h]], J[rows[l]]
            if backend == "qp" and options["formulation"] == "dynamics":
                v = res.task_accelerations[l]
            else:
                v = Jl.T @ res.task_commands[l]  # the lower task's torque before projection
            leak = np.linalg.norm(_row_normalised(Jh) @ P[l] @ v)
            scale = np.linalg.norm(v) + 1e-300
            # band 0: exact up to rounding, which near a singular configuration (a singular
            # value just above rtol = 1e-8) is ~ eps / rtol -- as for any null-space projector
            bound = (band if band else 1e-6) * scale + 1e-12
            assert leak <= bound, (
                f"t = {t:.3f}: {sc.stack.names[l]} acts on {sc.stack.names[h]} ({leak:.3e} > {bound:.3e})"
            )
            stats["worst"] = max(stats["worst"], leak / scale)
            stats["pairs"] += 1
        stats["active"] += bool(res.active)

    Simulation(ctrl).run(sc.duration, on_cycle=check)
    assert stats["pairs"] > 20000
    if backend == "qp":
        assert stats["active"] > 50  # torque or joint bounds were active during the checks


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    sc = load_scenario("icra2015-static")
    out = {}
    for backend, opts in (("analytical", {}), ("qp", {"formulation": "wrench"})):
        folder = tmp_path_factory.mktemp(f"paper-{backend}")
        run_scenario(sc, backend, folder, figures=False, controller_options=opts)
        out[backend] = load_log(folder)
    return sc, out


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["analytical", "qp"])
def test_steady_states_match_an_independent_lexicographic_solution(paper_runs, backend):
    sc, logs = paper_runs
    log = logs[backend]
    robot = sc.robot
    targets = {n: sc.stack[n].target.value for n in sc.stack.names}
    orders = {
        1: ["ee", "elbow", "posture"],
        2: ["elbow", "ee", "posture"],
        3: ["ee", "posture"],
        4: ["elbow", "ee", "posture"],
    }
    for k, order in orders.items():
        ph = sc.phases[k]
        i0 = np.searchsorted(log["t"], ph.t1)  # start from the configuration where the phase began
        i1 = np.searchsorted(log["t"], ph.t_end) - 1
        q_lex, best = lexicographic_solution(order, targets, log["q"][i0], robot.q_min, robot.q_max)
        sim = dict(zip(sc.stack.names, log["err_norm"][i1]))
        assert sim[order[0]] < 1e-4, (ph.label, sim)
        for name in order[1:]:
            tol = 2e-3 if name != "posture" else 3e-2  # [m], [rad]
            assert abs(sim[name] - best[name]) < tol, (ph.label, name, sim[name], best[name])
        assert np.max(np.abs(log["q"][i1] - q_lex)) < 0.05, ph.label


@pytest.fixture(scope="module")
def tight_weighted_run():
    sc = load_scenario("icra2015-tight-limits")
    return sc, Simulation(sc.controller("qp")).run(18.2).log


@pytest.mark.parametrize(
    ("window", "order", "min_second"),
    # in the first swap a joint bound is active at every binding cycle: the second level is
    # not compared there (see below)
    [((5.0, 5.6), ["ee", "elbow", "posture"], 0), ((17.3, 18.2), ["elbow", "ee", "posture"], 100)],
    ids=["first swap, ee on top", "second swap, elbow on top"],
)
def test_with_limits_binding_no_higher_task_could_do_better(tight_weighted_run, robot, window, order, min_second):
    """The lexicographic mode, at every cycle of the tight-limits swaps where a limit binds
    (the states of the closed-loop run, the swap's end ordering held): the top task's and the
    second task's wrenches are what an independent QP holding only the limits (and the level
    above, where there is one) gives them: neither could be improved without violating a
    limit. With the paper's hard rank decision (``singular_band=0``): the default band ramps
    nearly dependent directions, which the lower tasks then cannot use (3e-5 relative here)."""
    from lexicographic_oracle import best_level_wrench

    sc, log = tight_weighted_run
    stack = g.TaskStack([sc.stack.task(n) for n in sc.stack.names], priority=" > ".join(order))
    lex = g.make_controller(
        "qp", robot, stack, priority_mode="lexicographic", solver_budget=None, torque_limit_scale=0.2, singular_band=0.0
    )
    wtd = g.make_controller(
        "qp", robot, stack, solver_budget=None, torque_limit_scale=0.2, compiled_cycle=False, singular_band=0.0
    )
    t = log["t"]
    binding = worse = second = 0
    for k in np.flatnonzero((t >= window[0]) & (t < window[1])):
        q, dq, tk = log["q"][k], log["dq"][k], float(t[k])
        r = lex.compute(q, dq, tk)
        assert not r.fallback, (tk, r.message)
        if not r.active:
            continue
        binding += 1
        w = {name: r.task_commands[stack.index(name)] for name in order}
        # the joint bounds are soft in the QP (a heavily weighted slack) and hard in the
        # oracle: the second level is compared where no joint bound is active
        levels = (0, 1) if not any(a.startswith("ddq") for a in r.active) else (0,)
        second += len(levels) - 1
        for level in levels:
            best, w_star = best_level_wrench(robot, lex, stack, q, dq, tk, order, {n: w[n] for n in order[:level]})
            assert best is not None, (tk, order[level])
            scale = 1.0 + np.linalg.norm(w_star)
            assert np.linalg.norm(w[order[level]] - best) <= 1e-5 * scale, (tk, order[level], w[order[level]], best)
            if level == 0:
                top_w = wtd.compute(q, dq, tk).task_commands[stack.index(order[0])]
                worse += bool(np.linalg.norm(top_w - best) > 1e-3 * scale)
    assert binding >= 50, f"only {binding} cycles with a binding limit in {window}"
    assert second >= min_second, f"the second level was compared at {second} cycles only"
    print(
        f"{window}: {binding} binding cycles, the second level compared at {second}, the weighted mode short at {worse}"
    )
