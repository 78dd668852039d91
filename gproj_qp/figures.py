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

    @property
    def t(self) -> np.ndarray:
        return self.log["t"]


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


def plot_priorities_errors(runs: Sequence[RunData], path: str | Path, *, title: str = "") -> Path:
    """Paper Fig. 2 / 3: the alphas (top), Cartesian task errors [m] and joint-space task
    errors [rad] (below), against time [s]; transitions shaded."""
    ref = runs[0]
    names, units = list(ref.task_names), list(ref.task_units)
    nt = len(names)
    cart = [k for k, u in enumerate(units) if u == "m"]
    ang = [k for k, u in enumerate(units) if u != "m"]
    rows = 1 + (1 if cart else 0) + (1 if ang else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(12.5, 2.6 * rows + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    ax = axes[0]
    A = ref.log["alpha"].reshape(-1, nt, nt)
    c = 0
    for i in range(nt):
        for j in range(nt):
            a = A[:, i, j]
            if np.nanmax(a) - np.nanmin(a) > 1e-12 or np.nanmax(a) > 0:
                ax.plot(
                    ref.t,
                    a,
                    color=_COLORS[c % len(_COLORS)],
                    ls=_STYLES[(c // len(_COLORS)) % 4],
                    lw=1.3,
                    label=f"$\\alpha_{{{names[i]},{names[j]}}}$",
                )
                c += 1
    ax.set_ylabel("priority $\\alpha_{ij}$")
    ax.set_ylim(-0.05, 1.05)
    if c:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.005, 0.5), frameon=False)
    _shade(ax, ref, labels=True)
    panels = []
    if cart:
        panels.append((cart, "Cartesian task error [m]"))
    if ang:
        panels.append((ang, "joint-space task error [rad]"))
    for axp, (ks, ylabel) in zip(axes[1:], panels):
        for r_i, run in enumerate(runs):
            for k in ks:
                axp.plot(
                    run.t,
                    run.log["err_norm"][:, k],
                    color=_COLORS[k % len(_COLORS)],
                    ls=_STYLES[r_i % 4],
                    lw=1.2,
                    label=f"{names[k]}" + (f" ({run.label})" if len(runs) > 1 else ""),
                )
        axp.set_ylabel(ylabel)
        axp.set_ylim(bottom=0.0)
        axp.grid(alpha=0.3)
        axp.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.005, 0.5), frameon=False)
        _shade(axp, ref)
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=10, y=0.995)
    fig.tight_layout()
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
    frame [m], over the time ``windows`` (e.g. the holds where the task is on top)."""
    ref = runs[0]
    k = list(ref.task_names).index(task)
    off = int(np.sum(ref.task_dims[:k]))
    idx = {"x": 0, "y": 1, "z": 2}
    a, b = idx[axes_names[0]], idx[axes_names[1]]
    fig, ax = plt.subplots(figsize=(6.5, 5.2))

    def pieces(t: np.ndarray, X: np.ndarray) -> np.ndarray:
        # one piece per window, separated by a NaN row: windows are not joined by a line
        rows = []
        for w0, w1 in windows:
            rows.append(X[(t >= w0) & (t < w1)])
            rows.append(np.full((1, X.shape[1]), np.nan))
        return np.vstack(rows)

    des = pieces(ref.t, ref.log["desired"][:, off : off + 3])
    ax.plot(des[:, a], des[:, b], color="k", lw=2.2, alpha=0.35, label="desired")
    for r_i, run in enumerate(runs):
        d = run.log["desired"][:, off : off + 3]
        act = pieces(run.t, d - run.log["err"][:, off : off + 3])
        ax.plot(
            act[:, a],
            act[:, b],
            color=_COLORS[r_i % len(_COLORS)],
            lw=1.0,
            ls=_STYLES[r_i % 4],
            label=f"actual ({run.label})",
        )
    ax.set_xlabel(f"{axes_names[0]} [m] (robot base frame)")
    ax.set_ylabel(f"{axes_names[1]} [m] (robot base frame)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    span = ", ".join(f"[{w0:g}, {w1:g}] s" for w0, w1 in windows)
    ax.set_title(title or f"{task} path while {task} is on top ({span})", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_torques(runs: Sequence[RunData], path: str | Path, *, title: str = "") -> Path:
    """Commanded torque of every joint [N m] against its limit (dashed), one panel per joint."""
    ref = runs[0]
    n = len(ref.joint_names)
    fig, axes = plt.subplots(n, 1, figsize=(11, 1.35 * n + 0.8), sharex=True)
    for j, ax in enumerate(axes):
        for r_i, run in enumerate(runs):
            ax.plot(
                run.t,
                run.log["tau_cmd"][:, j],
                color=_COLORS[r_i % len(_COLORS)],
                lw=0.9,
                ls=_STYLES[r_i % 4],
                label=run.label,
            )
        lim = ref.tau_limit[j]
        ax.axhline(lim, color="k", ls="--", lw=0.8)
        ax.axhline(-lim, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{ref.joint_names[j]} [N m]", fontsize=8)
        span = max(lim, float(np.nanmax(np.abs(ref.log["tau_cmd"][:, j]))))
        ax.set_ylim(-1.15 * span, 1.15 * span)
        _shade(ax, ref)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, ncol=len(runs), loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "commanded joint torques (dashed: torque limits in force)", fontsize=10)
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
