"""Run a scenario end to end: simulate, then write metrics, Table I, figures and video.

A run folder holds ``log.npz`` (see :mod:`gproj_qp.runlog`), ``metrics.json`` (see
:mod:`gproj_qp.metrics`), ``table1.md``, ``priorities_errors.png`` (paper Fig. 2/3),
``<task>_path.png`` for moving targets (paper Fig. 4), ``torques.png``, ``joints.png``
and, on request, ``video.mp4``. An interrupted or failed run still writes its log and a
``metrics.json`` with ``"partial": true``.

The default folder is ``runs/<scenario>/<backend>[-<formulation>][-lexicographic]``
(``gproj-qp demo`` lays its runs out the same way). A run never overwrites another: a
folder that holds a run already (:func:`~gproj_qp.runlog.holds_run`) gets a sibling
numbered ``-2``, ``-3``... (said in the log and in :attr:`RunOutcome.earlier`), unless
``overwrite=True``.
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
from .figures import RunData, plot_joints, plot_priorities_errors, plot_task_deviation, plot_task_path, plot_torques
from .metrics import compute_metrics, table1_markdown, write_metrics
from .priority import PriorityMatrix
from .runlog import load_log, unused_run_folder
from .scenario import Scenario
from .tasks import PositionTask
from .trajectories import ConstantTarget
from .validation import as_float, check_folder_name, safe_file_stem

__all__ = ["RunOutcome", "run_data", "run_scenario", "scenario_metrics"]

logger = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """What :func:`run_scenario` produced."""

    folder: Path  #: where the run was written
    metrics: dict[str, Any]
    files: list[Path] = field(default_factory=list)
    interrupted: bool = False
    #: the folder asked for, when it held an earlier run (kept: this run is in ``folder``)
    earlier: Path | None = None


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
        transitions=[(tr.t1, tr.t2) for tr in st.schedule.transitions]
        + [(sw.t1, sw.t2) for c in st.contacts for sw in st.contact_schedule(c.name).switches if sw.t2 > sw.t1],
        holds=scenario.hold_windows(),
        contact_names=[c.name for c in st.contacts],
        task_kinds=[type(t).__name__.removesuffix("Task").lower() for t in st.tasks],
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
    support = support_metrics(scenario, log) if r.floating and scenario.stack.contacts else None
    if r.floating:  # the joint metrics read the actuated joints
        log = dict(log, q=np.asarray(log["q"])[:, r.joint_q_index], dq=np.asarray(log["dq"])[:, r.joint_v_index])
    out = compute_metrics(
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
        constraint_labels=controller.constraint_labels,
    )
    if support is not None:
        out["support"] = support
    _name_joint_limits(out, log, controller)
    return out


def _name_joint_limits(metrics: dict[str, Any], log: dict[str, np.ndarray], controller: Any) -> None:
    """For each active ``ddq[j]`` row of ``metrics["active_constraints"]``: which joint limit
    made the bound (``limit``: ``q_max[j4]``, ``v_max[j4]``...; ``limit_kind``), the most
    frequent over its active cycles, from the logged states."""
    active = metrics.get("active_constraints")
    jb = getattr(controller, "joint_bounds", None)
    if not active or jb is None or "active" not in log:
        return
    labels = list(controller.constraint_labels)
    names = list(controller.joint_names)
    act = np.asarray(log["active"], dtype=float)
    for key, entry in active.items():
        row, side = key[:-2], key[-2:]
        if not row.startswith("ddq[") or row not in labels:
            continue
        joint = row[4:-1]
        j = names.index(joint)
        cycles = np.flatnonzero(act[:, labels.index(row)] == (-1.0 if side == ">=" else 1.0))
        counts: dict[str, int] = {}
        for k in cycles[:: max(1, cycles.size // 500)]:  # at most ~500 states looked at
            lo, hi = jb.binding_limits(np.asarray(log["q"][k]), np.asarray(log["dq"][k]))
            src = (lo if side == ">=" else hi)[j]
            if src:
                counts[src] = counts.get(src, 0) + 1
        if counts:
            src = max(counts, key=lambda s: counts[s])
            entry["limit"] = f"{src}[{joint}]"
            entry["limit_kind"] = "position limit, viability" if src.startswith("q") else "velocity limit"


def support_metrics(scenario: Scenario, log: dict[str, np.ndarray], *, settle: float = 0.5) -> dict[str, Any]:
    """What a floating-base run must show, from its log (the plant's contact forces, the
    measured state):

    * ``base_height_deviation_m``: the largest ``|z - z(0)|`` of the base [m];
    * ``slip_m``: per contact, the largest distance its frame moved [m] while engaged
      (``s = 1``), from where it was when that engagement began (for a point contact at
      the centre of a foot sphere this includes the sphere's rolling);
    * ``min_cone_margin``: the smallest ``(mu f_z - |f_t|) / f_z`` of the plant's contact
      points (negative: outside the cone), ``min_cop_margin_m``: the smallest distance [m]
      of the centre of pressure inside the contact's support polygon (its points;
      negative: outside), both over engaged contacts carrying >= 10 % of m g; and the
      cycles where a lightly loaded contact (2-10 % of m g: a foot being loaded or
      unloaded, or kept engaged under a centre of mass over the other one) had a point
      outside the cone or its centre of pressure outside its points;
    * ``double_support_load_ratio``: min and max of the plant's total normal force / (m g)
      over the cycles with every contact engaged, after ``settle`` [s], the centre of
      mass at rest (slower than 1 mm/s);
    * ``switches``: per contact release or engagement, the largest torque step in one
      cycle [N m] and the largest rate of the plant's normal force on that contact [N/s]
      (and of the QP's commanded one), over the switch and the 0.5 s after it; and the
      switch's own step (``switch_torque_step`` [N m], ``switch_load_rate`` [N/s]): over
      the switch, the largest difference between the command and a twin controller's whose
      contact activations lag one cycle, on the same measured state (``Simulation.shadow``):
      what the switching law alone does in one cycle, without the plant's answer (a foot
      touching or bouncing on the floor); ``twin_agreement_before``: their largest
      difference in the 20 ms before the switch, where they must agree (the solver's
      tolerance); None without a twin; the switches that start after the run's last cycle
      (a short ``duration``) are not measured: they are listed in ``switches_after_end``;
    * ``fell``: the base more than 0.1 m below its start.
    """
    stack = scenario.stack
    contacts = stack.contacts
    t = np.asarray(log["t"])
    q = np.asarray(log["q"])
    dt = 1.0 / scenario.control_rate
    s = np.asarray(log["contact_s"]).reshape(len(t), len(contacts))
    pos = np.asarray(log["contact_pos"]).reshape(len(t), len(contacts), 3)
    plant = np.asarray(log["plant_force"]).reshape(len(t), len(contacts), 3)
    tau = np.asarray(log["tau_cmd"])
    cmd = np.asarray(log["contact_force"]).reshape(len(t), len(contacts), 3)  # the QP's (NaN on failed cycles)
    shadow_step = np.asarray(log["shadow_step"]).reshape(len(t)) if "shadow_step" in log else None
    shadow_load = np.asarray(log["shadow_load"]).reshape(len(t), len(contacts)) if "shadow_load" in log else None
    dz = q[:, 2] - q[0, 2]
    slip: dict[str, float] = {}
    for k, c in enumerate(contacts):
        worst = 0.0
        start = None
        for i in range(len(t)):
            if s[i, k] >= 1.0 and np.all(np.isfinite(pos[i, k])):
                start = pos[i, k] if start is None else start
                worst = max(worst, float(np.linalg.norm(pos[i, k] - start)))
            else:
                start = None
        slip[c.name] = worst
    cone = np.asarray(log["cone_margin"]).reshape(len(t), len(contacts))
    cop = np.asarray(log["cop_margin"]).reshape(len(t), len(contacts))
    engaged = s >= 1.0
    mg = scenario.robot.mass * 9.81
    loaded = engaged & (plant[:, :, 2] >= 0.1 * mg)  # the cone and CoP figures: contacts carrying >= 10 % of m g
    light = engaged & ~loaded & np.isfinite(cone)
    # double support, at rest: every contact engaged, after settle, the centre of mass
    # moving slower than 1 mm/s (sum f_z = m (g + c_z''), so only at rest is it m g)
    com = np.asarray(log["com"]).reshape(len(t), 3)
    vc = np.zeros(len(t))
    if len(t) > 20:
        vc[10:-10] = np.linalg.norm(com[20:] - com[:-20], axis=1) / (20 * dt)
        vc[:10], vc[-10:] = np.inf, np.inf
    both = np.all(engaged, axis=1) & (t >= settle) & (vc < 1e-3)
    load = plant[:, :, 2].sum(axis=1) / mg
    switches = []
    beyond = []  # the switches the run ended before (a short --duration): not measured
    t_end = float(t[-1]) if t.size else -np.inf
    for c in contacts:
        for sw in stack.contact_schedule(c.name).switches:
            k = contacts.index(c)
            if sw.t1 > t_end:
                beyond.append(
                    {"contact": c.name, "kind": "engage" if sw.target == 1.0 else "release", "t_start": sw.t1}
                )
                continue
            win = (t >= sw.t1 - dt / 2) & (t <= sw.t2 + 0.5)
            idx = np.flatnonzero(win)
            idx = idx[idx > 0]
            step = float(np.max(np.abs(tau[idx] - tau[idx - 1]))) if idx.size else float("nan")
            rate = float(np.max(np.abs(plant[idx, k, 2] - plant[idx - 1, k, 2])) / dt) if idx.size else float("nan")
            dcmd = np.abs(cmd[idx, k, 2] - cmd[idx - 1, k, 2]) if idx.size else np.array([np.nan])
            cmd_rate = float(np.nanmax(dcmd) / dt) if np.any(np.isfinite(dcmd)) else float("nan")
            # the switch's own step: the command against a twin's one cycle behind on the
            # contacts, on the same state (the twin agrees elsewhere: outside, the floor of
            # the solver's tolerance)
            own = (t > sw.t1 - dt / 2) & (t <= sw.t2 + dt + dt / 2)
            floor_win = (t >= sw.t1 - SWITCH_MARGIN) & (t <= sw.t1 - dt / 2)
            own_step = _nanmax(shadow_step[own]) if shadow_step is not None else None
            own_load = _nanmax(np.abs(shadow_load[own, k])) if shadow_load is not None else None
            agree = _nanmax(shadow_step[floor_win]) if shadow_step is not None else None
            switches.append(
                {
                    "contact": c.name,
                    "label": sw.label,
                    "kind": "engage" if sw.target == 1.0 else "release",
                    "t_start": sw.t1,
                    "duration": sw.t2 - sw.t1,
                    "max_torque_step": step,
                    "max_force_rate": rate,
                    "max_commanded_force_rate": cmd_rate,
                    "switch_torque_step": own_step,
                    "switch_load_rate": None if own_load is None else own_load / dt,
                    "twin_agreement_before": agree,
                }
            )
    # cycles where an engaged contact bore no load in the plant (a foot engaged under a
    # centre of mass held over the other one carries a few newtons, and may graze)
    unloaded = {
        c.name: int(np.sum(engaged[:, k] & (t >= settle) & (plant[:, k, 2] <= 0.0))) for k, c in enumerate(contacts)
    }
    return {
        "base_height_deviation_m": float(np.max(np.abs(dz))),
        "slip_m": slip,
        "max_slip_m": max(slip.values(), default=0.0),
        "min_cone_margin": _nanmin(np.where(loaded, cone, np.nan)),
        "min_cop_margin_m": _nanmin(np.where(loaded, cop, np.nan)),  # None for point contacts
        "light_load_cycles_outside_cone": int(np.sum(light & (cone < 0.0))),
        "light_load_cycles_cop_outside": int(np.sum(light & (cop < 0.0))),
        "double_support_load_ratio": [float(load[both].min()), float(load[both].max())] if np.any(both) else None,
        "switches": switches,
        "switches_after_end": beyond,
        "engaged_unloaded_cycles": unloaded,
        "fell": bool(np.min(dz) < -0.1),
    }


def _nanmax(x: np.ndarray) -> float | None:
    """The largest finite value, None when there is none."""
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def _nanmin(x: np.ndarray) -> float | None:
    """The smallest finite value, None when there is none."""
    x = x[np.isfinite(x)]
    return float(x.min()) if x.size else None


def _moving_position_tasks(scenario: Scenario) -> list[str]:
    return [
        t.name for t in scenario.stack.tasks if isinstance(t, PositionTask) and not isinstance(t.target, ConstantTarget)
    ]


#: [s] a switch's twin runs from this long before the switch to this long after it
SWITCH_MARGIN = 0.02


def switch_windows(scenario: Scenario, ctrl: Any) -> list[tuple[float, float]]:
    """The time windows around the contact switches of a floating-base QP run where a
    one-cycle-lagged twin is computed (none for the other runs)."""
    if not hasattr(ctrl, "activation_lag"):
        return []
    stack = scenario.stack
    return [
        (sw.t1 - SWITCH_MARGIN, sw.t2 + ctrl.control_dt + SWITCH_MARGIN)
        for c in stack.contacts
        for sw in stack.contact_schedule(c.name).switches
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
    overwrite: bool = False,
) -> RunOutcome:
    """Simulate ``scenario`` with a backend and write everything into ``out`` (default
    ``runs/<scenario>/<backend>[-<formulation>]``; see the module).

    Args:
        backend: ``"analytical"`` or ``"qp"`` (QP options from the scenario's ``[qp]``
            table, then ``controller_options``).
        duration: simulated time [s] (default the scenario's).
        video: also write ``video.mp4`` (the ``video`` extra; checked before the run).
        overwrite: write into ``out`` even if it holds a run (default: a new numbered
            folder next to it, :attr:`RunOutcome.folder`).
    """
    options = dict(controller_options or {})
    T = as_float(duration, "duration", low=0.0, low_open=True) if duration is not None else scenario.duration
    if video:  # before the run, not after minutes of simulation
        check_video_writer()
    ctrl = scenario.controller(backend, **options)
    formulation = getattr(ctrl, "formulation", None)
    solver = getattr(getattr(ctrl, "solver", None), "name", None)
    priority_mode = getattr(ctrl, "priority_mode", None)
    if out is None:  # a name with a separator or '..' would write outside runs/
        check_folder_name(scenario.name, "the scenario name", "runs/")
    requested = Path(out) if out is not None else Path("runs") / scenario.name / run_tag(backend, ctrl)
    folder = requested if overwrite else unused_run_folder(requested)
    earlier = requested if folder != requested else None
    if earlier is not None:
        logger.warning("%s holds an earlier run, kept: this run is written to %s", earlier, folder)
    folder.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {
        "scenario": scenario.name,
        "scenario_file": str(scenario.path) if scenario.path else None,
        "robot": robot_source(scenario.robot),
        "backend": backend,
        "formulation": formulation,
        "solver": solver,
        "priority_mode": priority_mode,
        "contact_switching": getattr(ctrl, "contact_switching", None),
        "wrench_projector": getattr(ctrl, "wrench_projector", None) if formulation == "wrench" else None,
        "torque_limit_scale": options.get("torque_limit_scale", scenario.torque_limit_scale),
        "requested_duration": T,
        "gproj_qp_version": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    sim = scenario.simulation(ctrl)
    windows = switch_windows(scenario, ctrl)
    if windows:
        # a twin whose contact activations lag one cycle: what each switch alone does to the
        # command (metrics: switches[*].switch_torque_step)
        twin_opts = dict(options, on_fault="fallback")  # a measurement never stops a run
        if hasattr(ctrl, "mass_estimate"):  # the twin follows the controller's mass estimate (its torque is never sent)
            twin_opts["mass_estimate"] = "off"
        twin = scenario.controller(backend, **twin_opts)
        twin.activation_lag = ctrl.control_dt
        sim.shadow(twin, windows)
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
    return RunOutcome(folder, metrics, files, interrupted, earlier)


def robot_source(robot: Any) -> str:
    """What loads ``robot`` again (:func:`~gproj_qp.robot.load_robot`): a shipped or
    example-robot-data name, else its model file (a replay of a run made with ``--robot``)."""
    from .robot import available_robots

    if robot.name.startswith("erd:") or robot.name in available_robots() or robot.path is None:
        return str(robot.name)
    return str(robot.path)


def run_tag(backend: str, controller: Any) -> str:
    """A run's folder name under ``runs/<scenario>/``: ``analytical``, ``qp-wrench``,
    ``qp-dynamics-lexicographic``..."""
    formulation = getattr(controller, "formulation", None)
    tag = backend + (f"-{formulation}" if formulation else "")
    if getattr(controller, "priority_mode", None) == "lexicographic":
        tag += "-lexicographic"
    return tag


def write_figures(scenario: Scenario, log: dict[str, np.ndarray], ctrl: Any, folder: Path, *, label: str) -> list[Path]:
    data = run_data(scenario, log, label, ctrl.tau_limit)
    data.constraint_labels = ctrl.constraint_labels
    title = f"{scenario.name}: {label}"
    out = [
        plot_priorities_errors([data], folder / "priorities_errors.png", title=title),
        plot_torques([data], folder / "torques.png", title=f"{title}: commanded torques and torque rate"),
        plot_joints([data], folder / "joints.png", title=f"{title}: joint positions (dashed: limits)"),
    ]
    dev = np.asarray(log["task_dev"], dtype=float) if "task_dev" in log else np.zeros(0)
    if np.any(dev > 0.01):  # a limit moved a task's command: say which and when
        out.append(
            plot_task_deviation(
                data, folder / "task_deviation.png", title=f"{title}: which task paid for the limits, and when"
            )
        )
    for task in _moving_position_tasks(scenario):
        windows = [
            (t0, t1) for (lbl, t0, t1), ph in zip(scenario.hold_windows(), scenario_phases_top(scenario)) if task in ph
        ]
        if windows:
            out.append(
                plot_task_path(
                    [data],
                    folder / f"{safe_file_stem(task)}_path.png",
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
    """Replay a log offscreen into an MP4 (needs the ``video`` extra: imageio, imageio-ffmpeg).

    The frames are the offscreen renders of :mod:`gproj_qp.render`, converted to the
    video's YUV 4:2:0 with exact rounding and tagged (BT.601 matrix, sRGB primaries and
    transfer, limited range): ffmpeg's default conversion lost 1-1.5 of 255 levels of
    brightness on the way in and again on the way out, and untagged files are left to
    each player's guess."""
    imageio = check_video_writer()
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
    try:
        writer: Any = imageio.get_writer(
            path, fps=fps, codec="libx264", quality=7, macro_block_size=8, output_params=list(VIDEO_COLOUR)
        )
    except (ValueError, RuntimeError, OSError) as exc:  # no backend for .mp4, or ffmpeg refused
        raise GprojError(f"cannot write the video {path}: {exc}; {_VIDEO_EXTRA}") from exc
    with Renderer(m, width, height) as r, writer as w:
        for i in idx:
            # the log holds Pinocchio's configuration; MuJoCo's free joint orders it otherwise
            d.qpos[:] = scenario.robot.plant_state(log["q"][i], np.zeros(scenario.robot.nv))[0]
            mujoco.mj_forward(m, d)
            markers: list[tuple[Any, Any]] = [
                (log["desired"][i, offsets[k] : offsets[k] + 3], colors[c % 3]) for c, (k, _) in enumerate(pos_tasks)
            ]
            w.append_data(r.render(d, markers))
    return path


_VIDEO_EXTRA = (
    "a video (--video) needs the 'video' extra: pip install 'gproj-qp[video]' (imageio and its ffmpeg plugin, "
    "imageio-ffmpeg)"
)

#: ffmpeg options of the MP4: exact RGB -> YUV rounding (and chroma), and the colour tags
#: that say how to convert back (BT.601 matrix as swscale uses, sRGB primaries and transfer
#: as MuJoCo renders, limited range; the primaries and transfer reach the stream only
#: through x264's own options)
VIDEO_COLOUR = (
    "-sws_flags", "accurate_rnd+full_chroma_int",
    "-colorspace", "smpte170m", "-color_range", "tv",
    "-x264-params", "colorprim=bt709:transfer=iec61966-2-1:colormatrix=smpte170m:range=tv",
)  # fmt: skip


def check_video_writer() -> Any:
    """``imageio.v2`` if it can write MP4s (its ffmpeg plugin installed), else a
    :class:`~gproj_qp.errors.GprojError` naming the ``video`` extra."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg
    except ImportError as exc:
        raise GprojError(f"{_VIDEO_EXTRA}; {exc}") from exc
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:  # the plugin without its ffmpeg binary
        raise GprojError(f"{_VIDEO_EXTRA}; {exc}") from exc
    return imageio
