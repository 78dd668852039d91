"""Benchmarks: per-cycle controller time on the LWR paper stack, and scaling.

``gproj-qp bench`` replays states of a closed-loop run of the paper's sequence (strict
holds and soft transitions both) through every backend in order, so that warm starts
are as in a real run, and times each control cycle (model update + projectors + command;
the simulator excluded). It prints medians and p99 side by side with a naive baseline run
in the same process: the paper's Algorithms 1-2 written literally in plain Python and a
plain eq. 5 loop. ``--scaling`` adds synthetic chains (n in {7, 14, 30, 60} joints,
nt in {3, 6, 12} tasks), a log-log plot and fitted growth exponents.

Timing is a measurement, never a pass/fail test: the machines are shared and noisy; the
figures are medians over many cycles.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__, core
from .controllers import make_controller
from .controllers.base import CycleInputs
from .controllers.solvers import available_solvers
from .projector import StackProjector, generalized_projector
from .scenario import Scenario, load_scenario
from .simulation import Simulation

__all__ = [
    "NaiveAnalytical",
    "format_table",
    "machine_info",
    "naive_projector",
    "run_benchmark",
    "scaling_benchmark",
    "stage_breakdown",
]


# --------------------------------------------------------------------------- baseline
def naive_projector(J: list[list[float]], weights: list[float], eps: float = 1e-9) -> list[list[float]]:
    """Algorithms 1-2 literally, in plain Python (lists, loops): the benchmark's baseline."""
    m, n = len(J), len(J[0])
    order = sorted(range(m), key=lambda k: -weights[k])  # stable descending sort
    B: list[list[float]] = []
    a_sel: list[float] = []
    for k in order:
        if len(B) >= n:
            break
        row = list(J[k])
        norm0 = sum(x * x for x in row) ** 0.5
        if norm0 == 0.0:
            continue
        for b in B:
            d = sum(x * y for x, y in zip(row, b))
            row = [x - d * y for x, y in zip(row, b)]
        nr = sum(x * x for x in row) ** 0.5
        if nr > eps * norm0:
            B.append([x / nr for x in row])
            a_sel.append(weights[k])
    P = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for b, a in zip(B, a_sel):
        for i in range(n):
            for j in range(n):
                P[i][j] -= a * b[i] * b[j]
    return P


class NaiveAnalytical:
    """The paper's eq. 5 with the literal projector: same model update and tasks, then
    plain Python for the projectors and the torque sum (the baseline)."""

    def __init__(self, robot: Any, stack: Any) -> None:
        from .state import RobotState

        self.robot = robot
        self.stack = stack
        self.state = RobotState(robot)
        self.dims = list(stack.block_sizes)

    def compute(self, q: np.ndarray, dq: np.ndarray, t: float) -> np.ndarray:
        st = self.state
        st.update(q, dq, t)
        alpha = self.stack.alpha_at(t).tolist()
        terms = [task.compute(st, t) for task in self.stack.tasks]
        J = [row for tt in terms for row in tt.jacobian.tolist()]
        n = self.robot.nv
        tau = st.gravity.tolist()
        for i, (task, tt) in enumerate(zip(self.stack.tasks, terms)):
            weights = [alpha[i][j] for j, d in enumerate(self.dims) for _ in range(d)]
            P = naive_projector(J, weights)
            w = task.wrench(tt).tolist()
            Ji = tt.jacobian.tolist()
            JTw = [sum(Ji[r][c] * w[r] for r in range(len(w))) for c in range(n)]
            for a in range(n):
                tau[a] += sum(P[a][b] * JTw[b] for b in range(n))
        return np.array(tau)


# --------------------------------------------------------------------------- machine
def machine_info() -> dict[str, Any]:
    """CPU, core count, library versions and BLAS threading of this process."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for mod in ("numpy", "pinocchio", "mujoco", "proxsuite", "qpsolvers", "casadi"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover - reported, not required
            versions[mod] = "n/a"
    blas = {k: os.environ.get(k, "unset") for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "gproj_qp": __version__,
        "versions": versions,
        "blas_threads": blas,
        "projector_kernel": core.status(),
    }


def machine_pauses(seconds: float = 0.3) -> dict[str, float]:
    """How often this machine stops this process: a loop doing nothing but read the clock
    for ``seconds`` [s] at least (one clock read every ~0.1-0.2 us), and the gaps between two reads
    longer than 5 us and 10 us, per millisecond, and the longest [us]. Nothing in the loop
    allocates or calls the package: a gap is the machine's (an interrupt, the hypervisor
    running another guest), the floor under any cycle's p99 here. A cycle of ``d`` us meets
    a pause of more than 5 us in about ``d * per_ms_over_5us / 1000`` of its cycles."""
    clock = time.perf_counter_ns
    block = np.empty(100_000, dtype=np.int64)
    span = over5 = over10 = longest = 0
    while True:  # blocks of reads until ``seconds`` of them (the gaps between blocks not counted)
        for i in range(block.size):
            block[i] = clock()
        gaps = np.diff(block)
        span += int(block[-1] - block[0])
        over5 += int(np.count_nonzero(gaps > 5000))
        over10 += int(np.count_nonzero(gaps > 10000))
        longest = max(longest, int(gaps.max()))
        if span >= seconds * 1e9:
            break
    ms = span / 1e6
    return {
        "seconds": ms / 1e3,
        "per_ms_over_5us": over5 / ms,
        "per_ms_over_10us": over10 / ms,
        "longest_us": longest / 1e3,
    }


# --------------------------------------------------------------------------- lwr bench
def _replay_states(sc: Scenario, seconds: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """States of a closed-loop run (analytical backend) covering strict and soft phases."""
    ctrl = sc.controller("analytical")
    log = Simulation(ctrl).run(seconds).log
    if log is None:  # pragma: no cover - run() returns the log unless told not to
        raise RuntimeError("the replay run kept no log")
    return [(log["q"][k], log["dq"][k], float(log["t"][k])) for k in range(log["t"].size)]


def _time_cycles(
    fn: Callable[[np.ndarray, np.ndarray, float], Any], states: Sequence[tuple[np.ndarray, np.ndarray, float]]
) -> np.ndarray:
    out = np.empty(len(states))
    clock = time.perf_counter
    for k, (q, dq, t) in enumerate(states):
        t0 = clock()
        fn(q, dq, t)
        out[k] = clock() - t0
    return out * 1e6


def _stats(us: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "mean_us": float(np.mean(us))}


def _binding_states(cycles: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """States of the tight-limits scenario (torque limits x0.2) where a limit binds: the QP
    controller's own closed loop, keeping the cycles it had to solve."""
    sc = load_scenario("icra2015-tight-limits")
    ctrl = sc.controller("qp", solver_budget=None)
    kept: list[tuple[np.ndarray, np.ndarray, float]] = []
    sim = sc.simulation(ctrl)

    def keep(t: float, res: Any) -> None:
        if res.status == "ok":
            kept.append((sim.data.qpos.copy(), sim.data.qvel.copy(), t))

    # the state after the cycle: replayed at its own time, the limits bind there too
    sim.run(min(sc.duration, 30.0), on_cycle=keep, log=False)
    if len(kept) > cycles:
        idx = np.unique(np.linspace(0, len(kept) - 1, cycles).astype(int))
        kept = [kept[i] for i in idx]
    return kept


#: The compiled core's targets (issue "The compiled core"): median [us] per cycle.
TARGETS = {
    ("limits far", "analytical"): 6.0,
    ("limits far", "qp/wrench"): 8.0,
    ("limits far", "qp/dynamics"): 10.0,
    ("limits binding, QP solved every cycle", "qp/wrench"): 15.0,
    ("limits binding, QP solved every cycle", "qp/dynamics"): 20.0,
}


#: The issue's p99 target [us], every row.
P99_TARGET_US = 30.0

#: How many times the compiled rows replay their states (in order, warm starts as in a run).
REPLAYS = 5


def core_rows(states, binding, *, reference_cycles: int = 1000) -> list[dict[str, Any]]:
    """The compiled core against the reference implementation, on the same states: the
    paper's sequence with the limits far, and cycles where a limit binds and the QP is
    solved at every cycle. Medians and p99 of each, and their ratio. The compiled rows
    replay their states :data:`REPLAYS` times: their median and p99 are over every cycle,
    and ``state_p99_us`` is the p99 over the states of each state's fastest replay (the
    cost of the costliest states themselves, without the pauses the machine adds to any
    cycle: on a shared machine the two differ by a factor of 2 to 4); ``one_state`` times
    the state of the median cost replayed as many times as there are states: the same work
    at every cycle, so that its p99 is the tail the machine itself adds to a cycle that long."""
    sc = load_scenario("icra2015-static")
    tight = load_scenario("icra2015-tight-limits")
    out = []
    cases: list[tuple[str, str, Scenario, dict[str, Any], Any]] = [
        ("limits far", "analytical", sc, {}, states),
        ("limits far", "qp/wrench", sc, {"formulation": "wrench"}, states),
        ("limits far", "qp/dynamics", sc, {"formulation": "dynamics"}, states),
        ("limits binding, QP solved every cycle", "qp/wrench", tight,
         {"formulation": "wrench", "skip_solve_when_feasible": False}, binding),
        ("limits binding, QP solved every cycle", "qp/dynamics", tight,
         {"formulation": "dynamics", "skip_solve_when_feasible": False}, binding),
    ]  # fmt: skip
    for case, name, scen, opts, sts in cases:
        if not sts:
            continue
        backend = "analytical" if name == "analytical" else "qp"
        row: dict[str, Any] = {"case": case, "controller": name, "cycles": len(sts), "target_us": TARGETS[(case, name)]}
        variants: tuple[tuple[str, dict[str, Any]], ...] = (("compiled", {}), ("reference", {"compiled_cycle": False}))
        for label, extra in variants:
            if backend == "qp":
                extra = dict(extra, solver_budget=None)  # the same work in both, whatever the machine does
            ctrl = scen.controller(backend, **opts, **extra)
            use = sts if label == "compiled" else sts[:reference_cycles]
            for q, dq, t in use[:20]:
                ctrl.compute(q, dq, t)
            if label == "compiled":  # the sequence replayed in order REPLAYS times
                us_r = np.stack([_time_cycles(ctrl.compute, use) for _ in range(REPLAYS)])
                row[label] = _stats(us_r.ravel())
                best = us_r.min(axis=0)
                row[label]["state_p99_us"] = float(np.percentile(best, 99))
                # the machine's own tail: the state of the median cost replayed as many times
                # (the same work every cycle, the QP's warm start its own answer), whose
                # spread only the machine makes
                k = int(np.argsort(best)[len(best) // 2])
                one = [use[k]] * len(use)
                ctrl.compute(*use[k])
                row[label]["one_state"] = _stats(_time_cycles(ctrl.compute, one))
            else:
                row[label] = _stats(_time_cycles(ctrl.compute, use))
            row[f"{label}_in_use"] = ctrl.compiled_cycle
            if backend == "qp":
                row[f"{label}_solved_fraction"] = ctrl.solves / max(ctrl.cycles, 1)
        row["ratio"] = row["reference"]["median_us"] / row["compiled"]["median_us"]
        row["meets_target"] = row["compiled"]["median_us"] <= row["target_us"]
        row["p99_target_us"] = P99_TARGET_US
        row["meets_p99_target"] = row["compiled"]["p99_us"] <= P99_TARGET_US
        out.append(row)
    return out


def lexicographic_rows(binding, *, cycles: int = 600) -> list[dict[str, Any]]:
    """The lexicographic priority mode's cost on the states where a limit binds (the
    tight-limits run), against the weighted mode on the same states: per cycle median and
    p99, QP solves per cycle (a cascade solves one QP per strict level, two cascades during a
    transition), in the Python path (the cascade has no compiled path) and, for the weighted
    mode, the compiled cycle too."""
    tight = load_scenario("icra2015-tight-limits")
    sts = binding[:cycles]
    out = []
    for form in ("wrench", "dynamics"):
        for mode, extra in (
            ("weighted (compiled)", {}),
            ("weighted (Python)", {"compiled_cycle": False}),
            ("lexicographic (Python)", {"priority_mode": "lexicographic"}),
        ):
            ctrl = tight.controller("qp", formulation=form, solver_budget=None, **extra)
            for q, dq, t in sts[:20]:
                ctrl.compute(q, dq, t)
            solves0, cycles0 = ctrl.solves, ctrl.cycles
            us = _time_cycles(ctrl.compute, sts)
            out.append(
                {
                    "formulation": form,
                    "mode": mode,
                    "cycles": len(sts),
                    **_stats(us),
                    "solves_per_cycle": (ctrl.solves - solves0) / max(ctrl.cycles - cycles0, 1),
                    "compiled_cycle": ctrl.compiled_cycle,
                }
            )
    return out


def stage_breakdown(ctrl: Any, states: Sequence[tuple[np.ndarray, np.ndarray, float]]) -> list[dict[str, Any]]:
    """Median time of each stage of ``ctrl``'s cycle over ``states`` (where the time goes).

    The stages are those of ``Controller.compute``, run one after the other on the
    controller's own objects: the model update (Pinocchio: M, g, h, frame placements and
    Jacobians), the priority schedule ``alpha(t)``, the task terms (errors, rates,
    Jacobians), the projectors, and the backend's command; what is left of the full cycle
    (input checks, the result object) is ``overhead``.
    """
    clock = time.perf_counter
    st, stack, rows = ctrl.state, ctrl.stack, ctrl._rows
    names = ("model update (Pinocchio)", "priority schedule alpha(t)", "task terms", "projectors", "command")
    us = np.empty((len(states), len(names)))
    full = _time_cycles(ctrl.compute, states)
    for k, (q, dq, t) in enumerate(states):
        t0 = clock()
        st.update(q, dq, t, check=False)
        t1 = clock()
        alpha = stack.alpha_at(t)
        t2 = clock()
        terms = stack.evaluate(st, t, with_drift=ctrl.needs_drift)
        t3 = clock()
        J = ctrl._J
        for sl, tt in zip(rows, terms):
            J[sl] = tt.jacobian
        P = ctrl.projector.compute_unchecked(J, alpha, out=ctrl._P)
        t4 = clock()
        ctrl._command(CycleInputs(st, t, alpha, terms, J, P))
        t5 = clock()
        us[k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    us *= 1e6
    med = np.median(us, axis=0)
    out = [{"stage": n, "median_us": float(m)} for n, m in zip(names, med)]
    out.append({"stage": "overhead (checks, result)", "median_us": max(0.0, float(np.median(full) - med.sum()))})
    out.append({"stage": "full cycle", "median_us": float(np.median(full))})
    return out


def compiled_breakdown(ctrl: Any, states: Sequence[tuple[np.ndarray, np.ndarray, float]]) -> list[dict[str, Any]]:
    """Median time of each part of a compiled cycle over ``states``: the Python preparation
    (replaced gains or schedules, targets the core does not sample), the compiled core's step
    (its stages, as it times them: the schedules and targets at t, model, tasks, projectors,
    command and solve), the call into it and, as the rest of the full cycle, the input checks
    and the result."""
    clock = time.perf_counter
    cyc = ctrl._cycle
    lag = float(getattr(ctrl, "_activation_lag", 0.0))
    names = (
        "Python: targets, gains, schedules",
        *(f"C++ core: {n}" for n in CORE_STAGES),
        "the call into the core (arguments)",
    )
    us = np.empty((len(states), len(names)))
    full = _time_cycles(ctrl.compute, states)
    for k, (q, dq, t) in enumerate(states):
        t1 = clock()
        cyc.prepare(t)
        t2 = clock()
        cyc.kernel(q, dq, t, lag)
        t3 = clock()
        core = cyc.c.stage_times  # measured inside the step [s]
        us[k, 0] = t2 - t1
        us[k, 1:-1] = core
        us[k, -1] = max(0.0, (t3 - t2) - float(core.sum()))
    us *= 1e6
    med = np.median(us, axis=0)
    out = [{"stage": n, "median_us": float(m)} for n, m in zip(names, med)]
    out.append({"stage": "Python: checks, result", "median_us": max(0.0, float(np.median(full) - med.sum()))})
    out.append({"stage": "full cycle", "median_us": float(np.median(full))})
    return out


#: The compiled cycle's stages, as the core times them (``stage_times``, in its order).
CORE_STAGES = (
    "model terms",
    "task terms",
    "projectors",
    "command, QP assembly",
    "QP solve",
    "schedules, targets at t",
)


#: The humanoid cycle's target (issue "The compiled core"): median [us], G1, QP solved.
HUMANOID_TARGET_US = 150.0


def humanoid_rows(cycles: int = 1000) -> list[dict[str, Any]]:
    """The whole-body cycle of the G1 (29 joints, 2 surface contacts of 4 points, com >
    torso > posture) on states of a closed-loop run of ``g1-foot-switch`` (double support,
    a release, single support, an engagement), replayed in order (warm starts as in a real
    run), the QP solved at every cycle: the full cycle and the solve, per formulation."""
    sc = load_scenario("g1-foot-switch")
    robot = sc.robot
    ctrl = sc.controller("qp", solver_budget=None)
    sim = sc.simulation(ctrl)
    states: list[tuple[np.ndarray, np.ndarray, float]] = []

    def keep(t: float, res: Any) -> None:
        q, v = robot.model_state(sim.data.qpos, sim.data.qvel)  # the state the next cycle measures
        states.append((q, v, t + ctrl.control_dt))

    sim.run(min(6.6, sc.duration), on_cycle=keep, log=False)
    # a fifth of the states in the two switches (the blend solves two QPs there), in runs of
    # consecutive cycles (warm starts as in a run), the others spread over the rest
    switching = [0.0 < float(v) < 1.0 for v in (sc.stack.contact_activation(t)[1] for _, _, t in states)]
    sw = [x for x, f in zip(states, switching) if f]
    rest = [x for x, f in zip(states, switching) if not f]
    n_sw = min(len(sw), cycles // 5)
    if n_sw:  # blocks of 10 consecutive cycles, spread over the switches
        starts = np.linspace(0, len(sw) - 10, max(n_sw // 10, 1)).astype(int)
        sw = [sw[i] for s0 in starts for i in range(s0, min(s0 + 10, len(sw)))]
    else:
        sw = []
    n_sw = len(sw)
    rest = [rest[i] for i in np.linspace(0, len(rest) - 1, min(len(rest), cycles - n_sw)).astype(int)]
    states = sorted(sw + rest, key=lambda x: x[2])
    out = []
    variants = [("dynamics", True), ("dynamics", False), ("wrench", False)]
    for form, compiled in variants:
        c = sc.controller("qp", formulation=form, solver_budget=None, compiled_cycle=None if compiled else False)
        if compiled and not c.compiled_cycle:  # no core here: the reference rows only
            continue
        solve = np.empty(len(states))
        total = np.empty(len(states))
        stages = np.zeros((len(states), len(CORE_STAGES) + 1))  # the core's stages, and its whole step
        failed = 0
        in_switch = np.zeros(len(states), dtype=bool)
        for k, (q, dq, t) in enumerate(states):
            t0 = time.perf_counter()
            res = c.compute(q, dq, t)
            total[k] = time.perf_counter() - t0
            solve[k] = res.solve_time
            if compiled and c._last_compiled:
                stages[k, :-1] = c._cycle.c.stage_times
                stages[k, -1] = c._cycle.c.cycle_time
            failed += bool(res.fallback)
            act = res.activation
            in_switch[k] = act is not None and bool(np.any((act > 0.0) & (act < 1.0)))
        if compiled:
            n_x = int(c._cycle.c.m + c._cycle.c.nf)
        else:
            n_x = c.last_problem.nx if c.last_problem is not None else 0
        where = "compiled core" if compiled else "reference implementation"
        out.append(
            {
                "controller": f"qp/{form} (gi), {where}",
                "cycle": _stats(total * 1e6),
                "solve": _stats(solve * 1e6),
                # the cycles of a contact switch: the blend solves the QP at both ends
                "switch_cycle": _stats(total[in_switch] * 1e6) if in_switch.any() else None,
                "switch_cycles": int(in_switch.sum()),
                "cycles": len(states),
                "failed_cycles": failed,
                "qp_variables": n_x,
                "target_us": HUMANOID_TARGET_US,
                "compiled": compiled,
                "formulation": form,
            }
        )
        if compiled:  # where the compiled cycle's time goes, the core's own timers (medians)
            med = np.median(stages * 1e6, axis=0)
            parts = {n: float(v) for n, v in zip(CORE_STAGES, med[:-1])}
            parts["outside the core (Python, the call)"] = float(np.median((total - stages[:, -1]) * 1e6))
            out[-1]["stages_us"] = parts
    fast: dict[str, float] = {str(r["formulation"]): float(r["cycle"]["median_us"]) for r in out if r["compiled"]}  # type: ignore[index]
    for r in out:  # the reference's median against the compiled one, the same states, side by side
        if not r["compiled"] and r["formulation"] in fast:
            r["ratio_to_compiled"] = float(r["cycle"]["median_us"]) / fast[str(r["formulation"])]  # type: ignore[index]
    return out


def run_benchmark(
    cycles: int = 4000,
    *,
    solvers: Sequence[str] | None = None,
    naive_cycles: int = 400,
    humanoid: bool = True,
    adversarial: bool = True,
) -> dict[str, Any]:
    """Per-cycle times on the LWR paper stack (and the G1's, and the adversarial states'
    families of :mod:`gproj_qp.adversarial`, ``min(cycles, 3000)`` states each); returns a
    JSON-ready record."""
    sc = load_scenario("icra2015-static")
    # the whole sequence (65 s): its five strict holds (posture > ee > elbow, ee > elbow >
    # posture, elbow > ee > posture, ee > posture with the elbow removed, elbow > ee > posture
    # with it inserted) and its four soft transitions; where the elbow and the end effector
    # both lie above the posture, their rows come within the singular band of each other
    # (the two targets conflict) and the posture's projector costs most
    states = _replay_states(load_scenario("icra2015-static", torque_limit_scale=1.0), sc.duration)
    if len(states) > cycles:  # spread evenly over the sequence
        idx = np.unique(np.linspace(0, len(states) - 1, cycles).astype(int))
        states = [states[i] for i in idx]
    phases = {
        "strict": [s for s in states if not sc.stack.schedule.in_transition(s[2])],
        "soft": [s for s in states if sc.stack.schedule.in_transition(s[2])],
    }
    record: dict[str, Any] = {"machine": machine_info(), "cycles": len(states), "rows": []}
    binding = _binding_states(min(cycles, 2000))
    record["core"] = core_rows(states, binding)
    record["machine_pauses"] = machine_pauses()
    record["lexicographic"] = lexicographic_rows(binding, cycles=min(cycles, 600))
    if humanoid:
        record["humanoid"] = humanoid_rows(min(cycles, 1000))
    if adversarial:
        from .adversarial import adversarial_rows

        record["adversarial"] = adversarial_rows(min(cycles, 3000))

    def add(name: str, fn: Callable, sts: Sequence, **extra: Any) -> dict[str, Any]:
        for q, dq, t in sts[:20]:  # warm up (first-use compilation, caches)
            fn(q, dq, t)
        us = _time_cycles(fn, sts)
        row = {"name": name, **_stats(us), "cycles": len(sts), **extra}
        record["rows"].append(row)
        return row

    solver_list = (
        list(solvers) if solvers else [s for s in ("gi", "proxqp", "daqp", "quadprog") if s in available_solvers()]
    )
    # projectors alone (the three LWR projectors together)
    sp_native = StackProjector(sc.stack.block_sizes, sc.robot.nv, singular_band=1e-3)
    sp_numpy = StackProjector(sc.stack.block_sizes, sc.robot.nv, singular_band=1e-3, backend="numpy")
    st = sc.robot.state()
    proj_inputs = []
    for q, dq, t in states:
        st.update(q, dq, t)
        J = np.vstack([task.compute(st, t).jacobian for task in sc.stack.tasks])
        proj_inputs.append((J, sc.stack.alpha_at(t)))
    out = np.empty((3, 7, 7))
    for name, sp in (("projectors (native kernel)", sp_native), ("projectors (numpy)", sp_numpy)):
        if name.startswith("projectors (native") and sp.backend != "native":
            continue
        us = np.empty(len(proj_inputs))
        for k, (J, A) in enumerate(proj_inputs):
            t0 = time.perf_counter()
            sp.compute_unchecked(J, A, out)
            us[k] = time.perf_counter() - t0
        record["rows"].append({"name": name, **_stats(us * 1e6), "cycles": len(proj_inputs)})
    lit = [(J.tolist(), A) for J, A in proj_inputs[:naive_cycles]]
    dims = list(sc.stack.block_sizes)
    us = np.empty(len(lit))
    for k, (J, A) in enumerate(lit):
        t0 = time.perf_counter()
        for i in range(3):
            naive_projector(J, [A[i, j] for j, d in enumerate(dims) for _ in range(d)])
        us[k] = time.perf_counter() - t0
    record["rows"].append({"name": "projectors (naive baseline)", **_stats(us * 1e6), "cycles": len(lit)})
    # one P_i (the ee task's: its weights are row 1 of alpha) through the public function
    one_w = [np.repeat(A[1], dims) for _, A in proj_inputs]
    us = np.empty(len(proj_inputs))
    for k, ((J, _), w) in enumerate(zip(proj_inputs, one_w)):
        t0 = time.perf_counter()
        generalized_projector(J, w, singular_band=1e-3)
        us[k] = time.perf_counter() - t0
    record["rows"].append({"name": "one projector P_i (generalized_projector)", **_stats(us * 1e6), "cycles": len(us)})
    us = np.empty(len(lit))
    for k, ((J, _), w) in enumerate(zip(lit, one_w)):
        wl = w.tolist()
        t0 = time.perf_counter()
        naive_projector(J, wl)
        us[k] = time.perf_counter() - t0
    record["rows"].append({"name": "one projector P_i (naive baseline)", **_stats(us * 1e6), "cycles": len(lit)})

    # controllers (the default: the compiled cycle where it runs, see compiled_cycle)
    ana = make_controller("analytical", sc.robot, sc.stack)
    add("analytical", ana.compute, states, compiled_cycle=ana.compiled_cycle)
    ana_py = make_controller("analytical", sc.robot, sc.stack, compiled_cycle=False)
    add("analytical (Python front end)", ana_py.compute, states, compiled_cycle=False)
    for form in ("wrench", "dynamics"):
        py = make_controller("qp", sc.robot, sc.stack, formulation=form, compiled_cycle=False)
        row = add(f"qp/{form} ({py.solver.name}, Python front end)", py.compute, states, compiled_cycle=False)
        row["solved_fraction"] = getattr(py, "solves", 0) / max(py.cycles, 1)
    for s in solver_list:
        for form in ("wrench", "dynamics"):
            c = make_controller("qp", sc.robot, sc.stack, formulation=form, solver=s)
            row = add(f"qp/{form} ({s})", c.compute, states, compiled_cycle=c.compiled_cycle)
            row["solved_fraction"] = getattr(c, "solves", 0) / max(c.cycles, 1)
            c2 = make_controller("qp", sc.robot, sc.stack, formulation=form, solver=s, skip_solve_when_feasible=False)
            row2 = add(f"qp/{form} ({s}, always solve)", c2.compute, states)
            row2["solved_fraction"] = getattr(c2, "solves", 0) / max(c2.cycles, 1)
    naive = NaiveAnalytical(sc.robot, sc.stack)
    add("naive baseline: literal Alg. 1-2 + plain eq. 5", naive.compute, states[:naive_cycles])
    for p in phases:
        for c_name, ctrl in (
            ("analytical", make_controller("analytical", sc.robot, sc.stack)),
            ("qp/wrench (gi)", make_controller("qp", sc.robot, sc.stack)),
        ):
            add(f"{c_name} [{p} phases only]", ctrl.compute, phases[p])
    record["breakdown"] = {
        name: stage_breakdown(make_controller(backend, sc.robot, sc.stack, compiled_cycle=False, **opts), states)
        for name, backend, opts in (
            ("analytical", "analytical", {}),
            ("qp/wrench (gi)", "qp", {"formulation": "wrench"}),
            ("qp/dynamics (gi)", "qp", {"formulation": "dynamics"}),
        )
    }
    compiled_ctrls = [
        (name, c)
        for name, c in (
            ("analytical", make_controller("analytical", sc.robot, sc.stack)),
            ("qp/wrench (gi)", make_controller("qp", sc.robot, sc.stack)),
            ("qp/dynamics (gi)", make_controller("qp", sc.robot, sc.stack, formulation="dynamics")),
        )
        if c.compiled_cycle
    ]
    if compiled_ctrls:
        record["compiled_breakdown"] = {name: compiled_breakdown(c, states) for name, c in compiled_ctrls}
    base = {r["name"]: r for r in record["rows"]}
    nb = base["naive baseline: literal Alg. 1-2 + plain eq. 5"]["median_us"]
    npj = base["projectors (naive baseline)"]["median_us"]
    n1 = base["one projector P_i (naive baseline)"]["median_us"]
    for r in record["rows"]:
        name = r["name"]
        ref = npj if name.startswith("projectors") else n1 if name.startswith("one projector") else nb
        r["speedup_vs_naive"] = ref / r["median_us"] if r["median_us"] > 0 else float("nan")
    return record


def format_table(record: dict[str, Any]) -> str:
    m = record["machine"]
    lines = [
        f"gproj-qp bench  {m['date']}  {m['cpu']} ({m['cores']} cores), Python {m['python']}, gproj_qp {m['gproj_qp']}",
        f"control cycle: {m['projector_kernel']}",
        "",
    ]
    if record.get("core"):
        lines += [
            "the compiled core against the reference implementation, the same states, per control cycle:",
            f"  {'case':<40} {'controller':<12} {'compiled median/p99 [us]':>25} {'states p99':>10} "
            f"{'one state p99':>13} {'reference median/p99 [us]':>26} {'ratio':>7} {'target':>8}   p99 target",
        ]
        for r in record["core"]:
            c, ref = r["compiled"], r["reference"]
            mark = "met" if r["meets_target"] else "missed"
            sp = c.get("state_p99_us")
            one = c.get("one_state")
            op = "" if one is None else f"{one['p99_us']:.1f}"
            lines.append(
                f"  {r['case']:<40} {r['controller']:<12} {c['median_us']:>12.1f} / {c['p99_us']:<10.1f} "
                f"{'' if sp is None else f'{sp:.1f}':>10} {op:>13} "
                f"{ref['median_us']:>12.1f} / {ref['p99_us']:<11.1f} {r['ratio']:>6.1f}x "
                f"{r['target_us']:>5.0f} us {mark:<6}  {r['p99_target_us']:.0f} us "
                f"{'met' if r['meets_p99_target'] else 'missed'}"
            )
        lines += [
            f"  (compiled: every cycle of {REPLAYS} replays of the states in order; states p99: the p99 over the "
            "states of each one's fastest replay,",
            "   what the costliest states cost without the pauses a shared machine adds to any cycle; one state p99:",
            "   the state of the median cost replayed as often, the same work every cycle: the tail the machine adds)",
        ]
        mp = record.get("machine_pauses")
        if mp:
            lines.append(
                f"  this machine's own pauses (a loop only reading the clock for {mp['seconds']:.2f} s): "
                f"{mp['per_ms_over_5us']:.2f} per ms longer than 5 us, {mp['per_ms_over_10us']:.2f} per ms longer "
                f"than 10 us, the longest {mp['longest_us']:.0f} us"
            )
            lines.append(
                f"   (a 15 us cycle meets one longer than 5 us in {1.5 * mp['per_ms_over_5us']:.1f} % of its cycles, "
                f"one longer than 10 us in {1.5 * mp['per_ms_over_10us']:.1f} %: above 1 %, the p99 is the machine's)"
            )
        lines.append("")
    if record.get("lexicographic"):
        lines += [
            "priority modes on the states where a limit binds (tight-limits run; QP solves per cycle: one per strict "
            "level in a cascade, two cascades in a transition):",
            f"  {'formulation':<12} {'mode':<24} {'median/p99 [us]':>20} {'solves/cycle':>13}",
        ]
        for r in record["lexicographic"]:
            lines.append(
                f"  {r['formulation']:<12} {r['mode']:<24} {r['median_us']:>9.1f} / {r['p99_us']:<8.1f} "
                f"{r['solves_per_cycle']:>13.2f}"
            )
        lines.append("")
    if record.get("humanoid"):
        lines += [
            "the G1 humanoid's whole-body cycle (29 joints + 6 base, 2 feet of 4 contact points, QP solved every "
            "cycle; g1-foot-switch states):",
            f"  {'controller':<46} {'cycle median/p99 [us]':>22} {'solve median/p99 [us]':>22} {'variables':>10} "
            f"{'target':>8}",
        ]
        for r in record["humanoid"]:
            c, so = r["cycle"], r["solve"]
            if r.get("compiled"):
                mark = f"{r['target_us']:>5.0f} us " + ("met" if c["median_us"] <= r["target_us"] else "missed")
            elif "ratio_to_compiled" in r:
                mark = f"{r['ratio_to_compiled']:.1f}x the compiled"
            else:
                mark = ""
            lines.append(
                f"  {r['controller']:<46} {c['median_us']:>10.0f} / {c['p99_us']:<10.0f} {so['median_us']:>10.0f} / "
                f"{so['p99_us']:<10.0f} {r['qp_variables']:>10d} {mark}"
                + (f"  ({r['failed_cycles']} failed)" if r["failed_cycles"] else "")
            )
            if r.get("switch_cycle"):
                w = r["switch_cycle"]
                lines.append(
                    f"  {'  of which: cycles of a contact switch':<46} {w['median_us']:>10.0f} / {w['p99_us']:<10.0f} "
                    f"({r['switch_cycles']} cycles; the blend solves the QP at both ends)"
                )
            if r.get("stages_us"):
                parts = ", ".join(f"{k} {v:.0f}" for k, v in r["stages_us"].items())
                lines.append(f"    where its time goes, medians [us]: {parts}")
        lines.append("")
    if record.get("adversarial"):
        from .adversarial import format_rows

        lines += [format_rows(record["adversarial"]), ""]
    lines += [
        f"{'per control cycle (LWR paper stack: posture 7 + ee 3 + elbow 3)':<58} "
        f"{'median':>9} {'p99':>9} {'vs naive':>9}",
        f"{'':<58} {'[us]':>9} {'[us]':>9} {'[x]':>9}",
    ]
    for r in record["rows"]:
        extra = f"  (solved {100 * r['solved_fraction']:.0f} % of cycles)" if "solved_fraction" in r else ""
        lines.append(f"{r['name']:<58} {r['median_us']:>9.1f} {r['p99_us']:>9.1f} {r['speedup_vs_naive']:>9.1f}{extra}")
    for key, title in (
        ("breakdown", "Python front end, where the time goes [us]"),
        ("compiled_breakdown", "compiled cycle, where the time goes [us]"),
    ):
        table = record.get(key)
        if not table:
            continue
        cols = list(table)
        lines += ["", f"{title:<44}" + "".join(f"{c:>22}" for c in cols)]
        for k, entry in enumerate(table[cols[0]]):
            vals = "".join(f"{table[c][k]['median_us']:>22.1f}" for c in cols)
            lines.append(f"{'  ' + entry['stage']:<44}{vals}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- scaling
def chain_mjcf(n: int) -> str:
    """A synthetic serial arm of ``n`` hinge joints (alternating axes), for scaling runs."""
    link = 0.6 / n
    parts = [
        '<mujoco model="chain"><compiler angle="radian" autolimits="true"/><option timestep="0.001"/>',
        "<worldbody><body name='base'><inertial pos='0 0 0' mass='1' diaginertia='0.01 0.01 0.01'/>",
    ]
    for k in range(n):
        axis = ("0 0 1", "0 1 0", "1 0 0")[k % 3]
        parts.append(
            f"<body name='l{k}' pos='0 0 {link if k else 0.1}'><joint name='j{k}' axis='{axis}' range='-2.9 2.9' "
            f"actuatorfrcrange='-200 200' damping='1'/><inertial pos='0 0 {link / 2}' mass='{2.0 / n + 0.05}' "
            f"diaginertia='0.01 0.01 0.005'/><site name='s{k}' pos='0 0 {link}'/>"
        )
    parts.append("</body>" * n + "</body></worldbody><actuator>")
    parts += [f"<motor joint='j{k}' ctrlrange='-200 200'/>" for k in range(n)]
    parts.append("</actuator></mujoco>")
    return "".join(parts)


def scaling_benchmark(
    ns: Sequence[int] = (7, 14, 30, 60), nts: Sequence[int] = (3, 6, 12), cycles: int = 300, naive_cycles: int = 3
) -> dict[str, Any]:
    """Projector and QP cycle times on synthetic chains; growth exponents fitted on log-log."""
    from .priority import PriorityMatrix
    from .robot import Robot
    from .stack import TaskStack
    from .tasks import PositionTask, PostureTask

    rows = []
    tmp = tempfile.TemporaryDirectory(prefix="gproj_qp_chain_")
    rng = np.random.default_rng(0)
    for n in ns:
        path = Path(tmp.name) / f"chain{n}.xml"
        path.write_text(chain_mjcf(n))
        robot = Robot.from_mjcf(path)
        for nt in nts:
            tasks: list = [PostureTask("posture", robot, kp=5.0, kd=0.1, accel_kp=9.0, accel_kd=6.0)]
            for k in range(nt - 1):
                site = f"s{max(0, n - 1 - (k * n) // max(nt - 1, 1))}"
                tasks.append(
                    PositionTask(f"p{k}", robot, site, [0.1, 0.1, 0.5], kp=100.0, kd=10.0, accel_kp=25.0, accel_kd=10.0)
                )
            names = [t.name for t in tasks]
            stack = TaskStack(tasks, priority=PriorityMatrix.from_order([*names[1:], "posture"], names=names))
            states = [(robot.q0 + 0.1 * rng.normal(size=n), 0.1 * rng.normal(size=n), 1.0) for _ in range(cycles)]
            st = robot.state()
            Js = []
            for q, dq, _ in states[:cycles]:
                st.update(q, dq)
                Js.append(np.vstack([task.compute(st, 0.0).jacobian for task in tasks]))
            A = stack.alpha_at(0.0)
            m = sum(stack.block_sizes)
            entry: dict[str, Any] = {"n": n, "nt": nt, "m": m}
            for label, backend in (("projectors_native", "auto"), ("projectors_numpy", "numpy")):
                sp = StackProjector(stack.block_sizes, n, backend=backend)
                if label == "projectors_native" and sp.backend != "native":
                    continue
                out = np.empty((nt, n, n))
                sp.compute(Js[0], A, out)
                t0 = time.perf_counter()
                for J in Js:
                    sp.compute_unchecked(J, A, out)
                entry[label] = (time.perf_counter() - t0) / len(Js) * 1e6
            # the literal Algorithms 1-2 for every task (slow: a few cycles suffice)
            lists = [J.tolist() for J in Js[: max(1, min(len(Js), naive_cycles))]]
            sizes = list(stack.block_sizes)
            weights = [[float(A[i, j]) for j, d in enumerate(sizes) for _ in range(d)] for i in range(nt)]
            t0 = time.perf_counter()
            for Jl in lists:
                for w in weights:
                    naive_projector(Jl, w)
            entry["projectors_naive"] = (time.perf_counter() - t0) / len(lists) * 1e6
            for form in ("wrench", "dynamics"):
                c = make_controller("qp", robot, stack, formulation=form, skip_solve_when_feasible=False)
                for q, dq, t in states[:10]:
                    c.compute(q, dq, t)
                us = _time_cycles(c.compute, states)
                entry[f"qp_{form}"] = float(np.median(us))
            rows.append(entry)
    tmp.cleanup()
    fits = {}
    for key in ("projectors_native", "projectors_numpy", "projectors_naive", "qp_wrench", "qp_dynamics"):
        for nt in nts:
            pts = [(r["n"], r[key]) for r in rows if r["nt"] == nt and key in r]
            if len(pts) >= 2:
                x = np.log([p[0] for p in pts])
                y = np.log([p[1] for p in pts])
                fits[f"{key}@nt={nt}"] = float(np.polyfit(x, y, 1)[0])
    return {"rows": rows, "exponents_in_n": fits}


def plot_scaling(result: dict[str, Any], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    nts = sorted({r["nt"] for r in rows})
    keys = [
        k
        for k in ("projectors_native", "projectors_numpy", "projectors_naive", "qp_wrench", "qp_dynamics")
        if any(k in r for r in rows)
    ]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.8), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for nt in nts:
            pts = sorted((r["n"], r[key]) for r in rows if r["nt"] == nt and key in r)
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"nt = {nt}")
        ax.set_title(key.replace("_", " "), fontsize=9)
        ns = sorted({r["n"] for r in rows})
        ax.set_xticks(ns)
        ax.set_xticks([], minor=True)
        ax.set_xticklabels([str(n) for n in ns])
        ax.set_xlabel("joints n")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("median time per cycle [us]")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def dump(record: dict[str, Any]) -> str:
    return json.dumps(record, indent=2)
