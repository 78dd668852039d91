r"""A live viewer: the robot, its targets and its priority matrix in a browser, with the
priorities changed while it runs (``gproj-qp view``; the optional ``viz`` extra: viser).

:class:`LiveViewer` runs a scenario's simulation in a thread, paced to real time (or a
multiple of it; pause and single steps), and serves a page on ``127.0.0.1`` (the port
printed; 0 picks a free one; another host only with ``allow_remote`` and a token, see
:mod:`gproj_qp.viewer_access`) with:

* the plant from its model's own geometry (MuJoCo geoms: meshes, boxes, spheres,
  capsules, cylinders), posed at every displayed frame;
* each Cartesian task's target (a sphere in the task's colour) and its frame's current
  position (a smaller one);
* the priority matrix as a live heatmap (``alpha[i, j]``: how much ``i`` yields to ``j``;
  the diagonal: removal), with the phase or transition under way named;
* task errors (``log10 |e|``) and joint torques as time series over the last seconds.

Priority changes from the page (a new order, a swap, a soft entry, removing or inserting
a task, each with a duration) or from Python (:meth:`LiveViewer.swap`,
:meth:`~LiveViewer.transition_to`, :meth:`~LiveViewer.set_soft`, :meth:`~LiveViewer.remove`,
:meth:`~LiveViewer.insert`) go through the same :class:`~gproj_qp.stack.TaskStack` methods a
script uses, with ``start="now"``: each is applied by the simulation thread between two
cycles and starts an eq. 7 transition at the next cycle, never in the past. The first live
change cancels the scenario's scheduled transitions that have not started yet (a live
session takes over from the script; the page says so). A change the stack refuses (a
transition over entries another one is still moving, say) is reported, never applied
half-way.

The run is logged like ``gproj-qp run`` (``log.npz`` in the run folder, kept when the
viewer is stopped), so :class:`ReplayViewer` (``gproj-qp view --replay RUN_DIR``) can scrub
it later with the same panels.
"""

from __future__ import annotations

import itertools
import logging
import os
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .errors import GprojError, InputError
from .validation import check_folder_name

__all__ = ["LiveViewer", "ReplayViewer", "ViewerError", "priority_chain", "priority_heatmap", "require_viser"]

logger = logging.getLogger(__name__)

#: task colours, the same as the figures'
_TASK_RGB = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (140, 86, 75)]


class ViewerError(GprojError):
    """The viewer cannot start or do what was asked (a missing extra, no display, a bad port)."""


def require_viser() -> Any:
    """The ``viser`` module, or a :class:`ViewerError` that says how to install it."""
    try:
        import viser
    except ImportError as exc:
        raise ViewerError(
            "the live viewer needs viser, from the optional 'viz' extra: pip install 'gproj-qp[viz]'"
        ) from exc
    return viser


# --------------------------------------------------------------------------- heatmap
def priority_heatmap(alpha: np.ndarray, names: Sequence[str], *, title: str = "", size: int = 360) -> np.ndarray:
    """An RGB image (``size x size x 3``, uint8) of the priority matrix: cell ``(i, j)`` is
    ``alpha[i, j]`` (0 white, 1 dark blue; the diagonal, removal, in grey tones), each cell
    labelled with its value, rows and columns with the task names."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    A = np.asarray(alpha, dtype=float)
    nt = A.shape[0]
    fig = Figure(figsize=(size / 100.0, size / 100.0), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.3, 0.05, 0.66, 0.66))
    off = np.where(np.eye(nt, dtype=bool), np.nan, A)
    ax.imshow(off, vmin=0.0, vmax=1.0, cmap="Blues")
    diag = np.where(np.eye(nt, dtype=bool), A, np.nan)
    ax.imshow(diag, vmin=0.0, vmax=1.0, cmap="Greys")
    for i in range(nt):
        for j in range(nt):
            v = A[i, j]
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=9, color="white" if v > 0.6 else "black")
    ax.set_xticks(range(nt))
    ax.set_yticks(range(nt))
    ax.set_xticklabels(names, rotation=60, ha="left", fontsize=9)
    ax.set_yticklabels(names, fontsize=9)
    ax.xaxis.tick_top()
    ax.set_xticks(np.arange(-0.5, nt), minor=True)
    ax.set_yticks(np.arange(-0.5, nt), minor=True)
    ax.grid(which="minor", color="0.6", lw=0.8)
    ax.tick_params(which="minor", length=0)
    fig.text(0.02, 0.97, title or "alpha[i, j]: row i yields to column j", fontsize=8, va="top")
    fig.text(0.02, 0.02, "diagonal: removal (1 = removed)", fontsize=7, color="0.35")
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


# --------------------------------------------------------------------------- scene
def _quat(mat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=float).ravel())
    return q  # w x y z, as viser wants


class _Scene:
    """The plant's geometry in a viser scene, posed from an ``MjData``."""

    def __init__(self, server: Any, model: mujoco.MjModel) -> None:
        self.server = server
        self.model = model
        self.handles: list[tuple[int, Any]] = []
        gt = mujoco.mjtGeom
        for g in range(model.ngeom):
            if model.geom_group[g] >= 3 or model.geom_rgba[g][3] == 0.0:
                continue  # hidden groups (collision-only geometry) and invisible geoms
            kind = int(model.geom_type[g])
            size = model.geom_size[g]
            rgba = model.geom_rgba[g]
            if model.geom_matid[g] >= 0:
                rgba = model.mat_rgba[model.geom_matid[g]]
            color = tuple(int(255 * c) for c in rgba[:3])
            name = f"/robot/geom_{g}"
            h = None
            if kind == gt.mjGEOM_MESH:
                mid = int(model.geom_dataid[g])
                va, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
                fa, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
                verts = np.array(model.mesh_vert[va : va + nv], dtype=np.float32)
                faces = np.array(model.mesh_face[fa : fa + nf], dtype=np.uint32)
                h = server.scene.add_mesh_simple(name, verts, faces, color=color)
            elif kind == gt.mjGEOM_BOX:
                h = server.scene.add_box(name, dimensions=tuple(2.0 * size), color=color)
            elif kind == gt.mjGEOM_SPHERE:
                h = server.scene.add_icosphere(name, radius=float(size[0]), color=color)
            elif kind in (gt.mjGEOM_CAPSULE, gt.mjGEOM_CYLINDER):
                h = server.scene.add_cylinder(name, radius=float(size[0]), height=float(2.0 * size[1]), color=color)
                if kind == gt.mjGEOM_CAPSULE:
                    for k, z in enumerate((-size[1], size[1])):
                        server.scene.add_icosphere(f"{name}/cap{k}", radius=float(size[0]), color=color,
                                                   position=(0.0, 0.0, float(z)))  # fmt: skip
            elif kind == gt.mjGEOM_ELLIPSOID:
                h = server.scene.add_icosphere(name, radius=1.0, color=color)
                h.scale = tuple(float(s) for s in size)
            if h is not None:
                self.handles.append((g, h))
        server.scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1)
        # look at the robot from the front-right, about 1.5 m away
        mujoco.mj_forward(model, data := mujoco.MjData(model))
        lo, hi = data.geom_xpos.min(axis=0), data.geom_xpos.max(axis=0)
        centre = 0.5 * (lo + hi)
        reach = max(float(np.max(hi - lo)), 0.5)
        server.initial_camera.look_at = tuple(centre)
        server.initial_camera.position = tuple(centre + reach * np.array([1.3, -1.3, 0.8]))

    def update(self, data: mujoco.MjData) -> None:
        for g, h in self.handles:
            h.position = np.array(data.geom_xpos[g])
            h.wxyz = _quat(data.geom_xmat[g])


# --------------------------------------------------------------------------- panels
@dataclass
class _History:
    """The last ``seconds`` of the displayed quantities (appended by the simulation thread)."""

    seconds: float
    t: deque = field(default_factory=deque)
    err: deque = field(default_factory=deque)
    tau: deque = field(default_factory=deque)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, t: float, err: np.ndarray, tau: np.ndarray) -> None:
        with self.lock:
            self.t.append(t)
            self.err.append(err)
            self.tau.append(tau)
            while self.t and self.t[0] < t - self.seconds:
                self.t.popleft()
                self.err.popleft()
                self.tau.popleft()

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            return np.array(self.t), np.array(self.err), np.array(self.tau)


class _Panels:
    """The page's 3-D markers, heatmap and plots, for the live and the replay viewer."""

    def __init__(self, server: Any, scenario: Any, joint_names: Sequence[str]) -> None:

        self.server = server
        self.scenario = scenario
        self.names = list(scenario.stack.names)
        self.joint_names = list(joint_names)
        # per task with a place in space: (task index, target handle, current handle); points
        # (position and CoM tasks) as spheres, frames (pose and orientation tasks) as axes
        self.markers: list[tuple[int, Any, Any]] = []
        for k, task in enumerate(scenario.stack.tasks):
            rgb = _TASK_RGB[k % len(_TASK_RGB)]
            kind = _marker_kind(task)
            if kind == "point":
                tgt = server.scene.add_icosphere(f"/targets/{task.name}", radius=0.025, color=rgb, opacity=0.55)
                cur = server.scene.add_icosphere(f"/current/{task.name}", radius=0.012, color=rgb)
            elif kind == "frame":
                tgt = server.scene.add_frame(f"/targets/{task.name}", axes_length=0.12, axes_radius=0.006)
                cur = server.scene.add_frame(f"/current/{task.name}", axes_length=0.08, axes_radius=0.004)
            else:
                continue
            self.markers.append((k, tgt, cur))
        self.status = server.gui.add_markdown("starting...", order=0)
        self.heatmap = server.gui.add_image(
            priority_heatmap(scenario.stack.alpha_at(0.0), self.names), label="priority matrix", format="png", order=1
        )
        self.err_plot = _time_plot(server, "task errors: log10 of |e| [m | rad]", self.names, _TASK_RGB, 1.5, 2)
        self.tau_plot = _time_plot(server, "joint torques [N m]", self.joint_names, _JOINT_RGB, 1.0, 3)
        self._alpha_key: bytes | None = None
        self._drawn_at = 0.0

    def show(
        self,
        t: float,
        alpha: np.ndarray,
        markers: Sequence[tuple[Any, Any]],
        status: str,
        hist: Any,
        *,
        force: bool = False,
    ) -> None:
        """Update every panel: the markers' ``(target, current)`` poses (see :func:`_marker_poses`), the heatmap
        (redrawn only when the matrix changed), the status line and the plots."""
        for (_, tgt, cur), (pose_t, pose_c) in zip(self.markers, markers):
            for h, (p, q) in ((tgt, pose_t), (cur, pose_c)):
                h.position = p
                if q is not None:
                    h.wxyz = q
        key = np.round(alpha, 3).tobytes()
        now = time.perf_counter()
        # redrawn when the matrix changed, at most 5 times a second (drawing it takes ~20 ms
        # of the interpreter the simulation thread also needs)
        if key != self._alpha_key and (force or now - self._drawn_at >= 0.2):
            self._alpha_key = key
            self._drawn_at = now
            self.heatmap.image = priority_heatmap(alpha, self.names)
        self.status.content = status
        ts, err, tau = hist
        if ts.size >= 2:
            step = max(1, ts.size // 600)  # at most ~600 points a series
            self.err_plot.data = (
                ts[::step],
                *[np.log10(np.maximum(err[::step, k], 1e-12)) for k in range(err.shape[1])],
            )
            self.tau_plot.data = (ts[::step], *[tau[::step, j] for j in range(tau.shape[1])])


_JOINT_RGB = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
]


def _time_plot(server: Any, title: str, names: Sequence[str], colours: Sequence[Any], width: float, order: int) -> Any:
    """A uPlot panel of one series per name against time [s] (data set by the caller)."""
    from viser import uplot

    return server.gui.add_uplot(
        data=(np.zeros(1), *[np.zeros(1) for _ in names]),
        series=(
            uplot.Series(label="t [s]"),
            *[uplot.Series(label=n, stroke=_hex(colours[k % len(colours)]), width=width) for k, n in enumerate(names)],
        ),
        scales={"x": uplot.Scale(time=False)},
        title=title,
        aspect=2.0,
        order=order,
    )


def priority_chain(P: Any) -> str:
    """A priority matrix as its chain, ``"ee > {posture, elbow} > x"`` (the strict levels,
    top first; tasks of one level in braces), then its soft entries and removed tasks; a
    hierarchy that is no chain (``ee > elbow`` and ``posture > x`` unrelated) as its strict
    pairs, as :meth:`~gproj_qp.priority.PriorityMatrix.describe` says it."""
    A = np.asarray(P.values)
    names = list(P.names)
    levels = [lv for lv in P.levels() if not all(A[k, k] == 1.0 for k in lv)]
    chain = len(levels) > 1 and all(
        A[lo, hi] == 1.0 for a, upper in enumerate(levels) for lower in levels[a + 1 :] for hi in upper for lo in lower
    )
    if not chain:
        return str(P.describe())
    words = [names[lv[0]] if len(lv) == 1 else "{" + ", ".join(names[k] for k in lv) + "}" for lv in levels]
    rest = [part for part in P.describe().split("; ") if not re.fullmatch(r"[^>;]+ > [^>;]+", part)]
    return "; ".join([" > ".join(words), *rest])


def _priority_line(schedule: Any, t: float) -> str:
    """The priority at ``t`` [s] in words: the transition under way (how far), or the chain."""
    from .transitions import transition_profile

    for tr in schedule.transitions:
        if tr.t1 < t < tr.t2:
            return f"priority: transition to **{tr.label}** ({100 * transition_profile(t, tr.t1, tr.t2):.0f} %)"
    return f"priority: **{priority_chain(schedule.at(t))}**"


def _marker_kind(task: Any) -> str:
    """How a task is drawn: ``"point"`` (position, CoM), ``"frame"`` (pose, orientation), ``""``."""
    kind = type(task).__name__
    if kind in ("PositionTask", "CoMTask"):
        return "point"
    if kind in ("PoseTask", "OrientationTask"):
        return "frame"
    return ""


def _marker_poses(task: Any, state: Any, t: float) -> tuple[tuple[Any, Any], tuple[Any, Any]]:
    """``((target position, target wxyz or None), (current position, current wxyz or None))``
    [m, world] of a drawn task at ``t`` [s]. An orientation task's target is drawn at its
    frame's current position."""
    kind = type(task).__name__
    if kind == "CoMTask":
        return (np.array(task.desired(t)), None), (np.array(state.com()[0]), None)
    p = np.array(state.frame_position(task.frame_id))
    if kind == "PositionTask":
        return (np.array(task.desired(t)), None), (p, None)
    q_cur = _quat(state.frame_rotation(task.frame_id))
    q_tgt = _quat(task.target_rotation)
    p_tgt = np.array(task.target.position(t)) if kind == "PoseTask" else p
    return (p_tgt, q_tgt), (p, q_cur)


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def _serve(viewer: Any) -> None:
    """Start the viewer's server: viser on its host and port, or (a remote host) viser on
    loopback behind a :class:`~gproj_qp.viewer_access.TokenGate` there; sets its
    ``server``, ``gate``, ``port``, ``token`` and ``url``."""
    if not viewer.remote:
        viewer.server = _start_server(viewer.viser, viewer.host, viewer.port)
        viewer.port = int(viewer.server.get_port())
        viewer.url = f"http://{viewer.host}:{viewer.port}"
        return
    from .viewer_access import TokenGate

    viewer.server = _start_server(viewer.viser, "127.0.0.1", 0)
    try:
        viewer.gate = TokenGate(viewer.host, viewer.port, int(viewer.server.get_port()))
    except GprojError as exc:
        viewer.server.stop()
        viewer.server = None
        raise ViewerError(str(exc)) from exc
    viewer.port, viewer.token, viewer.url = viewer.gate.port, viewer.gate.token, viewer.gate.url
    logger.warning(
        "the viewer is served to other machines on %s:%d; only a browser given its token (in %s) can use it",
        viewer.host,
        viewer.port,
        viewer.url,
    )


def _check_host(host: Any, allow_remote: bool) -> bool:
    from .viewer_access import check_host

    try:
        return check_host(host, bool(allow_remote))
    except GprojError as exc:
        raise ViewerError(str(exc)) from exc


def _start_server(viser: Any, host: str, port: int) -> Any:
    if port == 0:
        import socket

        with socket.socket() as s:
            s.bind((host, 0))
            port = int(s.getsockname()[1])
    try:
        return viser.ViserServer(host=host, port=port, verbose=False)
    except OSError as exc:
        raise ViewerError(f"cannot serve the viewer on {host}:{port} ({exc}); pick another --port") from exc


# --------------------------------------------------------------------------- live
class _Request:
    """A priority change asked of the simulation thread; ``wait()`` returns its outcome."""

    def __init__(self, what: str, fn: Callable[[float], Any]) -> None:
        self.what = what
        self.fn = fn
        self.done = threading.Event()
        self.error: Exception | None = None
        self.t_applied: float | None = None

    def wait(self, timeout: float | None = 10.0) -> _Request:
        if not self.done.wait(timeout):
            raise ViewerError(f"the simulation did not apply {self.what!r} within {timeout} s (is it paused?)")
        if self.error is not None:
            raise self.error
        return self


class LiveViewer:
    """A scenario simulated live, shown in a browser, its priorities changeable while it runs.

    Args:
        scenario: a :class:`~gproj_qp.scenario.Scenario`.
        backend: ``"analytical"`` or ``"qp"``; ``options``: the controller's options.
        out: the run folder for the log (default ``runs/<scenario>/view-<backend>[-<formulation>]``,
            laid out as ``gproj-qp run``'s; a folder that holds a run gets a numbered sibling).
        duration: simulated time [s] (default the scenario's); the viewer keeps serving the
            last state when it ends.
        speed: simulated seconds per wall-clock second (1: real time).
        host, port: where to serve (default 127.0.0.1 and a free port). A host that is not a
            loopback address is refused unless ``allow_remote``; then the page needs a token
            (:mod:`gproj_qp.viewer_access`; :attr:`url` holds it, :attr:`token` is it).
        history: seconds of errors and torques shown.
        mujoco_viewer: also open MuJoCo's passive viewer (needs a display).

    :meth:`start` builds the page and starts the simulation thread; :attr:`url` is the
    page's address; :meth:`stop` ends the run (the log is kept) and the server.
    """

    def __init__(
        self,
        scenario: Any,
        backend: str = "analytical",
        *,
        options: dict[str, Any] | None = None,
        out: str | Path | None = None,
        duration: float | None = None,
        speed: float = 1.0,
        host: str = "127.0.0.1",
        port: int = 0,
        history: float = 10.0,
        mujoco_viewer: bool = False,
        frame_rate: float = 20.0,
        allow_remote: bool = False,
    ) -> None:
        from .validation import as_float

        self.remote = _check_host(host, allow_remote)  # before anything is built
        self.gate: Any = None
        self.token: str | None = None
        self.viser = require_viser()
        self.scenario = scenario
        self.controller = scenario.controller(backend, **(options or {}))
        self.sim = scenario.simulation(self.controller)
        self.duration = (
            scenario.duration if duration is None else as_float(duration, "duration [s]", low=0.0, low_open=True)
        )
        self.speed = as_float(speed, "speed", low=1e-3, high=100.0)
        if out is None:  # a name with a separator or '..' would write outside runs/
            check_folder_name(scenario.name, "the scenario name", "runs/")
        from .experiment import run_tag
        from .runlog import unused_run_folder

        requested = (
            Path(out) if out is not None else Path("runs") / scenario.name / f"view-{run_tag(backend, self.controller)}"
        )
        self.out = unused_run_folder(requested)  # never over an earlier run
        if self.out != requested:
            logger.warning("%s holds an earlier run, kept: this run is written to %s", requested, self.out)
        self.backend = backend
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InputError(f"port must be an integer in [0, 65535] (0: a free one), got {port!r}")
        self.host, self.port = host, port
        self.frame_dt = 1.0 / as_float(frame_rate, "frame_rate [Hz]", low=1.0, high=120.0)
        self.history = _History(as_float(history, "history [s]", low=0.5, high=600.0))
        self.mujoco_viewer = bool(mujoco_viewer)
        if self.mujoco_viewer and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise ViewerError(
                "--mujoco-viewer needs a display (DISPLAY is not set); the browser viewer works without one"
            )
        self.server: Any = None
        self.url = ""
        self._requests: queue.Queue[_Request] = queue.Queue()
        self._pause = threading.Event()
        self._steps = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ui_thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {"t": 0.0, "alpha": scenario.stack.alpha_at(0.0), "markers": [], "status": ""}
        self._wall0 = 0.0
        self._sim_t0 = 0.0
        self._took_over = False
        self.result: Any = None
        self.error: BaseException | None = None
        self.messages: deque[str] = deque(maxlen=6)
        self.finished: str | None = None  # the sentence that says the run has ended
        self._last_cycle: tuple[float, Any] | None = None
        self._passive: Any = None
        self._ui_failed = False

    # ------------------------------------------------------------------ life
    def start(self) -> LiveViewer:
        _serve(self)
        self.scene = _Scene(self.server, self.sim.plant)
        self.panels = _Panels(self.server, self.scenario, self.scenario.robot.joint_names[: self.controller.n_act])
        self._controls()
        mujoco.mj_forward(self.sim.plant, self.sim.data)
        self.scene.update(self.sim.data)
        if self.mujoco_viewer:
            from mujoco import viewer as mj_viewer

            self._passive = mj_viewer.launch_passive(self.sim.plant, self.sim.data)
        self._thread = threading.Thread(target=self._run, name="gproj-qp-view-sim", daemon=True)
        self._ui_thread = threading.Thread(target=self._ui, name="gproj-qp-view-ui", daemon=True)
        self._wall0 = time.perf_counter()
        self._thread.start()
        self._ui_thread.start()
        return self

    def stop(self, timeout: float = 30.0) -> None:
        """End the run (the log is written) and the server."""
        self._stop.set()
        self._pause.clear()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._ui_thread is not None:
            self._ui_thread.join(timeout)
        if self._passive is not None:
            self._passive.close()
        if self.gate is not None:
            self.gate.stop()
            self.gate = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the simulation to end (True) or the timeout (False)."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def t(self) -> float:
        """The simulated time of the last computed cycle [s]."""
        with self._lock:
            return float(self._snapshot["t"])

    # ------------------------------------------------------------------ playback
    def pause(self) -> None:
        self._pause.set()

    def resume(self) -> None:
        self._realign()
        self._pause.clear()

    def step(self, cycles: int = 1) -> None:
        """While paused, simulate ``cycles`` more cycles."""
        with self._lock:
            self._steps += int(cycles)

    def set_speed(self, speed: float) -> None:
        from .validation import as_float

        self._realign()
        self.speed = as_float(speed, "speed", low=1e-3, high=100.0)

    def _realign(self) -> None:
        self._wall0 = time.perf_counter()
        self._sim_t0 = self.t

    # ------------------------------------------------------------------ priorities
    def _ask(self, what: str, fn: Callable[[float], Any]) -> _Request:
        req = _Request(what, fn)
        if self._thread is None or not self._thread.is_alive():
            raise ViewerError(f"the simulation is not running: {what!r} cannot be applied")
        self._requests.put(req)
        return req

    def swap(self, a: str, b: str, duration: float) -> _Request:
        """Exchange two tasks' priorities over ``duration`` [s], from the next cycle."""
        st = self.scenario.stack
        return self._ask(f"swap {a}, {b}", lambda t: st.swap(a, b, "now", duration))

    def transition_to(self, priority: str, duration: float, **kw: Any) -> _Request:
        """Move to a new priority (chains, e.g. ``"ee > elbow > posture"``) over ``duration`` [s]."""
        st = self.scenario.stack
        return self._ask(priority, lambda t: st.transition_to(priority, "now", duration, **kw))

    def set_soft(self, i: str, j: str, value: float, duration: float) -> _Request:
        """Move ``alpha[i, j]`` to ``value`` (and ``alpha[j, i]`` to ``1 - value``) over ``duration`` [s]."""
        st = self.scenario.stack
        return self._ask(f"alpha[{i},{j}] = {value:g}", lambda t: st.set_soft(i, j, value, "now", duration))

    def remove(self, name: str, duration: float) -> _Request:
        st = self.scenario.stack
        return self._ask(f"remove {name}", lambda t: st.remove(name, "now", duration))

    def insert(self, name: str, duration: float, *, above: Sequence[str] = (), below: Sequence[str] = ()) -> _Request:
        st = self.scenario.stack
        return self._ask(f"insert {name}", lambda t: st.insert(name, "now", duration, above=above, below=below))

    def _apply_requests(self, t: float) -> None:
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                if not self._took_over:
                    dropped = self.scenario.stack.schedule.drop_after(t)
                    self._took_over = True
                    if dropped:
                        self.messages.append(
                            f"t = {t:.3f} s: live control: the scenario's {dropped} later transition(s) cancelled"
                        )
                req.fn(t)
                req.t_applied = t
                self.messages.append(f"t = {t:.3f} s: {req.what} (from the next cycle)")
            except GprojError as exc:
                req.error = exc
                self.messages.append(f"t = {t:.3f} s: refused: {exc}")
            finally:
                req.done.set()

    # ------------------------------------------------------------------ threads
    def _on_cycle(self, t: float, res: Any) -> None:
        self._apply_requests(t)
        self._last_cycle = (t, res)
        errs = res.task_errors or []
        if errs:
            self.history.add(t, np.array([float(np.sqrt(e @ e)) for e in errs]), np.array(res.tau, dtype=float))
        now = time.perf_counter()
        if now - getattr(self, "_last_snap", 0.0) >= self.frame_dt * 0.5:
            self._last_snap = now
            self._take_snapshot(t, res)
        if self._passive is not None and now - getattr(self, "_last_sync", 0.0) > 1.0 / 60.0:
            self._last_sync = now
            self._passive.sync()
        # pacing: simulated time runs `speed` times the wall clock; pause and single steps
        while not self._stop.is_set():
            if self._pause.is_set():
                with self._lock:
                    if self._steps > 0:
                        self._steps -= 1
                        break
                time.sleep(0.005)
                self._apply_requests(t)
                continue
            ahead = (t - self._sim_t0) / self.speed - (time.perf_counter() - self._wall0)
            if ahead > 0.002:
                time.sleep(min(ahead, 0.02))
                continue
            break
        if self._stop.is_set():
            raise KeyboardInterrupt  # Simulation.run keeps what it wrote

    def _take_snapshot(self, t: float, res: Any) -> None:
        st = self.controller.cycle_state()  # (a compiled cycle leaves controller.state as it was)
        markers = [_marker_poses(self.scenario.stack.tasks[k], st, t) for k, _, _ in self.panels.markers]
        with self._lock:
            self._snapshot = {
                "t": t,
                "alpha": np.array(self.scenario.stack.alpha_at(t)),
                "markers": markers,
                "status": res.status,
                "fallback": bool(res.fallback),
                "qpos": np.array(self.sim.data.qpos),
            }

    def _run(self) -> None:
        import json

        from .experiment import robot_source

        try:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "run.json").write_text(  # what the replay loads (a live run has no metrics.json)
                json.dumps(
                    {
                        "scenario": self.scenario.name,
                        "scenario_file": str(self.scenario.path) if self.scenario.path else None,
                        "robot": robot_source(self.scenario.robot),
                        "backend": self.backend,
                        "viewer": "live",
                    },
                    indent=2,
                )
            )
            self.result = self.sim.run(
                self.duration, out=self.out, keep_log=False, catch_interrupt=True, on_cycle=self._on_cycle
            )
            if self._last_cycle is not None:  # the page shows the last cycle, not a frame before it
                self._take_snapshot(*self._last_cycle)
            self.finished = (
                f"The run finished at t = {self.result.duration:.3f} s of {self.duration:g} s; its log is in "
                f"{self.out} (gproj-qp view --replay {self.out}); the page shows its last state"
            )
            self.messages.append(self.finished)
        except BaseException as exc:
            self.error = exc
            logger.exception("the viewer's simulation failed")
            self.messages.append(f"the simulation failed: {exc}")

    def _ui(self) -> None:
        data = mujoco.MjData(self.sim.plant)
        while not self._stop.is_set():
            t0 = time.perf_counter()
            with self._lock:
                snap = dict(self._snapshot)
            if "qpos" in snap:
                data.qpos[:] = snap["qpos"]
                mujoco.mj_kinematics(self.sim.plant, data)
                try:
                    with self.server.atomic():
                        self.scene.update(data)
                    self._show(snap)
                except Exception as exc:  # a client that went away must not stop the run; said once
                    if not self._ui_failed:
                        self._ui_failed = True
                        logger.warning(
                            "the viewer's page could not be updated (%s); the run goes on", exc, exc_info=True
                        )
                        self.messages.append(f"page update failed: {exc}")
            time.sleep(max(0.0, self.frame_dt - (time.perf_counter() - t0)))

    def _show(self, snap: dict[str, Any]) -> None:
        t = snap["t"]
        state = "paused" if self._pause.is_set() else f"running x{self.speed:g}"
        if self._thread is not None and not self._thread.is_alive():
            state = "**ended**"
        lines = [
            f"**t = {t:.3f} s** ({state}) · {self.controller.describe()} · cycle status `{snap['status']}`"
            + (" **(fallback)**" if snap.get("fallback") else ""),
            _priority_line(self.scenario.stack.schedule, t),
        ]
        lines += [f"- {m}" for m in self.messages]
        self.panels.show(t, snap["alpha"], snap["markers"], "\n\n".join(lines), self.history.arrays())

    # ------------------------------------------------------------------ the page's controls
    def _controls(self) -> None:
        gui = self.server.gui
        names = list(self.scenario.stack.names)
        with gui.add_folder("playback", order=10):
            pause = gui.add_button("pause / resume")
            step = gui.add_button("step 10 ms (paused)")
            speed = gui.add_slider("speed (x real time)", min=0.05, max=4.0, step=0.05, initial_value=self.speed)

            @pause.on_click
            def _(_: Any) -> None:
                self.resume() if self._pause.is_set() else self.pause()

            @step.on_click
            def _(_: Any) -> None:
                self.step(max(1, round(0.01 / self.controller.control_dt)))

            @speed.on_update
            def _(_: Any) -> None:
                self.set_speed(float(speed.value))

        with gui.add_folder("change priorities (eq. 7, from the next cycle)", order=11):
            duration = gui.add_number("duration [s]", initial_value=1.0, min=0.01, max=60.0, step=0.1)
            orders = [" > ".join(p) for p in itertools.permutations(names)]
            order = gui.add_dropdown("new order", options=orders, initial_value=orders[0])
            go = gui.add_button("move to this order")
            a = gui.add_dropdown("task a", options=names, initial_value=names[0])
            b = gui.add_dropdown("task b", options=names, initial_value=names[min(1, len(names) - 1)])
            swap = gui.add_button("swap a and b")
            soft = gui.add_slider("alpha[a, b] (a yields to b)", min=0.0, max=1.0, step=0.05, initial_value=0.5)
            set_soft = gui.add_button("set alpha[a, b] (and alpha[b, a] = 1 - it)")
            remove = gui.add_button("remove a")
            insert = gui.add_button("insert a (on top)")

            def ask(fn: Callable[[], Any]) -> None:
                try:
                    fn()
                except GprojError as exc:
                    self.messages.append(f"refused: {exc}")

            @go.on_click
            def _(_: Any) -> None:
                cur = self.scenario.stack.final_priority
                removed = [n for n in names if cur.is_removed(n)]
                chain = [n for n in str(order.value).split(" > ") if n not in removed]
                ask(lambda: self.transition_to(" > ".join(chain), float(duration.value)))

            @swap.on_click
            def _(_: Any) -> None:
                ask(lambda: self.swap(str(a.value), str(b.value), float(duration.value)))

            @set_soft.on_click
            def _(_: Any) -> None:
                ask(lambda: self.set_soft(str(a.value), str(b.value), float(soft.value), float(duration.value)))

            @remove.on_click
            def _(_: Any) -> None:
                ask(lambda: self.remove(str(a.value), float(duration.value)))

            @insert.on_click
            def _(_: Any) -> None:
                others = [n for n in names if n != a.value and not self.scenario.stack.final_priority.is_removed(n)]
                ask(lambda: self.insert(str(a.value), float(duration.value), above=others))


# --------------------------------------------------------------------------- replay
class ReplayViewer:
    """A recorded run (a run folder with ``log.npz`` and ``metrics.json``) scrubbed in the
    browser with the live viewer's panels: a time slider, play/pause, the robot at the
    logged configuration, the priority matrix, errors and torques around the time shown."""

    def __init__(
        self,
        run_dir: str | Path,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        history: float = 10.0,
        allow_remote: bool = False,
    ) -> None:
        import json

        from .runlog import load_log
        from .scenario import load_scenario

        self.remote = _check_host(host, allow_remote)  # as the live viewer's host
        self.gate: Any = None
        self.token: str | None = None
        self.viser = require_viser()
        run_dir = Path(run_dir)
        described = [run_dir / name for name in ("metrics.json", "run.json") if (run_dir / name).exists()]
        if not described:
            raise ViewerError(
                f"{run_dir} is not a run folder (no metrics.json or run.json; make one with gproj-qp run ... --out DIR "
                "or gproj-qp view SCENARIO --out DIR)"
            )
        meta = json.loads(described[0].read_text())
        self.log = load_log(run_dir)
        if self.log["t"].size == 0:
            raise ViewerError(f"the run in {run_dir} logged no cycle")
        source = meta.get("scenario_file") or meta.get("scenario")
        self.scenario = load_scenario(source, **({"robot": meta["robot"]} if meta.get("robot") else {}))
        self.host, self.port = host, port
        self.history = history
        self.server: Any = None
        self.url = ""

    def start(self) -> ReplayViewer:
        _serve(self)
        robot = self.scenario.robot
        self.model = robot.plant_model()
        self.data = mujoco.MjData(self.model)
        self.scene = _Scene(self.server, self.model)
        log = self.log
        n_act = log["tau_cmd"].shape[1]
        self.panels = _Panels(self.server, self.scenario, robot.joint_names[:n_act])
        t = log["t"]
        self.slider = self.server.gui.add_slider(
            "time [s]", min=float(t[0]), max=float(t[-1]), step=float(max(t[1] - t[0], 1e-3)) if t.size > 1 else 1e-3,
            initial_value=float(t[0]),
        )  # fmt: skip
        play = self.server.gui.add_button("play / pause")
        self._playing = False

        @self.slider.on_update
        def _(_: Any) -> None:
            self.show(float(self.slider.value))

        @play.on_click
        def _(_: Any) -> None:
            self._playing = not self._playing

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()
        self.show(float(t[0]))
        return self

    def _play(self) -> None:
        t = self.log["t"]
        while not self._stop.is_set():
            if self._playing:
                nxt = float(self.slider.value) + 0.05
                self.slider.value = float(t[0]) if nxt > t[-1] else nxt
            time.sleep(0.05)

    def window(self, t_show: float) -> tuple[float, float]:
        """The time span [s] the plots show around ``t_show``: ``history`` seconds (the whole
        run if shorter) holding it, centred on it where the run allows (from the first frame:
        the first seconds, not one point)."""
        t = self.log["t"]
        t0, t1 = float(t[0]), float(t[-1])
        width = min(float(self.history), t1 - t0)
        lo = min(max(t_show - 0.5 * width, t0), t1 - width)
        return lo, lo + width

    def show(self, t_show: float) -> None:
        """Show the logged state at the cycle nearest ``t_show`` [s]."""
        log = self.log
        t = log["t"]
        k = int(np.clip(np.searchsorted(t, t_show), 0, t.size - 1))
        robot = self.scenario.robot
        nv = robot.nv
        qpos, _ = robot.plant_state(log["q"][k], np.zeros(nv))
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        nt = len(self.scenario.stack)
        alpha = np.asarray(log["alpha"][k]).reshape(nt, nt)
        st = robot.state()
        st.update(log["q"][k], np.zeros(robot.nv))  # positions only: the markers
        markers = [_marker_poses(self.scenario.stack.tasks[i], st, float(t[k])) for i, _, _ in self.panels.markers]
        lo, hi = self.window(float(t[k]))
        sel = (t >= lo) & (t <= hi)
        hist = (t[sel], np.asarray(log["err_norm"])[sel].reshape(int(sel.sum()), -1), np.asarray(log["tau_cmd"])[sel])
        status = (
            f"**replay** t = {t[k]:.3f} s (cycle {k} of {t.size}; plots {lo:.2f}-{hi:.2f} s) · "
            + ("fallback" if log["fallback"][k] else "ok")
            + "\n\n"
            + _priority_line(self.scenario.stack.schedule, float(t[k]))
        )
        with self.server.atomic():
            self.scene.update(self.data)
        self.panels.show(float(t[k]), alpha, markers, status, hist, force=True)

    def stop(self) -> None:
        if getattr(self, "_stop", None) is not None:
            self._stop.set()
        if self.gate is not None:
            self.gate.stop()
            self.gate = None
        if self.server is not None:
            self.server.stop()
            self.server = None


def serve_forever(viewer: Any, *, print_fn: Callable[[str], None] = print) -> int:
    """Print the address and serve until Ctrl-C (the CLI's loop)."""
    print_fn(f"viewer on {viewer.url}  (Ctrl-C to stop)")
    if getattr(viewer, "token", None):
        print_fn(
            f"  served to other machines: the page needs its token {viewer.token} (in the URL above); anyone "
            "given it can pause the robot and change its priorities"
        )
    said = False
    try:
        while True:
            finished = getattr(viewer, "finished", None)
            if finished and not said:  # the end of a live run, said where it was started
                said = True
                print_fn(f"  {finished[0].lower()}{finished[1:]} (Ctrl-C to stop the viewer)")
            time.sleep(0.5)
    except KeyboardInterrupt:
        print_fn("stopping the viewer")
    finally:
        viewer.stop()
    return 0
