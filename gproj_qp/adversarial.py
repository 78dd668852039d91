"""The states a real robot reaches and a controller must still answer in time: four
adversarial families (the audit of 2026-12 that found the time budget was an estimate),
replayed through the compiled cycle with each cycle's wall-clock and CPU time.

* ``past-stop``: the LWR with one joint 0-1 mrad past its upper stop moving outward at 1-2x
  its velocity limit, the others anywhere within 0.3 rad of the home posture (no torque
  within the limits can keep it viable: the joint bounds are relaxed, ``"limited"``);
* ``weak``: the LWR with torque limits x0.01 (gravity cannot be held anywhere);
* ``contradiction``: the LWR with a user constraint that contradicts a torque limit
  (``tau_2 >= 2 tau_max,2``);
* ``g1-weak``: the G1 humanoid standing on both feet with torque limits x0.01, its joints
  perturbed by up to 0.05 rad (its scenario's 5 ms budget).

Each cycle is timed by the wall clock and by the thread's CPU clock: a cycle whose wall
time exceeds its CPU time by more than half the budget was held by the machine (another
process, the hypervisor), not by the controller, and is counted apart (``paused``). The
targets (issue "Hard bounds"): every cycle within its budget + 10 %, p99 <= 200 us on the
LWR families (0.5 ms budget), and each infeasible-by-physics state answered in <= 100 us
with the reason (its status and message).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .scenario import load_scenario

__all__ = ["FAMILIES", "adversarial_rows", "family", "run_family"]

#: the families, in the order the bench prints them
FAMILIES = ("past-stop", "weak", "contradiction", "g1-weak")
#: the LWR families' p99 target [us] and the infeasible-by-physics answer target [us]
P99_TARGET_US = 200.0
ANSWER_TARGET_US = 100.0
#: the budget's margin: every cycle within budget * (1 + MARGIN)
MARGIN = 0.10


def family(
    name: str, n: int, *, seed: int = 0, formulation: str = "wrench"
) -> tuple[Any, list[tuple[np.ndarray, np.ndarray, float]]]:
    """A controller and ``n`` states (q [rad], dq [rad/s], t [s]) of the family ``name``."""
    from .controllers.qp_controller import LinearConstraint
    from .errors import UnknownNameError

    rng = np.random.default_rng(seed)
    if name not in FAMILIES:
        raise UnknownNameError(name, FAMILIES, what="adversarial family")
    if name == "g1-weak":
        sc = load_scenario("g1-foot-switch")
        robot = sc.robot
        ctrl = sc.controller("qp", torque_limit_scale=0.01)
        states = []
        for _ in range(n):
            q = robot.q0.copy()
            q[7:] += rng.uniform(-0.05, 0.05, robot.nq - 7)
            states.append((q, rng.uniform(-0.05, 0.05, robot.nv), 1.0))  # t = 1 s: double support
        return ctrl, states
    sc = load_scenario("icra2015-static")
    robot = sc.robot
    nv = robot.nv
    opts: dict[str, Any] = {"formulation": formulation}
    if name == "weak":
        opts["torque_limit_scale"] = 0.01
    if name == "contradiction":
        E = np.zeros((1, nv))
        E[0, 1] = 1.0
        opts["constraints"] = [LinearConstraint.make("contradiction", "tau", E, 2 * robot.tau_max[1], np.inf, nv)]
    ctrl = sc.controller("qp", **opts)
    states = []
    for _ in range(n):
        q = robot.q0 + rng.uniform(-0.3, 0.3, nv)
        dq = rng.uniform(-0.3, 0.3, nv)
        if name == "past-stop":
            j = int(rng.integers(nv))
            q[j] = robot.q_max[j] + rng.uniform(0.0, 1e-3)
            dq[j] = robot.v_max[j] * rng.uniform(1.0, 2.0)
        states.append((q, dq, float(rng.uniform(0.0, sc.duration))))
    return ctrl, states


def run_family(ctrl: Any, states: list[tuple[np.ndarray, np.ndarray, float]]) -> dict[str, Any]:
    """Every state once through ``ctrl.compute``: wall and CPU times [us], statuses, and
    whether each flagged cycle said why."""
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    n = len(states)
    wall = np.empty(n)
    cpus = np.empty(n)
    steps = np.empty(n)
    flagged = np.zeros(n, dtype=bool)
    said = np.zeros(n, dtype=bool)
    statuses: dict[str, int] = {}
    first: dict[str, str] = {}
    over_limit = 0
    for k, (q, dq, t) in enumerate(states):
        c0, w0 = cpu(), clock()
        res = ctrl.compute(q, dq, t)
        w1, c1 = clock(), cpu()
        wall[k] = (w1 - w0) * 1e-3
        cpus[k] = (c1 - c0) * 1e-3
        steps[k] = res.iterations
        statuses[res.status] = statuses.get(res.status, 0) + 1
        first.setdefault(res.status, res.message)
        if res.status not in ("ok", "unconstrained"):
            flagged[k] = True
            said[k] = bool(res.message)
        if np.any(np.abs(res.tau) > ctrl.tau_limit * (1 + 1e-9) + 1e-12):
            over_limit += 1
    budget_us = ctrl.solver_budget * 1e6 if ctrl.solver_budget is not None else np.inf
    paused = (wall - cpus) > 0.5 * budget_us  # held by the machine, not by the cycle
    own = wall[~paused] if (~paused).any() else wall
    answered = wall[flagged & ~paused]
    return {
        "states": n,
        "compiled": bool(ctrl.compiled_cycle),
        "budget_us": float(budget_us),
        "cycle_us": _stats(wall),
        "own_cycle_us": _stats(own),  # the cycles the machine did not hold
        "cpu_us": _stats(cpus),
        "steps": {"median": float(np.median(steps)), "max": float(np.max(steps))},
        "paused": int(paused.sum()),
        "over_budget": int(np.sum(own > budget_us * (1 + MARGIN))),
        "statuses": statuses,
        "first_messages": first,
        "flagged": int(flagged.sum()),
        "flagged_with_reason": int(said.sum()),
        "flagged_cycle_us": _stats(answered) if answered.size else None,
        "torque_over_limit": over_limit,
    }


def _stats(us: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "max": float(np.max(us)),
    }


def adversarial_rows(
    states: int = 3000, *, seed: int = 0, progress: Callable[[str], None] | None = None
) -> list[dict[str, Any]]:
    """Each family through the compiled cycle (both QP formulations on the LWR): one row per
    family and formulation, with the targets and whether each is met."""
    rows = []
    for name in FAMILIES:
        forms = ("dynamics",) if name == "g1-weak" else ("wrench", "dynamics")
        for form in forms:
            if progress is not None:
                progress(f"{name} ({form})")
            ctrl, sts = family(name, states, seed=seed, formulation=form)
            ctrl.compute(*sts[0])  # the first-use costs of this process (imports, caches)
            row = run_family(ctrl, sts)
            row["family"] = name
            row["formulation"] = form
            lwr = name != "g1-weak"
            row["p99_target_us"] = P99_TARGET_US if lwr else None
            row["meets_budget"] = row["over_budget"] == 0
            row["meets_p99"] = (row["own_cycle_us"]["p99"] <= P99_TARGET_US) if lwr else None
            fc = row["flagged_cycle_us"]
            row["answer_target_us"] = ANSWER_TARGET_US
            row["meets_answer"] = row["flagged_with_reason"] == row["flagged"] and (
                fc is None or fc["p99"] <= ANSWER_TARGET_US
            )
            rows.append(row)
    return rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The adversarial families as the bench prints them."""
    out = [
        "Adversarial states, the compiled cycle, each state once (wall clock; 'paused': held by the machine,"
        " wall - CPU > budget / 2)",
        f"{'family':14s} {'form':9s} {'budget':>7s} {'median':>8s} {'p99':>8s} {'max':>8s} {'own max':>8s} "
        f"{'paused':>6s} {'over':>5s} {'flagged':>8s} {'flagged p99':>11s}  statuses",
    ]
    for r in rows:
        c, o = r["cycle_us"], r["own_cycle_us"]
        fc = r["flagged_cycle_us"]
        flagged = f"{r['flagged_with_reason']}/{r['flagged']}"
        fp99 = f"{fc['p99']:.1f}" if fc else "-"
        st = ", ".join(f"{k}: {v}" for k, v in r["statuses"].items())
        out.append(
            f"{r['family']:14s} {r['formulation']:9s} {r['budget_us']:6.0f}u {c['median']:8.1f} {c['p99']:8.1f} "
            f"{c['max']:8.1f} {o['max']:8.1f} {r['paused']:6d} {r['over_budget']:5d} {flagged:>8s} {fp99:>11s}  {st}"
        )
    out.append(
        f"targets: every cycle not paused <= budget + {MARGIN:.0%} ('over' = 0); LWR p99 <= {P99_TARGET_US:.0f} us; "
        f"every flagged cycle says why, p99 <= {ANSWER_TARGET_US:.0f} us"
    )
    met = {
        "budget": all(r["meets_budget"] for r in rows),
        "p99": all(r["meets_p99"] for r in rows if r["meets_p99"] is not None),
        "answer": all(r["meets_answer"] for r in rows),
    }
    out.append("met: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in met.items()))
    return "\n".join(out)
