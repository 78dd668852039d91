"""Run a scenario end to end: simulate, then write metrics, Table I, figures and video.

A run folder holds ``log.npz`` (see :mod:`gproj_qp.runlog`), ``metrics.json`` (see
:mod:`gproj_qp.metrics`), ``table1.md``, ``priorities_errors.png`` (paper Fig. 2/3),
``<task>_path.png`` for moving targets (paper Fig. 4), ``torques.png``, ``joints.png``
and, on request, ``video.mp4``. An interrupted or failed run still writes its log and a
``metrics.json`` with ``"partial": true``.
"""

from __future__ import annotations

import logging
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import GprojError
from .figures import RunData, plot_joints, plot_priorities_errors, plot_task_path, plot_torques
from .metrics import compute_metrics, table1_markdown, write_metrics
from .priority import PriorityMatrix
from .runlog import load_log
from .scenario import Scenario
from .tasks import PositionTask
from .trajectories import ConstantTarget
from .validation import as_float

__all__ = ["RunOutcome", "run_data", "run_scenario", "scenario_metrics"]

logger = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """What :func:`run_scenario` produced."""

    folder: Path
    metrics: dict[str, Any]
    files: list[Path] = field(default_factory=list)
    interrupted: bool = False


def run_data(scenario: Scenario, log: dict[str, np.ndarray], label: str, tau_limit: np.ndarray) -> RunData:
    """A :class:`~gproj_qp.figures.RunData` for plotting a scenario's log."""
    st = scenario.stack
    return RunData(
        label=label,
        log=log,
        task_names=st.names,
        task_units=[t.units for t in st.tasks],
        task_dims=st.block_sizes,
        joint_names=scenario.robot.joint_names,
        tau_limit=tau_limit,
        q_min=scenario.robot.q_min,
        q_max=scenario.robot.q_max,
        transitions=[(tr.t1, tr.t2) for tr in st.schedule.transitions],
        holds=scenario.hold_windows(),
    )


def scenario_metrics(
    scenario: Scenario, log: dict[str, np.ndarray], controller: Any, info: dict[str, Any]
) -> dict[str, Any]:
    """Metrics of a scenario's run log (phases from the scenario's timeline)."""
    holds = scenario.hold_windows()
    mats = [
        PriorityMatrix(scenario.stack.names, scenario.stack.alpha_at(t1 - 1e-6 if t1 > t0 else t0))
        for _, t0, t1 in holds
    ]
    r = scenario.robot
    if r.floating:  # the joint metrics read the actuated joints
        log = dict(log, q=np.asarray(log["q"])[:, r.joint_q_index], dq=np.asarray(log["dq"])[:, r.joint_v_index])
    return compute_metrics(
        log,
        task_names=scenario.stack.names,
        task_units=[t.units for t in scenario.stack.tasks],
        phases=holds,
        phase_matrices=mats,
        tau_limit=controller.tau_limit,
        q_min=scenario.robot.q_min,
        q_max=scenario.robot.q_max,
        v_max=scenario.robot.v_max,
        dt=1.0 / scenario.control_rate,
        info=info,
    )


def _moving_position_tasks(scenario: Scenario) -> list[str]:
    return [
        t.name for t in scenario.stack.tasks if isinstance(t, PositionTask) and not isinstance(t.target, ConstantTarget)
    ]


def run_scenario(
    scenario: Scenario,
    backend: str = "analytical",
    out: str | Path | None = None,
    *,
    duration: float | None = None,
    figures: bool = True,
    video: bool = False,
    progress: bool = False,
    catch_interrupt: bool = True,
    controller_options: dict[str, Any] | None = None,
) -> RunOutcome:
    """Simulate ``scenario`` with a backend and write everything into ``out``.

    Args:
        backend: ``"analytical"`` or ``"qp"`` (QP options from the scenario's ``[qp]``
            table, then ``controller_options``).
        duration: simulated time [s] (default the scenario's).
    """
    options = dict(controller_options or {})
    T = as_float(duration, "duration", low=0.0, low_open=True) if duration is not None else scenario.duration
    ctrl = scenario.controller(backend, **options)
    formulation = getattr(ctrl, "formulation", None)
    solver = getattr(getattr(ctrl, "solver", None), "name", None)
    name = f"{scenario.name}-{backend}" + (f"-{formulation}" if formulation else "")
    folder = Path(out) if out is not None else Path("runs") / name
    folder.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {
        "scenario": scenario.name,
        "scenario_file": str(scenario.path) if scenario.path else None,
        "backend": backend,
        "formulation": formulation,
        "solver": solver,
        "torque_limit_scale": options.get("torque_limit_scale", scenario.torque_limit_scale),
        "requested_duration": T,
        "gproj_qp_version": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    sim = scenario.simulation(ctrl)
    files: list[Path] = []
    interrupted = False
    error: BaseException | None = None
    try:
        result = sim.run(T, out=folder, progress=progress, keep_log=False, catch_interrupt=catch_interrupt, meta=info)
        interrupted = result.interrupted
    except BaseException as exc:
        error = exc
    if error is not None and not (folder / "log_schema.json").exists():
        raise error  # failed before the first cycle: nothing was written
    log = load_log(folder)
    complete = (
        not interrupted
        and error is None
        and log["t"].size > 0
        and log["t"][-1] + 1.0 / scenario.control_rate >= T - 1e-9
    )
    info["partial"] = not complete
    if error is not None:
        info["error"] = f"{type(error).__name__}: {error}"
    metrics = scenario_metrics(scenario, log, ctrl, info) if log["t"].size else dict(info, phases=[])
    metrics["faults"] = sim.faults.as_dict()
    metrics["limit_exceedances"] = sim.limits.as_dict()
    files.append(write_metrics(metrics, folder / "metrics.json"))
    files.append(folder / "log.npz")
    if log["t"].size:
        with_paper = scenario.name.startswith("icra2015")
        (folder / "table1.md").write_text(table1_markdown(metrics, with_paper=with_paper))
        files.append(folder / "table1.md")
    if error is not None:
        raise error
    if figures and log["t"].size:
        files += write_figures(scenario, log, ctrl, folder, label=backend + (f"/{formulation}" if formulation else ""))
    if video and log["t"].size:
        files.append(write_video(scenario, log, folder / "video.mp4"))
    return RunOutcome(folder, metrics, files, interrupted)


def write_figures(scenario: Scenario, log: dict[str, np.ndarray], ctrl: Any, folder: Path, *, label: str) -> list[Path]:
    data = run_data(scenario, log, label, ctrl.tau_limit)
    title = f"{scenario.name}: {label}"
    out = [
        plot_priorities_errors([data], folder / "priorities_errors.png", title=title),
        plot_torques([data], folder / "torques.png", title=f"{title}: commanded torques and torque rate"),
        plot_joints([data], folder / "joints.png", title=f"{title}: joint positions (dashed: limits)"),
    ]
    for task in _moving_position_tasks(scenario):
        windows = [
            (t0, t1) for (lbl, t0, t1), ph in zip(scenario.hold_windows(), scenario_phases_top(scenario)) if task in ph
        ]
        if windows:
            out.append(
                plot_task_path(
                    [data],
                    folder / f"{task}_path.png",
                    task,
                    windows,
                    title=f"{title}: {task} path, desired vs actual (paper Fig. 4)",
                )
            )
    return out


def scenario_phases_top(scenario: Scenario) -> list[list[str]]:
    """The top tasks of every hold of a scenario."""
    from .metrics import top_tasks

    return [
        top_tasks(PriorityMatrix(scenario.stack.names, scenario.stack.alpha_at(0.5 * (t0 + t1))))
        for _, t0, t1 in scenario.hold_windows()
    ]


def write_video(
    scenario: Scenario, log: dict[str, np.ndarray], path: Path, *, fps: int = 30, width: int = 640, height: int = 480
) -> Path:
    """Replay a log offscreen into an MP4 (needs the ``video`` extra: imageio, imageio-ffmpeg)."""
    try:
        import imageio.v2 as imageio
    except ImportError as exc:
        raise GprojError(
            "--video needs the 'video' extra: pip install 'gproj-qp[video]' (imageio, imageio-ffmpeg)"
        ) from exc
    import mujoco

    from .render import Renderer

    m = scenario.robot.mj_model
    d = mujoco.MjData(m)
    t = log["t"]
    frames_t = np.arange(t[0], t[-1], 1.0 / fps)
    idx = np.searchsorted(t, frames_t)
    pos_tasks = [(k, t_) for k, t_ in enumerate(scenario.stack.tasks) if isinstance(t_, PositionTask) and t_.dim == 3]
    offsets = np.concatenate([[0], np.cumsum(scenario.stack.block_sizes)])
    colors = [(0.9, 0.1, 0.1, 0.8), (0.1, 0.4, 0.95, 0.8), (0.1, 0.7, 0.2, 0.8)]
    writer: Any = imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8)
    with Renderer(m, width, height) as r, writer as w:
        for i in idx:
            d.qpos[:] = log["q"][i]
            mujoco.mj_forward(m, d)
            markers: list[tuple[Any, Any]] = [
                (log["desired"][i, offsets[k] : offsets[k] + 3], colors[c % 3]) for c, (k, _) in enumerate(pos_tasks)
            ]
            w.append_data(r.render(d, markers))
    return path
