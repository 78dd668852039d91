"""Figures of runs, in the layout of the paper's Fig. 2-4, and comparisons of runs.

Every function takes one or several runs (``RunData``) so that backends can be overlaid,
and writes a PNG. Matplotlib runs headless (Agg).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

__all__ = [
    "RunData",
    "plot_joints",
    "plot_priorities_errors",
    "plot_sweep",
    "plot_task_deviation",
    "plot_task_path",
    "plot_torque_window",
    "plot_torques",
]

_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2"]
_STYLES = ["-", "--", ":", "-."]


@dataclass
class RunData:
    """A run's log with what is needed to plot it."""

    label: str
    log: dict[str, np.ndarray]
    task_names: Sequence[str]
    task_units: Sequence[str]
    task_dims: Sequence[int]
    joint_names: Sequence[str]
    tau_limit: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    transitions: Sequence[tuple[float, float]] = ()
    holds: Sequence[tuple[str, float, float]] = ()
    contact_names: Sequence[str] = ()  # a floating-base robot's contacts (their activations are logged)
    constraint_labels: Sequence[str] = ()  # the QP's constraint rows (the log's "active" columns)
    task_kinds: Sequence[str] = ()  # "posture", "orientation", "pose"... (the panels' labels)

    @property
    def t(self) -> np.ndarray:
        return self.log["t"]


def _angular_label(kinds: Sequence[str]) -> str:
    """The label of the panel of the tasks not in metres: what they are (a floating base's
    orientation tasks are no joint-space error), and their units."""
    if not kinds or set(kinds) == {"posture"}:
        return "joint-space error [rad]"
    words = {"posture": "joint", "orientation": "orientation", "pose": "pose"}
    what = ", ".join(dict.fromkeys(words.get(k, k) for k in kinds))
    return f"{what} error\n[rad" + ("; pose: m, rad]" if "pose" in kinds else "]")


def _shade(ax: plt.Axes, run: RunData, labels: bool = False) -> None:
    for t1, t2 in run.transitions:
        ax.axvspan(t1, t2, color="0.88", lw=0, zorder=0)
    if labels:
        for label, t0, t1 in run.holds:
            ax.text(
                0.5 * (t0 + t1), 1.02, label, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7
            )


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _task_colors(names: Sequence[str]) -> dict[str, str]:
    """One colour per task, the same in every panel and figure."""
    return {n: _COLORS[k % len(_COLORS)] for k, n in enumerate(names)}


def _transition_patch():
    from matplotlib.patches import Patch

    return Patch(facecolor="0.88", edgecolor="none", label="transition (eq. 7)")


def _top_tasks_at(A: np.ndarray, names: Sequence[str]) -> list[str]:
    """Active tasks that yield strictly to no other active task, for one matrix ``A``."""
    nt = len(names)
    active = [k for k in range(nt) if A[k, k] == 0.0]
    return [names[i] for i in active if not any(A[i, j] == 1.0 for j in active if j != i)]


def plot_priorities_errors(runs: Sequence[RunData], path: str | Path, *, title: str = "") -> Path:
    """Paper Fig. 2 / 3: the priority matrix and the task errors against time [s].

    * one strip per entry of the matrix that is ever non-zero: ``alpha[i, j]`` (1: task
      ``i`` yields to ``j``, drawn in ``j``'s colour), and ``alpha[i, i]`` (1: ``i`` removed,
      in grey); each entry is readable on its own, including where several move at once;
    * the Cartesian [m] and joint-space [rad] errors on linear axes, as in the paper;
    * every error on a log axis, the top task of each hold drawn thick, so that the top
      task's error falling to its floor (Table I's point) is visible next to the lower
      tasks' errors; the lemniscate's small periodic variations show there too.

    Each task has one colour in every panel; grey bands are the transitions (eq. 7).
    """
    ref = runs[0]
    names, units = list(ref.task_names), list(ref.task_units)
    nt = len(names)
    color = _task_colors(names)
    A = ref.log["alpha"].reshape(-1, nt, nt)
    entries = [(i, j) for i in range(nt) for j in range(nt) if np.nanmax(A[:, i, j]) > 0.0]
    cart = [k for k, u in enumerate(units) if u == "m"]
    ang = [k for k, u in enumerate(units) if u != "m"]
    panels = ([(cart, "Cartesian task error [m]")] if cart else []) + (
        [(ang, _angular_label([ref.task_kinds[k] for k in ang] if ref.task_kinds else []))] if ang else []
    )
    contacts = list(ref.contact_names) if "contact_s" in ref.log else []
    S = np.asarray(ref.log["contact_s"]).reshape(len(ref.t), -1) if contacts else None
    n_strips = len(entries) + len(contacts)
    heights = [0.42] * n_strips + [2.0] * len(panels) + [2.6]
    fig = plt.figure(figsize=(13.5, 0.42 * n_strips + 2.2 * len(panels) + 3.6))
    gs = fig.add_gridspec(len(heights), 1, height_ratios=heights, hspace=0.12)
    axes = [fig.add_subplot(gs[0])]
    axes += [fig.add_subplot(gs[k], sharex=axes[0]) for k in range(1, len(heights))]
    for ax, (i, j) in zip(axes, entries):
        a = A[:, i, j]
        c = "0.35" if i == j else color[names[j]]
        ax.fill_between(ref.t, 0.0, a, color=c, alpha=0.35, lw=0)
        ax.plot(ref.t, a, color=c, lw=1.2)
        ax.set_ylim(-0.08, 1.12)
        ax.set_yticks([0, 1])
        ax.tick_params(labelsize=6, labelbottom=False)
        what = f"{names[i]} removed" if i == j else f"{names[i]} yields to {names[j]}"
        ax.text(1.005, 0.5, f"$\\alpha$[{names[i]}, {names[j]}]: {what}", transform=ax.transAxes, fontsize=7,
                va="center")  # fmt: skip
        _shade(ax, ref)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    for k, (ax, cname) in enumerate(zip(axes[len(entries) : n_strips], contacts)):
        assert S is not None
        ax.fill_between(ref.t, 0.0, S[:, k], color="0.15", alpha=0.25, lw=0)
        ax.plot(ref.t, S[:, k], color="0.15", lw=1.2, ls="--")
        ax.set_ylim(-0.08, 1.12)
        ax.set_yticks([0, 1])
        ax.tick_params(labelsize=6, labelbottom=False)
        ax.text(1.005, 0.5, f"s[{cname}]: contact engaged (every task yields to it)", transform=ax.transAxes,
                fontsize=7, va="center")  # fmt: skip
        _shade(ax, ref)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    if n_strips:
        _shade(axes[0], ref, labels=True)
    holds = list(ref.holds)
    top_by_hold = []
    for _, t0, t1 in holds:
        k = int(np.searchsorted(ref.t, 0.5 * (t0 + t1)))
        k = min(k, len(ref.t) - 1)
        top_by_hold.append((t0, t1, _top_tasks_at(A[k], names)))
    err_axes = axes[n_strips:]
    for axp, (ks, ylabel) in zip(err_axes, panels):
        for r_i, run in enumerate(runs):
            for k in ks:
                axp.plot(run.t, run.log["err_norm"][:, k], color=color[names[k]], ls=_STYLES[r_i % 4], lw=1.2,
                         label=names[k] + (f" ({run.label})" if len(runs) > 1 else ""))  # fmt: skip
        axp.set_ylabel(ylabel, fontsize=8)
        axp.set_ylim(bottom=0.0)
        axp.grid(alpha=0.3)
        axp.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.005, 0.5), frameon=False)
        axp.tick_params(labelsize=7, labelbottom=False)
        _shade(axp, ref)
    axl = err_axes[-1]
    for r_i, run in enumerate(runs):
        for k, n in enumerate(names):
            e = np.asarray(run.log["err_norm"][:, k], dtype=float)
            e = np.where(e > 0, e, np.nan)
            axl.semilogy(run.t, e, color=color[n], ls=_STYLES[r_i % 4], lw=0.9, alpha=0.8,
                         label=f"{n} [{units[k]}]" + (f" ({run.label})" if len(runs) > 1 else ""))  # fmt: skip
            for t0, t1, tops in top_by_hold:  # the top task of each hold, drawn thick
                if n in tops:
                    sel = (run.t >= t0) & (run.t < t1)
                    axl.semilogy(run.t[sel], e[sel], color=color[n], ls=_STYLES[r_i % 4], lw=3.0)
    axl.set_ylabel("task error (log) [m | rad]", fontsize=8)
    axl.grid(alpha=0.3, which="both")
    handles, labels = axl.get_legend_handles_labels()
    from matplotlib.lines import Line2D

    handles += [Line2D([], [], color="k", lw=3.0), _transition_patch()]
    labels += ["top task of the hold (thick)", "transition (eq. 7)"]
    axl.legend(handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(1.005, 0.5), frameon=False)
    axl.tick_params(labelsize=7)
    _shade(axl, ref)
    axl.set_xlabel("time [s]")
    legend = (
        "strips: the priority matrix, alpha[i, j] in [0, 1] (1: i yields to j, in j's colour; "
        "alpha[i, i] = 1: i removed, grey); grey bands: transitions (eq. 7)"
    )
    if contacts:
        legend += "; dashed: contact activations s (eq. 7)"
    fig.suptitle((title + "\n" if title else "") + legend, fontsize=9, y=0.995)
    fig.subplots_adjust(left=0.07, right=0.78, top=0.93, bottom=0.05)
    return _save(fig, path)


def plot_task_path(
    runs: Sequence[RunData],
    path: str | Path,
    task: str,
    windows: Sequence[tuple[float, float]],
    *,
    axes_names: tuple[str, str] = ("y", "z"),
    title: str = "",
) -> Path:
    """Paper Fig. 4: desired vs actual path of a 3-D position task in a plane of the base
    frame [m] over the time ``windows`` (e.g. the holds where the task is on top), with the
    start and direction marked; beside it the tracking error [m] against time on a log axis
    (at plot resolution desired and actual overlap: the error shows how far apart they are)."""
    ref = runs[0]
    k = list(ref.task_names).index(task)
    off = int(np.sum(ref.task_dims[:k]))
    idx = {"x": 0, "y": 1, "z": 2}
    a, b = idx[axes_names[0]], idx[axes_names[1]]
    fig, (ax, axe) = plt.subplots(1, 2, figsize=(13.0, 5.4), gridspec_kw={"width_ratios": [1.0, 1.25]})

    def pieces(t: np.ndarray, X: np.ndarray) -> np.ndarray:
        # one piece per window, separated by a NaN row: windows are not joined by a line
        rows = []
        for w0, w1 in windows:
            rows.append(X[(t >= w0) & (t < w1)])
            rows.append(np.full((1, X.shape[1]), np.nan))
        return np.vstack(rows)

    des = pieces(ref.t, ref.log["desired"][:, off : off + 3])
    ax.plot(des[:, a], des[:, b], color="k", lw=2.4, alpha=0.3, label="desired")
    for r_i, run in enumerate(runs):
        d = run.log["desired"][:, off : off + 3]
        act = pieces(run.t, d - run.log["err"][:, off : off + 3])
        ax.plot(act[:, a], act[:, b], color=_COLORS[r_i % len(_COLORS)], lw=1.0, ls=_STYLES[r_i % 4],
                label=f"actual ({run.label})")  # fmt: skip
    for w0, w1 in windows:  # start and direction of every window's desired path
        sel = np.flatnonzero((ref.t >= w0) & (ref.t < w1))
        if sel.size < 20:
            continue
        p0 = ref.log["desired"][sel[0], off : off + 3]
        p1 = ref.log["desired"][sel[min(150, sel.size - 1)], off : off + 3]
        ax.plot(p0[a], p0[b], "o", color="k", ms=6, zorder=5)
        ax.annotate("", xy=(p1[a], p1[b]), xytext=(p0[a], p0[b]),
                    arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5}, zorder=6)  # fmt: skip
        ax.annotate(f"start {w0:g} s", (p0[a], p0[b]), textcoords="offset points", xytext=(6, -12), fontsize=7)
    ax.set_xlabel(f"{axes_names[0]} [m] (robot base frame)")
    ax.set_ylabel(f"{axes_names[1]} [m] (robot base frame)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    # below the axes: inside, any corner covers a part of a closed path (the lemniscate's)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    span = ", ".join(f"[{w0:g}, {w1:g}] s" for w0, w1 in windows)
    ax.set_title(f"path while {task} is on top: {span}\n(dot: start, arrow: direction of travel)", fontsize=9)
    for r_i, run in enumerate(runs):
        e = np.asarray(run.log["err_norm"][:, k], dtype=float)
        axe.semilogy(run.t, np.where(e > 0, e, np.nan), color=_COLORS[r_i % len(_COLORS)], ls=_STYLES[r_i % 4],
                     lw=0.9, label=f"{task} tracking error ({run.label})")  # fmt: skip
    for w0, w1 in windows:
        axe.axvspan(w0, w1, color="tab:green", alpha=0.08, lw=0)
    _shade(axe, ref)
    from matplotlib.patches import Patch

    handles, _ = axe.get_legend_handles_labels()
    handles += [Patch(facecolor="tab:green", alpha=0.2, label="drawn on the left"), _transition_patch()]
    axe.legend(handles=handles, fontsize=8, loc="lower right")
    axe.set_xlabel("time [s]")
    axe.set_ylabel(f"|{task} error| [m] (log)")
    axe.grid(alpha=0.3, which="both")
    axe.set_title(f"{task} tracking error over the whole run", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_torques(runs: Sequence[RunData], path: str | Path, *, title: str = "") -> Path:
    """Commanded torque of every joint [N m], one autoscaled panel per joint (so that the
    shape of each transition is visible; a limit is drawn where the torque comes within
    half of it, and always written in the label), and below them the largest torque rate
    over the joints [N m/s] on a log axis: a smooth transition keeps it small, a jump shows
    as a spike. Grey bands: the transitions (eq. 7)."""
    ref = runs[0]
    n = len(ref.joint_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(12, 1.3 * n + 2.8), sharex=True,
                             gridspec_kw={"height_ratios": [1.0] * n + [1.9]})  # fmt: skip
    for j, ax in enumerate(axes[:n]):
        peak = 0.0
        for r_i, run in enumerate(runs):
            tau = run.log["tau_cmd"][:, j]
            peak = max(peak, float(np.nanmax(np.abs(tau))))
            ax.plot(run.t, tau, color=_COLORS[r_i % len(_COLORS)], lw=0.9, ls=_STYLES[r_i % 4], label=run.label)
        lim = ref.tau_limit[j]
        if peak > 0.5 * lim:
            ax.axhline(lim, color="k", ls="--", lw=0.8)
            ax.axhline(-lim, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{ref.joint_names[j]} [N m]\n(limit {lim:g})", fontsize=7)
        _shade(ax, ref)
        ax.grid(alpha=0.25)
        ax.tick_params(labelsize=7)
    axr = axes[n]
    for r_i, run in enumerate(runs):
        dt = np.diff(run.t)
        rate = np.nanmax(np.abs(np.diff(run.log["tau_cmd"], axis=0)), axis=1) / np.where(dt > 0, dt, np.nan)
        axr.semilogy(run.t[1:], np.where(rate > 0, rate, np.nan), color=_COLORS[r_i % len(_COLORS)], lw=0.8,
                     ls=_STYLES[r_i % 4], label=f"max over joints of |d tau / dt| ({run.label})")  # fmt: skip
    _shade(axr, ref)
    axr.set_ylabel("torque rate\n[N m/s] (log)", fontsize=8)
    axr.set_ylim(bottom=1e-4)  # below that, rounding
    axr.grid(alpha=0.3, which="both")
    handles, _ = axr.get_legend_handles_labels()
    axr.legend(handles=[*handles, _transition_patch()], fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0),
               ncol=2, frameon=False)  # fmt: skip
    axr.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, ncol=len(runs), loc="upper right")
    axr.set_xlabel("time [s]")
    fig.suptitle(title or "commanded joint torques (dashed: torque limits where approached)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_task_deviation(run: RunData, path: str | Path, *, title: str = "") -> Path:
    """Which task paid for the limits: per task, how far the QP moved its command relative to
    the unconstrained one (the log's ``task_dev``; log axis, moves above 1e-4 drawn; a move
    of a zero command is drawn at the top), and below it how many constraint rows were
    active; left the whole run, right a zoom on the cycles where a task was moved by more
    than 1 % (they are often a few hundred milliseconds of a long run). Grey bands: the
    transitions (eq. 7)."""
    log = run.log
    t = run.t
    dev = np.asarray(log["task_dev"], dtype=float).reshape(t.size, -1)
    n_active = np.asarray(log["n_active"], dtype=float).ravel()
    n_active = np.where(np.isfinite(n_active), n_active, 0.0)
    moved_any = np.flatnonzero(np.nanmax(np.where(np.isfinite(dev), dev, 1e9), axis=1) > 0.01)
    rows_on: list[tuple[int, str]] = []  # (column, label) of the rows ever active
    act = None
    if "active" in log and run.constraint_labels:
        act = np.asarray(log["active"], dtype=float).reshape(t.size, -1)
        rows_on = [(k, lbl) for k, lbl in enumerate(run.constraint_labels) if np.any(np.abs(act[:, k]) > 0)]
    n_rows = 3 if rows_on else 2
    ratios = [3.0, 1.0] + ([max(1.2, 0.28 * len(rows_on))] if rows_on else [])
    fig, axes = plt.subplots(
        n_rows,
        2,
        figsize=(13, 5.4 + (0.22 * len(rows_on) + 0.6 if rows_on else 0.0)),
        sharex="col",
        gridspec_kw={"height_ratios": ratios, "width_ratios": [1.6, 1.0]},
    )
    colors = _task_colors(run.task_names)
    fin = dev[np.isfinite(dev)]
    top = max(float(fin.max()) if fin.size else 1.0, 1.0) * 2.0
    span = (float(t[0]), float(t[-1]))
    if moved_any.size:
        z0, z1 = float(t[moved_any[0]]), float(t[moved_any[-1]])
        pad = max(0.1 * (z1 - z0), 0.05)
        zoom = (max(span[0], z0 - pad), min(span[1], z1 + pad))
    else:
        zoom = span
    for col, (lo, hi) in enumerate((span, zoom)):
        ax, axn = axes[0][col], axes[1][col]
        for k, name in enumerate(run.task_names):
            d = dev[:, k].copy()
            d[np.isinf(d)] = top
            d[~(d > 1e-4)] = np.nan
            label = f"{name} (moved > 1 % in {int(np.count_nonzero(dev[:, k] > 0.01))} cycles)" if col == 0 else None
            ax.semilogy(t, d, ".", ms=2.0 if col == 0 else 3.0, color=colors[name], label=label)
        ax.axhline(0.01, color="k", ls=":", lw=0.8)
        ax.set_ylim(1e-4, top * 1.5)
        _shade(ax, run)
        ax.grid(alpha=0.3, which="both")
        axn.step(t, n_active, where="post", color="k", lw=0.8)
        _shade(axn, run)
        axn.grid(alpha=0.3)
        axn.set_xlim(lo, hi)
        last = axn
        if rows_on and act is not None:
            axa = axes[2][col]
            for y, (k, _) in enumerate(rows_on):
                for side, color in ((-1.0, "tab:blue"), (1.0, "tab:red")):
                    on = act[:, k] == side
                    if on.any():
                        axa.plot(t[on], np.full(int(on.sum()), y), "|", ms=6, color=color)
            axa.set_yticks(range(len(rows_on)))
            axa.set_yticklabels([lbl for _, lbl in rows_on] if col == 0 else [], fontsize=7)
            axa.set_ylim(-0.7, len(rows_on) - 0.3)
            _shade(axa, run)
            axa.grid(alpha=0.3, axis="x")
            axa.set_xlim(lo, hi)
            last = axa
        last.set_xlabel("time [s]" + ("" if col == 0 else " (zoom on the moved cycles)"))
    axes[0][0].set_ylabel("|command change| /\n|unconstrained command|", fontsize=8)
    axes[1][0].set_ylabel("active\nconstraint rows", fontsize=8)
    if rows_on:
        axes[2][0].set_ylabel("which row\n(red: at its upper bound,\nblue: at its lower)", fontsize=7)
    handles, _ = axes[0][0].get_legend_handles_labels()
    axes[0][0].legend(handles=[*handles, _transition_patch()], fontsize=7, loc="upper left", ncol=2)
    fig.suptitle(title or "which task paid for the limits", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_joints(runs: Sequence[RunData], path: str | Path, *, title: str = "") -> Path:
    """Joint positions [rad] against their limits (dashed)."""
    ref = runs[0]
    n = len(ref.joint_names)
    fig, axes = plt.subplots(n, 1, figsize=(11, 1.35 * n + 0.8), sharex=True)
    for j, ax in enumerate(axes):
        for r_i, run in enumerate(runs):
            ax.plot(
                run.t,
                run.log["q"][:, j],
                color=_COLORS[r_i % len(_COLORS)],
                lw=0.9,
                ls=_STYLES[r_i % 4],
                label=run.label,
            )
        ax.axhline(ref.q_max[j], color="k", ls="--", lw=0.8)
        ax.axhline(ref.q_min[j], color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{ref.joint_names[j]} [rad]", fontsize=8)
        _shade(ax, ref)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, ncol=len(runs), loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "joint positions (dashed: position limits)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_torque_window(runs: Sequence[RunData], path: str | Path, t0: float, t1: float, *, title: str = "") -> Path:
    """All joint torques [N m] over a time window (e.g. around an insertion)."""
    ref = runs[0]
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for r_i, run in enumerate(runs):
        sel = (run.t >= t0) & (run.t <= t1)
        for j, name in enumerate(run.joint_names):
            ax.plot(
                run.t[sel],
                run.log["tau_cmd"][sel, j],
                color=_COLORS[j % len(_COLORS)],
                ls=_STYLES[r_i % 4],
                lw=1.0,
                label=name if r_i == 0 else None,
            )
    _shade(ax, ref)
    ax.set_xlim(t0, t1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("commanded torque [N m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


# --------------------------------------------------------------------------- sweeps
def _numeric(values: Sequence) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _groups(param, rows: Sequence[dict]) -> tuple[list[str], list[list[dict]]]:
    """Rows grouped by a parameter: by value for a grid axis, a choice or few distinct values,
    else in (up to) six bins of equal counts."""
    vals = [r[param.name] for r in rows]
    distinct = sorted({repr(v) for v in vals})
    if param.is_grid or param.kind == "choice" or not _numeric(vals) or len(distinct) <= 6:
        order = list(param.args) if param.is_grid or param.kind == "choice" else sorted(set(vals), key=repr)
        labels = [f"{v:g}" if _numeric([v]) else str(v) for v in order]
        return labels, [[r for r in rows if r[param.name] == v] for v in order]
    x = np.array(vals, dtype=float)
    edges = np.unique(np.quantile(x, np.linspace(0.0, 1.0, 7)))
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    labels = [f"{_short(edges[k])}-{_short(edges[k + 1])}" for k in range(len(edges) - 1)]
    return labels, [[r for r, i in zip(rows, idx) if i == k] for k in range(len(edges) - 1)]


def plot_sweep(spec, rows: Sequence[dict], folder: str | Path) -> list[Path]:
    """A sweep's summary figures: the success rate per parameter, each metric against each
    parameter (successful runs in blue, the others in orange), and for two grid axes a
    heatmap of each metric's median."""
    folder = Path(folder)
    params = list(spec.parameters)
    out: list[Path] = []
    if not params:
        return out
    n = len(rows)
    # success rate per parameter
    fig, axes = plt.subplots(1, len(params), figsize=(3.6 * len(params) + 0.6, 3.4), squeeze=False)
    for ax, p in zip(axes[0], params):
        labels, groups = _groups(p, rows)
        rate = [np.mean([bool(r["success"]) for r in g]) if g else np.nan for g in groups]
        xs = np.arange(len(labels))
        ax.bar(xs, rate, color=_COLORS[0], width=0.7)
        for x, g, v in zip(xs, groups, rate):
            ax.text(x, (0.0 if np.isnan(v) else v) + 0.02, f"n={len(g)}", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(xs, labels, rotation=30 if len(labels) > 3 else 0, ha="right" if len(labels) > 3 else "center")
        ax.set_ylim(0.0, 1.12)
        ax.set_xlabel(p.name)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    cond = "; ".join(spec.success) if spec.success else "finished"
    fig.suptitle(f"{spec.name}: success rate per parameter ({n} runs; success: {cond})", fontsize=9)
    fig.tight_layout()
    out.append(_save(fig, folder / "success_rate.png"))
    # metric against parameter: coloured by another grid axis with few values (if any),
    # filled markers for successful runs, crosses for the others
    metrics = [m for m in spec.metrics if any(isinstance(r.get(m), (int, float)) and np.isfinite(r[m]) for r in rows)][
        :6
    ]
    if metrics:
        fig, axes = plt.subplots(
            len(metrics), len(params), figsize=(3.6 * len(params) + 0.8, 2.4 * len(metrics) + 0.8), squeeze=False
        )
        legend_ax = None
        for i, m in enumerate(metrics):
            good = [r for r in rows if isinstance(r.get(m), (int, float)) and np.isfinite(r[m])]
            y_all = np.array([r[m] for r in good], dtype=float)
            log = y_all.size > 0 and y_all.min() > 0.0 and y_all.max() / y_all.min() > 100.0
            for j, p in enumerate(params):
                ax = axes[i][j]
                other = next((q for q in params if q is not p and q.is_grid and len(q.args) <= 5), None)
                series = (
                    [(None, good)]
                    if other is None
                    else [(v, [r for r in good if r[other.name] == v]) for v in other.args]
                )
                labels, _ = _groups(p, good)
                continuous = not (p.is_grid or p.kind == "choice") and _numeric([r[p.name] for r in good])
                pos = {lbl: k for k, lbl in enumerate(labels)}
                for s_i, (value, sel_rows) in enumerate(series):
                    color = _COLORS[s_i % len(_COLORS)]
                    name = "" if other is None else f"{other.name} = {value}"
                    g_labels, g_rows = _groups(p, sel_rows) if sel_rows else ([], [])

                    def xs_of(rs, g_labels=g_labels, g_rows=g_rows, p=p, pos=pos, continuous=continuous):
                        if continuous:
                            return np.array([r[p.name] for r in rs], dtype=float)
                        return np.array(
                            [pos[next(lb for lb, g in zip(g_labels, g_rows) if r in g)] for r in rs], dtype=float
                        )

                    for ok in (True, False):
                        sel = [r for r in sel_rows if bool(r["success"]) == ok]
                        if not sel:
                            continue
                        x = xs_of(sel)
                        if not continuous and other is None:
                            x = x + np.random.default_rng(0).uniform(-0.15, 0.15, x.size)  # jitter, fixed
                        label = (name + ("" if ok else " (no success)")).strip() or ("success" if ok else "no success")
                        ax.plot(
                            x, [r[m] for r in sel], "o" if ok else "x", ms=3.5 if ok else 5, color=color, alpha=0.75,
                            label=label,
                        )  # fmt: skip
                    if not continuous and g_rows:
                        med = [np.median([r[m] for r in g]) if g else np.nan for g in g_rows]
                        if other is None:  # one series: the medians as bars
                            ax.plot([pos[lb] for lb in g_labels], med, "_", ms=18, mew=2, color="k")
                        else:  # a series per value of the other axis: its medians joined
                            ax.plot([pos[lb] for lb in g_labels], med, "-", lw=1, color=color, alpha=0.8)
                if not continuous:
                    ax.set_xticks(np.arange(len(labels)), labels, rotation=30 if len(labels) > 3 else 0)
                elif p.kind == "loguniform":
                    ax.set_xscale("log")
                if other is not None and i == 0 and legend_ax is None:
                    legend_ax = ax
                if log:
                    ax.set_yscale("log")
                ax.grid(alpha=0.3)
                if i == len(metrics) - 1:
                    ax.set_xlabel(p.name)
                if j == 0:
                    ax.set_ylabel(m, fontsize=8)
        (legend_ax or axes[0][0]).legend(fontsize=6, loc="best")
        lost = sum(1 for r in rows if r["status"] != "ok")
        fig.suptitle(
            f"{spec.name}: metrics per parameter ({n} runs; o success, x no success; black bars or lines: medians"
            + (f"; {lost} failed, crashed or partial, not drawn" if lost else "")
            + ")",
            fontsize=9,
        )
        fig.tight_layout()
        out.append(_save(fig, folder / "metrics.png"))
    # two grid axes: a heatmap of each (non-constant) metric's median, the longer axis upright
    grid = [p for p in params if p.is_grid]
    varying = [m for m in metrics if len({r[m] for r in rows if isinstance(r.get(m), (int, float))}) > 1]
    if len(grid) == 2 and varying:
        a, b = sorted(grid, key=lambda q: len(q.args))  # a across, b (the longer) upright
        from matplotlib.colors import LogNorm

        width = 2.2 * len(varying) + 0.6 * len(a.args) * len(varying) + 0.6
        fig, axes = plt.subplots(1, len(varying), figsize=(width, 1.2 + 0.42 * len(b.args)), squeeze=False)
        for ax, m in zip(axes[0], varying):
            Z = np.full((len(b.args), len(a.args)), np.nan)
            for u, va in enumerate(a.args):
                for v, vb in enumerate(b.args):
                    ys = [
                        r[m] for r in rows if r[a.name] == va and r[b.name] == vb and isinstance(r.get(m), (int, float))
                    ]
                    if ys:
                        Z[v, u] = float(np.median(ys))
            fin = Z[np.isfinite(Z)]
            norm = LogNorm() if fin.size and fin.min() > 0 and fin.max() / fin.min() > 100.0 else None
            im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis", norm=norm)
            for v in range(Z.shape[0]):
                for u in range(Z.shape[1]):
                    if np.isfinite(Z[v, u]):
                        ax.text(u, v, _short(Z[v, u]), ha="center", va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(a.args)), [str(x) for x in a.args], fontsize=7)
            ax.set_yticks(range(len(b.args)), [str(x) for x in b.args], fontsize=7)
            ax.set_xlabel(a.name)
            ax.set_ylabel(b.name)
            ax.set_title(f"median {m}" + (" (log colour)" if norm else ""), fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.08)
        skipped = [m for m in metrics if m not in varying]
        fig.suptitle(
            f"{spec.name}: {b.name} x {a.name}"
            + (f" ({', '.join(skipped)}: the same in every run)" if skipped else ""),
            fontsize=9,
        )
        fig.tight_layout()
        out.append(_save(fig, folder / "heatmap.png"))
    return out


def _short(z: float) -> str:
    """A number in at most ~5 characters for a heatmap cell."""
    a = abs(z)
    if a == 0.0:
        return "0"
    if a >= 1e4:
        return f"{z / 1e3:.0f}k"
    if a >= 1e3:
        return f"{z / 1e3:.1f}k"
    if a >= 0.01:
        return f"{z:.3g}"
    return f"{z:.1e}".replace("e-0", "e-")
