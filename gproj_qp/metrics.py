"""Numbers that summarise a run: per-phase steady-state errors, limits, smoothness, timing.

``metrics.json`` (see :func:`compute_metrics`)::

    {"scenario", "backend", "formulation", "solver", "dt", "duration", "partial",
     "tasks": [...], "units": {...},
     "phases": [{"label", "t_start", "t_end", "top_tasks",
                 "steady_state_error": {TASK: float}, "tracking_rms": {TASK: float}}],
     "torque_limits", "max_torque_ratio", "max_torque_rate", "joint_limit_violation",
     "max_velocity_ratio", "control_time_us": {"median", "p99", "max"}, "budget_overruns",
     "solve_time_us": {...}, "fallback_cycles", "unconstrained_fraction",
     "task_deviation": {TASK: {"cycles_moved", "max", "unbounded_cycles"}} (QP backends),
     "faults": {"fallback_cycles", "by_status": {STATUS: {"cycles", "first_t",
     "first_message"}}, "gravity_exceeds_limit": {JOINT: {"cycles", "max_needed", "limit"}}},
     "limit_exceedances": {"torque" | "velocity": {JOINT: {"cycles", "max_ratio", "first_t",
     "limit"}}}}

* steady-state error: mean error norm over the last second of a phase's hold (task units);
* tracking RMS: RMS of the error norm over the whole hold;
* ``max_torque_ratio``: max over time and joints of |commanded torque| / torque limit
  (the limits in force: scaled by ``torque_limit_scale``);
* ``max_torque_rate``: max over cycles and joints of |tau_k - tau_(k-1)| / dt [N m/s];
* ``joint_limit_violation``: largest excursion beyond a joint position limit [rad];
* ``budget_overruns``: cycles whose control time exceeded the control period ``dt``;
* ``faults``: the failed cycles by status, and the joints that could not hold gravity;
* ``limit_exceedances``: per joint, the cycles whose commanded torque exceeded its limit
  in force, or whose speed exceeded its velocity limit (counted by the simulation).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .priority import PriorityMatrix

__all__ = ["PAPER_TABLE_I", "compute_metrics", "table1_markdown", "top_tasks", "write_metrics"]

#: Table I of the paper (hardware, steady-state error norms): (priority, posture [rad], ee [m], elbow [m]).
PAPER_TABLE_I = [
    ("1>2>3", 1.94e-6, 0.10, 0.19),
    ("2>3>1", 0.39, 9.4e-3, 0.20),
    ("3>2>1", 0.52, 0.20, 7.0e-3),
    ("2>1", 0.13, 6.6e-3, 0.24),
    ("3>2>1", 0.53, 0.20, 5.5e-3),
]


def top_tasks(matrix: PriorityMatrix) -> list[str]:
    """Active tasks that yield strictly to no other active task."""
    A = matrix.values
    names = matrix.names
    active = [k for k in range(len(names)) if A[k, k] == 0.0]
    return [names[i] for i in active if not any(A[i, j] == 1.0 for j in active if j != i)]


def _stats(x: np.ndarray) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def compute_metrics(
    log: Mapping[str, np.ndarray],
    *,
    task_names: Sequence[str],
    task_units: Sequence[str],
    phases: Sequence[tuple[str, float, float]],
    phase_matrices: Sequence[PriorityMatrix],
    tau_limit: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    v_max: np.ndarray,
    dt: float,
    info: Mapping[str, Any],
    settle_window: float = 1.0,
    constraint_labels: Sequence[str] = (),
) -> dict[str, Any]:
    """Metrics of a run log; ``phases`` are (label, hold start, hold end) [s]."""
    t = np.asarray(log["t"])
    err = np.atleast_2d(np.asarray(log["err_norm"]))
    if err.shape[0] != t.shape[0]:
        err = err.reshape(t.shape[0], -1)
    out: dict[str, Any] = dict(info)
    out["dt"] = float(dt)
    out["duration"] = float(t[-1] + dt) if t.size else 0.0
    out["cycles"] = int(t.size)
    out["tasks"] = list(task_names)
    out["units"] = dict(zip(task_names, task_units))
    out["phases"] = []
    for (label, t0, t1), A in zip(phases, phase_matrices):
        reached = t.size and t[-1] + dt >= t1 - 1e-9
        w_end = min(t1, (t[-1] + dt) if t.size else 0.0)
        sel = (t >= max(t0, w_end - settle_window)) & (t < w_end)
        hold = (t >= t0) & (t < w_end)
        ph: dict[str, Any] = {"label": label, "t_start": float(t0), "t_end": float(t1), "complete": bool(reached)}
        ph["top_tasks"] = top_tasks(A)
        if np.any(sel):
            ph["steady_state_error"] = {n: float(np.nanmean(err[sel, k])) for k, n in enumerate(task_names)}
            ph["tracking_rms"] = {n: float(np.sqrt(np.nanmean(err[hold, k] ** 2))) for k, n in enumerate(task_names)}
            ph["max_error"] = {n: float(np.nanmax(err[hold, k])) for k, n in enumerate(task_names)}
        else:
            ph["steady_state_error"] = {n: None for n in task_names}
            ph["tracking_rms"] = {n: None for n in task_names}
            ph["max_error"] = {n: None for n in task_names}
        out["phases"].append(ph)
    tau = np.asarray(log["tau_cmd"])
    q = np.asarray(log["q"])
    dq = np.asarray(log["dq"])
    out["torque_limits"] = [float(x) for x in tau_limit]
    out["max_torque_ratio"] = float(np.max(np.abs(tau) / tau_limit)) if tau.size else 0.0
    out["max_torque_rate"] = float(np.max(np.abs(np.diff(tau, axis=0))) / dt) if tau.shape[0] > 1 else 0.0
    viol = np.maximum(q - q_max, q_min - q)
    out["joint_limit_violation"] = float(max(0.0, float(np.max(viol)))) if q.size else 0.0
    out["max_velocity_ratio"] = float(np.max(np.abs(dq) / v_max)) if dq.size else 0.0
    out["control_time_us"] = _stats(np.asarray(log["compute_us"]))
    ct = np.asarray(log["compute_us"])
    #: cycles whose control time exceeded the control period (the loop's deadline)
    out["budget_overruns"] = int(np.count_nonzero(ct[np.isfinite(ct)] > dt * 1e6))
    out["solve_time_us"] = _stats(np.asarray(log["solve_us"]))
    out["fallback_cycles"] = int(np.nansum(log["fallback"]))
    out["unconstrained_fraction"] = float(np.nanmean(log["unconstrained"])) if t.size else float("nan")
    if "task_dev" in log and t.size:
        out["task_deviation"] = task_deviation_summary(log, task_names)
    if "active" in log and constraint_labels and t.size:
        out["active_constraints"] = active_constraint_summary(log, constraint_labels, task_names)
    return out


def active_constraint_summary(
    log: Mapping[str, np.ndarray], labels: Sequence[str], task_names: Sequence[str]
) -> dict[str, Any]:
    """Per constraint row and side that was ever active (``"tau[j2]<="``): the cycles it was
    active, the first and last time [s], and per task the cycles in which the QP moved that
    task by more than 1 % while the row was active (who paid for it)."""
    t = np.asarray(log["t"])
    act = np.asarray(log["active"], dtype=float).reshape(t.size, -1)
    dev = np.asarray(log["task_dev"], dtype=float).reshape(t.size, -1) if "task_dev" in log else None
    out: dict[str, Any] = {}
    for k, name in enumerate(labels):
        for side, suffix in ((-1.0, ">="), (1.0, "<=")):
            on = act[:, k] == side
            n = int(np.count_nonzero(on))
            if not n:
                continue
            idx = np.flatnonzero(on)
            entry: dict[str, Any] = {"cycles": n, "first_t": float(t[idx[0]]), "last_t": float(t[idx[-1]])}
            if dev is not None:
                entry["tasks_moved"] = {
                    task: int(np.count_nonzero(dev[on, j] > MOVED)) for j, task in enumerate(task_names)
                }
            out[name + suffix] = entry
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["cycles"]))


#: a task counts as moved by the QP in a cycle when its command changed by more than this
#: fraction of its unconstrained command
MOVED = 0.01


def task_deviation_summary(log: Mapping[str, np.ndarray], task_names: Sequence[str]) -> dict[str, Any]:
    """Per task, how often and how far the QP moved its command (the log's ``task_dev``,
    relative; see ``ControlResult.task_deviation``): ``cycles_moved`` (more than 1 % of its
    unconstrained command), ``max`` (relative; None if never decided by a QP) and
    ``unbounded_cycles`` (moved while its unconstrained command was zero)."""
    t = np.asarray(log["t"])
    dev = np.asarray(log["task_dev"], dtype=float).reshape(t.size, -1)
    out: dict[str, Any] = {}
    for k, name in enumerate(task_names):
        d = dev[:, k]
        fin = d[np.isfinite(d)]
        out[name] = {
            "cycles_moved": int(np.count_nonzero(d > MOVED)),
            "max": float(fin.max()) if fin.size else None,
            "unbounded_cycles": int(np.count_nonzero(np.isinf(d))),
        }
    return out


def write_metrics(metrics: Mapping[str, Any], path: str | Path) -> Path:
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(metrics, indent=2, allow_nan=True))
    tmp.replace(path)
    return path


def _fmt(x: Any) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.2e}" if (abs(x) < 1e-2 and x != 0) else f"{x:.3g}"


def table1_markdown(metrics: Mapping[str, Any], *, with_paper: bool = True) -> str:
    """The paper's Table I layout (steady-state error norms per phase) with our numbers."""
    names = metrics["tasks"]
    units = metrics["units"]
    head = f"Steady-state task errors: {metrics.get('scenario', '')}, backend `{metrics.get('backend', '')}`"
    if metrics.get("formulation"):
        head += f" (`{metrics['formulation']}`, solver `{metrics.get('solver', '')}`)"
    lines = [f"### {head}", ""]
    lines.append(
        "Mean error norm over the last second of each phase's hold; **bold**: the phase's top task. "
        + ("Paper: KUKA LWR hardware (Table I)." if with_paper else "")
    )
    lines.append("")
    cols = ["phase (priority)"] + [f"{n} [{units[n]}]" for n in names]
    if with_paper:
        cols += [f"paper {n}" for n in names]
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "---|" * len(cols))
    for k, ph in enumerate(metrics["phases"]):
        row = [ph["label"] + ("" if ph.get("complete", True) else " (partial)")]
        for n in names:
            v = _fmt(ph["steady_state_error"].get(n))
            row.append(f"**{v}**" if n in ph["top_tasks"] else v)
        if with_paper:
            paper = PAPER_TABLE_I[k][1:] if k < len(PAPER_TABLE_I) else ("",) * len(names)
            row += [_fmt(v) if v != "" else "" for v in paper][: len(names)]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    ct = metrics["control_time_us"]
    lines.append(
        f"max torque / limit {metrics['max_torque_ratio']:.3f}; "
        f"max torque rate {metrics['max_torque_rate']:.3g} N m/s; "
        f"joint-limit excursion {metrics['joint_limit_violation']:.2e} rad; "
        f"fallback cycles {metrics['fallback_cycles']}; "
        f"control time median {ct['median']:.0f} us, p99 {ct['p99']:.0f} us."
    )
    return "\n".join(lines) + "\n"
