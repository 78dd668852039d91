"""Declarative scenarios: a TOML file holds the robot, the tasks with their gains and
targets, and a timeline of priority phases.

Schema (units SI, angles in rad; see ``tasks/icra2015_static.toml`` for a full example)::

    [scenario]
    name = "icra2015-static"        # required
    description = "..."
    # base = "icra2015-static"      # inherit a scenario: [scenario], [plant], [qp] keys are
    #                               # overridden, [[tasks]] / [[phases]] replaced if given
    # phase_transition = 0.3        # [s] every phase's transition time (overrides them)
    robot = "lwr4"                  # a shipped robot, erd:<name> (example-robot-data), or an
    #                               # MJCF/URDF path relative to the file
    # package_dirs = ["../ros_ws/src"]  # folders of a URDF's package:// meshes (relative to the file)
    duration = 65.0                 # [s], default: end of the last phase
    control_rate = 1000.0           # [Hz], default: the plant's rate (1 / its step)
    torque_limit_scale = 1.0        # multiplies every torque limit (both backends)
    initial_q = "home"              # "home" or a list [rad]

    [plant]                         # optional plant/model mismatch and sensor noise
    mass_scale = 1.0
    payload_mass = 0.0              # [kg]
    q_noise_std = 0.0               # [rad]
    # dq_noise_std = 0.0            # [rad/s]
    # seed = 0                      # of the noise
    # latency_cycles = 0            # the torque reaches the motors this many cycles late

    [qp]                            # optional QP backend options (QPController keywords)
    formulation = "wrench"

    [[tasks]]
    name = "ee"
    type = "position"               # posture | position | orientation | pose
    frame = "ee"                    # or "@tip" (the end of the longest chain of revolute
    #                               # joints: an arm's flange), "@base" (a floating base's link)
    kp = 300.0                      # torque-level gains (N/m, N s/m; N m/rad, N m s/rad)
    kd = 80.0
    accel_kp = 100.0                # acceleration-level gains (1/s^2, 1/s), 'dynamics'
    accel_kd = 20.0
    # gains = "auto"                # instead of the four: scaled to the robot's inertia at
    # bandwidth = 10.0              # the initial posture, natural frequency [rad/s]
    # damping_ratio = 1.0           # (gproj_qp.gains.auto_gains)
    target = [0.68, 0.05, 0.38]     # or "initial", or a table: constant | lemniscate | minimum_jerk

    # [[contacts]] tables (name, frame, kind = "point" | "surface", points, mu, f_max), or
    # [scenario] contacts = "feet": what touches the floor at home, as gproj-qp check-robot
    # prints it (Robot.floor_contacts), mu 0.7

    [[phases]]                      # the first phase sets the initial priority
    label = "posture > ee > elbow"
    priority = "posture > ee > elbow"
    hold = 5.0                      # [s]

    [[phases]]
    priority = "ee > posture"
    remove = ["elbow"]              # and insert = [...] for removed tasks placed again
    transition = 3.0                # [s], eq. 7
    hold = 12.0
    # start = 20.0                  # optional absolute start of the transition [s]
    # soft = { "ee,elbow" = 0.3 }   # optional soft entries alpha[i, j]

Every error names the file, the entry and what is wrong.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .contacts import Contact
from .errors import GprojError, InputError, ScenarioError, UnknownScenarioError
from .resources import scenarios_dir
from .robot import Robot, available_robots, load_robot
from .simulation import PlantMismatch
from .stack import TaskStack
from .tasks import CoMTask, OrientationTask, PoseTask, PositionTask, PostureTask, Task
from .trajectories import ConstantTarget, Lemniscate, MinimumJerk, Trajectory, Waypoints
from .validation import check_folder_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["PhaseSpec", "Scenario", "available_scenarios", "load_scenario", "scenario_description", "scenario_path"]

_SCENARIO_KEYS = {
    "name",
    "description",
    "robot",
    "duration",
    "control_rate",
    "torque_limit_scale",
    "initial_q",
    "base",
    "phase_transition",
    "contact_transition",
    "package_dirs",
    "contacts",
}
_GAIN_KEYS = {"kp", "kd", "accel_kp", "accel_kd", "gains", "bandwidth", "damping_ratio", "weight", "active"}
_TASK_KEYS = {
    "com": {"name", "type", "target", "axes"} | _GAIN_KEYS,
    "posture": {"name", "type", "target", "joints"} | _GAIN_KEYS,
    "position": {"name", "type", "frame", "target", "axes"} | _GAIN_KEYS,
    "orientation": {"name", "type", "frame", "target"} | _GAIN_KEYS,
    "pose": {"name", "type", "frame", "target", "rotation"} | _GAIN_KEYS,
}
_PHASE_KEYS = {
    "label", "priority", "hold", "transition", "start", "remove", "insert", "soft",
    "release", "engage", "contact_transition",
}  # fmt: skip
_CONTACT_KEYS = {"name", "frame", "kind", "points", "mu", "f_max", "active"}
_PLANT_KEYS = {"mass_scale", "payload_mass", "payload_offset", "q_noise_std", "dq_noise_std", "seed", "latency_cycles"}


@dataclass(frozen=True)
class PhaseSpec:
    """One phase of a timeline: a transition [t1, t2] then a hold [t2, t_end] (s)."""

    label: str
    t1: float
    t2: float
    t_end: float


@dataclass
class Scenario:
    """A loaded scenario: the robot, the stack, and the run settings."""

    name: str
    description: str
    path: Path | None
    robot: Robot
    stack: TaskStack
    duration: float
    control_rate: float = 1000.0
    torque_limit_scale: float = 1.0
    initial_q: np.ndarray | None = None
    mismatch: PlantMismatch = field(default_factory=PlantMismatch)
    qp_options: dict[str, Any] = field(default_factory=dict)
    phases: list[PhaseSpec] = field(default_factory=list)

    def controller(self, backend: str, **options: Any):
        """A controller for this scenario's robot and stack (scenario options, then ``options``)."""
        from .controllers import make_controller

        opts: dict[str, Any] = {"torque_limit_scale": self.torque_limit_scale, "control_dt": 1.0 / self.control_rate}
        if backend == "qp":
            opts.update(self.qp_options)
        opts.update(options)
        return make_controller(backend, self.robot, self.stack, **opts)

    def simulation(self, controller: Any, **options: Any):
        """A :class:`~gproj_qp.simulation.Simulation` of this scenario with ``controller``."""
        from .simulation import Simulation

        opts: dict[str, Any] = {"q0": self.initial_q, "control_rate": self.control_rate, "mismatch": self.mismatch}
        opts.update(options)
        return Simulation(controller, **opts)

    def hold_windows(self) -> list[tuple[str, float, float]]:
        """(label, start, end) [s] of every phase's hold."""
        return [(p.label, p.t2, p.t_end) for p in self.phases]


def available_scenarios() -> dict[str, Path]:
    """Shipped scenarios by name (``tasks/icra2015_static.toml`` is ``icra2015-static``)."""
    root = scenarios_dir()
    return {p.stem.replace("_", "-"): p for p in sorted(root.glob("*.toml"))}


def scenario_description(path: Path) -> str:
    """The ``[scenario] description`` of a scenario file ('' if none or unreadable)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return ""
    sc = data.get("scenario", {})
    return str(sc.get("description", "")) if isinstance(sc, dict) else ""


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a shipped scenario name, or the given path."""
    p = Path(name_or_path)
    if p.suffix == ".toml":
        if not p.is_file():
            raise ScenarioError(f"scenario file {p} does not exist")
        return p.resolve()
    shipped = available_scenarios()
    key = str(name_or_path).replace("_", "-")
    if key not in shipped:
        raise UnknownScenarioError(str(name_or_path), shipped)
    return shipped[key]


def load_scenario(name_or_path: str | Path, *, package_dirs: Any = (), **overrides: Any) -> Scenario:
    """Load a shipped scenario by name or a TOML file by path.

    ``overrides`` replace keys of the ``[scenario]`` table (e.g. ``duration=5.0``,
    ``torque_limit_scale=0.3``, ``robot="erd:ur10"``); ``package_dirs``: folders where a
    URDF robot's ``package://`` meshes are found (:mod:`gproj_qp.urdf_import`).
    """
    path = scenario_path(name_or_path)
    data = _read_with_base(path, set())
    return scenario_from_dict(data, path=path, package_dirs=package_dirs, **overrides)


def _read_with_base(path: Path, seen: set[Path]) -> dict[str, Any]:
    """The file's tables, on top of its ``[scenario] base`` (a shipped name or a path)."""
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", path=path) from exc
    sc = data.get("scenario", {})
    base = sc.get("base") if isinstance(sc, dict) else None
    if base is None:
        return data
    if not isinstance(base, str):
        raise ScenarioError(
            f"base must be a scenario name or a file path, got {base!r}", path=path, entry="scenario.base"
        )
    try:
        base_path = (path.parent / base).resolve() if base.endswith(".toml") else scenario_path(base)
        if not base_path.is_file():
            raise ScenarioError(f"base scenario file {base_path} does not exist", path=path, entry="scenario.base")
    except UnknownScenarioError as exc:
        raise ScenarioError(str(exc), path=path, entry="scenario.base") from exc
    if base_path in seen or base_path == path.resolve():
        raise ScenarioError(f"base scenarios form a cycle through {base_path}", path=path, entry="scenario.base")
    merged = _read_with_base(base_path, seen | {path.resolve()})
    for key, value in data.items():
        if key == "scenario":
            table = dict(merged.get("scenario", {}))
            table.update({k: v for k, v in value.items() if k != "base"})
            merged["scenario"] = table
        elif key in ("plant", "qp") and isinstance(value, dict):
            table = dict(merged.get(key, {}))
            table.update(value)
            merged[key] = table
        else:  # tasks and phases: replaced whole
            merged[key] = value
    return merged


# --------------------------------------------------------------------------- parsing
class _Ctx:
    def __init__(self, path: Path | None) -> None:
        self.path = path

    def fail(self, entry: str, message: str) -> ScenarioError:
        return ScenarioError(message, path=self.path, entry=entry)

    def table(self, data: Mapping[str, Any], key: str, entry: str, *, required: bool = True) -> dict[str, Any]:
        if key not in data:
            if required:
                raise self.fail(entry, f"missing table [{key}]")
            return {}
        v = data[key]
        if not isinstance(v, dict):
            raise self.fail(entry, f"[{key}] must be a table, got {type(v).__name__}")
        return v

    def entry_table(self, value: Any, entry: str, what: str, allowed: set[str] | None = None) -> dict[str, Any]:
        """One table of a ``[[...]]`` list: a table, with only the ``allowed`` keys."""
        if not isinstance(value, dict):
            raise self.fail(entry, f"a {what} is a table, got {value!r}")
        if allowed is not None:
            self.check_keys(value, allowed, entry)
        return value

    def check_keys(self, d: Mapping[str, Any], allowed: set[str], entry: str) -> None:
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise self.fail(entry, f"unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")

    def number(
        self,
        d: Mapping[str, Any],
        key: str,
        entry: str,
        *,
        default: Any = None,
        low: float | None = None,
        positive: bool = False,
    ) -> float:
        if key not in d:
            if default is None:
                raise self.fail(entry, f"missing key {key!r}")
            return float(default)
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(f"{entry}.{key}", f"must be a number, got {v!r} ({type(v).__name__})")
        x = float(v)
        if not math.isfinite(x):
            raise self.fail(f"{entry}.{key}", f"must be finite, got {x}")
        if positive and x <= 0.0:
            raise self.fail(f"{entry}.{key}", f"must be > 0, got {x}")
        if low is not None and x < low:
            raise self.fail(f"{entry}.{key}", f"must be >= {low}, got {x}")
        return x

    def whole(self, d: Mapping[str, Any], key: str, entry: str, *, default: int = 0) -> int:
        """A whole number >= 0 (a count or a seed)."""
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise self.fail(f"{entry}.{key}", f"must be a whole number >= 0, got {v!r}")
        return int(v)

    def string(self, d: Mapping[str, Any], key: str, entry: str, *, default: str | None = None) -> str:
        if key not in d:
            if default is None:
                raise self.fail(entry, f"missing key {key!r}")
            return default
        v = d[key]
        if not isinstance(v, str) or not v:
            raise self.fail(f"{entry}.{key}", f"must be a non-empty string, got {v!r}")
        return v

    def vector(self, v: Any, size: int | None, entry: str) -> np.ndarray:
        if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise self.fail(entry, f"must be a list of numbers, got {v!r}")
        arr = np.array(v, dtype=float)
        if size is not None and arr.shape != (size,):
            raise self.fail(entry, f"must hold {size} numbers, got {arr.shape[0]}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(entry, "must be finite")
        return arr

    def names(self, d: Mapping[str, Any], key: str, entry: str) -> list[str]:
        v = d.get(key, [])
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise self.fail(f"{entry}.{key}", f"must be a list of names, got {v!r}")
        return v


def _trajectory(ctx: _Ctx, spec: Any, dim: int, entry: str, initial: np.ndarray) -> Trajectory:
    if isinstance(spec, str):
        if spec in ("initial", "home"):
            return ConstantTarget(initial)
        raise ctx.fail(entry, f"unknown target {spec!r}; use 'initial', a list of {dim} numbers or a table")
    if isinstance(spec, list):
        return ConstantTarget(ctx.vector(spec, dim, entry))
    if not isinstance(spec, dict):
        raise ctx.fail(entry, f"a target is 'initial', a list or a table, got {spec!r}")
    kind = ctx.string(spec, "type", entry)
    try:
        if kind == "constant":
            ctx.check_keys(spec, {"type", "position"}, entry)
            return ConstantTarget(ctx.vector(spec.get("position"), dim, f"{entry}.position"))
        if kind == "lemniscate":
            ctx.check_keys(spec, {"type", "center", "size", "period", "axes", "phase", "t0"}, entry)
            if dim != 3:
                raise ctx.fail(entry, "a lemniscate is a 3-D target (position tasks)")
            center = (
                initial
                if spec.get("center", "initial") == "initial"
                else ctx.vector(spec["center"], 3, f"{entry}.center")
            )
            kw: dict[str, Any] = {}
            if "axes" in spec:
                kw["axes"] = spec["axes"]
            return Lemniscate(
                center,
                ctx.number(spec, "size", entry, positive=True),
                ctx.number(spec, "period", entry, default=2.0 * math.pi, positive=True),
                phase=ctx.number(spec, "phase", entry, default=0.0),
                t0=ctx.number(spec, "t0", entry, default=0.0),
                **kw,
            )
        if kind == "minimum_jerk":
            ctx.check_keys(spec, {"type", "start", "goal", "t0", "duration"}, entry)
            start = (
                initial
                if spec.get("start", "initial") == "initial"
                else ctx.vector(spec["start"], dim, f"{entry}.start")
            )
            return MinimumJerk(
                start,
                ctx.vector(spec.get("goal"), dim, f"{entry}.goal"),
                ctx.number(spec, "t0", entry, default=0.0),
                ctx.number(spec, "duration", entry, positive=True),
            )
        if kind == "waypoints":
            ctx.check_keys(spec, {"type", "start", "moves"}, entry)
            start = (
                initial
                if spec.get("start", "initial") == "initial"
                else ctx.vector(spec["start"], dim, f"{entry}.start")
            )
            moves_spec = spec.get("moves")
            if not isinstance(moves_spec, list) or not moves_spec:
                raise ctx.fail(f"{entry}.moves", "a list of moves {at, duration, to | by}")
            moves = []
            point = np.array(start, dtype=float)
            for k, mv in enumerate(moves_spec):
                e = f"{entry}.moves[{k}]"
                if not isinstance(mv, dict):
                    raise ctx.fail(e, f"a move is a table {{at, duration, to | by}}, got {mv!r}")
                ctx.check_keys(mv, {"at", "duration", "to", "by"}, e)
                if ("to" in mv) == ("by" in mv):
                    raise ctx.fail(e, "give 'to' (a point) or 'by' (an offset from the previous point), one of them")
                if "to" in mv:
                    goal = ctx.vector(mv["to"], dim, f"{e}.to")
                else:
                    goal = point + ctx.vector(mv["by"], dim, f"{e}.by")
                moves.append((ctx.number(mv, "at", e, low=0.0), ctx.number(mv, "duration", e, positive=True), goal))
                point = goal
            return Waypoints(start, moves)
    except GprojError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ctx.fail(entry, str(exc)) from exc
    raise ctx.fail(
        f"{entry}.type",
        f"unknown target type {kind!r}; valid: 'constant', 'lemniscate', 'minimum_jerk', 'waypoints'",
    )


def _rotation(ctx: _Ctx, spec: Any, entry: str, initial: np.ndarray) -> np.ndarray:
    if spec == "initial" or spec is None:
        return initial
    if isinstance(spec, list) and len(spec) == 3 and all(isinstance(r, list) for r in spec):
        return np.array(spec, dtype=float)
    if isinstance(spec, dict):
        if "quaternion" in spec:
            return np.array(ctx.vector(spec["quaternion"], 4, f"{entry}.quaternion"))
        if "rpy" in spec:
            import pinocchio as pin

            r, p, y = ctx.vector(spec["rpy"], 3, f"{entry}.rpy")
            return pin.rpy.rpyToMatrix(r, p, y)
    raise ctx.fail(
        entry, "a rotation is 'initial', a 3 x 3 matrix, {quaternion = [w, x, y, z]} or {rpy = [r, p, y]} (rad)"
    )


def _task(ctx: _Ctx, spec: Any, k: int, robot: Robot, q_init: np.ndarray) -> tuple[Task, bool]:
    entry = f"tasks[{k}]"
    spec = ctx.entry_table(spec, entry, "task")
    name = ctx.string(spec, "name", entry)
    entry = f"tasks[{k}] ({name})"
    kind = ctx.string(spec, "type", entry)
    if kind not in _TASK_KEYS:
        raise ctx.fail(f"{entry}.type", f"unknown task type {kind!r}; valid types are {sorted(_TASK_KEYS)}")
    ctx.check_keys(spec, _TASK_KEYS[kind], entry)
    gains: dict[str, Any] = {}
    auto = spec.get("gains")
    if auto is not None:
        if auto != "auto":
            raise ctx.fail(f"{entry}.gains", f'must be "auto" (gains scaled to the robot), got {auto!r}')
        given = sorted({"kp", "kd", "accel_kp", "accel_kd"} & set(spec))
        if given:
            raise ctx.fail(entry, f'gains = "auto" computes kp, kd, accel_kp and accel_kd: remove {given}')
    else:
        for key in ("kp", "kd"):
            if key not in spec:
                raise ctx.fail(entry, f'missing key {key!r} (torque-level gain), or gains = "auto"')
            gains[key] = spec[key]
        for key in ("bandwidth", "damping_ratio"):
            if key in spec:
                raise ctx.fail(f"{entry}.{key}", 'is only read with gains = "auto"')
    for key in ("accel_kp", "accel_kd", "weight"):
        if key in spec:
            gains[key] = spec[key]
    auto_opts: dict[str, Any] = {
        "bandwidth": ctx.number(spec, "bandwidth", entry, positive=True) if "bandwidth" in spec else None,
        "damping_ratio": ctx.number(spec, "damping_ratio", entry, default=1.0, positive=True),
    }
    if auto is not None:
        gains.update(gains="auto", **auto_opts)
    active = spec.get("active", True)
    if not isinstance(active, bool):
        raise ctx.fail(f"{entry}.active", f"must be true or false, got {active!r}")
    state = robot.state(q_init)
    try:
        if kind == "com":
            c0 = state.com()[0].copy()
            target = _trajectory(ctx, spec.get("target", "initial"), 3, f"{entry}.target", c0)
            task: Task = CoMTask(name, robot, target, axes=spec.get("axes", "xyz"), **gains)
        elif kind == "posture":
            joints = spec.get("joints")
            idx = [robot.joint_index(j) for j in joints] if joints else list(range(robot.n_joints))
            qi = robot.joint_q_index[idx]
            target = _trajectory(ctx, spec.get("target", "initial"), len(idx), f"{entry}.target", q_init[qi])
            task = PostureTask(name, robot, target, joints=joints, **gains)
        elif kind == "position":
            frame = _frame(ctx, spec, entry, robot)
            p0 = state.frame_position(robot.frame_id(frame)).copy()
            target = _trajectory(ctx, spec.get("target", "initial"), 3, f"{entry}.target", p0)
            task = PositionTask(name, robot, frame, target, axes=spec.get("axes", "xyz"), **gains)
        elif kind == "orientation":
            frame = _frame(ctx, spec, entry, robot)
            R0 = state.frame_rotation(robot.frame_id(frame)).copy()
            task = OrientationTask(
                name, robot, frame, _rotation(ctx, spec.get("target"), f"{entry}.target", R0), **gains
            )
        else:
            frame = _frame(ctx, spec, entry, robot)
            p0, R0 = (a.copy() for a in state.frame_pose(robot.frame_id(frame)))
            target = _trajectory(ctx, spec.get("target", "initial"), 3, f"{entry}.target", p0)
            task = PoseTask(
                name, robot, frame, target, _rotation(ctx, spec.get("rotation"), f"{entry}.rotation", R0), **gains
            )
        if auto is not None and not np.array_equal(q_init, robot.q0):
            task.set_auto_gains(robot, q=q_init, **auto_opts)  # scaled where the run starts
    except ScenarioError:
        raise
    except GprojError as exc:
        raise ctx.fail(entry, str(exc)) from exc
    return task, active


#: the frames a scenario names without knowing the robot (a scenario run with --robot)
FRAME_ALIASES = ("@tip", "@base")


def tip_frame(robot: Robot) -> str:
    """The frame at the end of the robot's longest chain of revolute joints (an arm's flange,
    past its last link's fixed joints; a gripper's prismatic fingers are not counted)."""
    m = robot.model
    depth = [0] * m.njoints
    best = 0
    for j in range(1, m.njoints):
        revolute = m.joints[j].shortname().startswith("JointModelR")
        depth[j] = depth[m.parents[j]] + (1 if revolute else 0)
        if revolute and depth[j] > depth[best]:
            best = j
    if best == 0:
        raise ScenarioError(f"{robot.name} has no revolute joint: '@tip' names no frame")
    # the last body frame on that joint: the end of its links' fixed chain (Pinocchio's order)
    names = [f.name for f in m.frames if f.type == pin.FrameType.BODY and int(f.parentJoint) == best]
    return names[-1]


def base_frame(robot: Robot) -> str:
    """A floating base's link (the body frame of the free joint)."""
    if not robot.floating:
        raise ScenarioError(f"{robot.name} has a fixed base: '@base' names a floating base's link")
    m = robot.model
    return next(f.name for f in m.frames if f.type == pin.FrameType.BODY and int(f.parentJoint) == 1)


def _frame(ctx: _Ctx, spec: Any, entry: str, robot: Robot) -> str:
    """A task's frame: a name of the robot's, or one of :data:`FRAME_ALIASES`."""
    name = ctx.string(spec, "frame", entry)
    if name not in FRAME_ALIASES:
        return name
    try:
        return tip_frame(robot) if name == "@tip" else base_frame(robot)
    except ScenarioError as exc:
        raise ctx.fail(f"{entry}.frame", str(exc)) from exc


def _feet(ctx: _Ctx, robot: Robot) -> list[dict[str, Any]]:
    """``contacts = "feet"``: the contacts of :meth:`Robot.floor_contacts` at home."""
    if not robot.floating:
        raise ctx.fail("contacts", f'"feet": {robot.name} has a fixed base, nothing stands on the floor')
    feet = robot.floor_contacts()
    if not feet:
        raise ctx.fail("contacts", f'"feet": no collision geometry of {robot.name} touches the floor at home')
    return [dict(c, mu=0.7) for c in feet]


def _soft(ctx: _Ctx, spec: Any, entry: str) -> dict[tuple[str, str], float]:
    if spec is None:
        return {}
    if not isinstance(spec, dict):
        raise ctx.fail(entry, f"soft must be a table {{'i,j' = value}}, got {spec!r}")
    out = {}
    for key, _v in spec.items():
        parts = [p.strip() for p in key.split(",")]
        if len(parts) != 2:
            raise ctx.fail(entry, f"soft key {key!r} must be 'i,j' (alpha[i, j])")
        x = ctx.number(spec, key, entry)
        if not 0.0 <= x <= 1.0:
            raise ctx.fail(f"{entry}.{key}", f"alpha must lie in [0, 1], got {x}")
        out[(parts[0], parts[1])] = x
    return out


def _robot(ctx: _Ctx, sc: Mapping[str, Any], path: Path | None, package_dirs: Any) -> Robot:
    """The scenario's robot: a shipped name, ``erd:<name>``, or a file relative to the
    scenario file; ``package_dirs`` (the caller's, then ``[scenario] package_dirs``,
    relative to the file) for a URDF's ``package://`` meshes."""
    robot_name = ctx.string(sc, "robot", "scenario", default="lwr4")
    given = [package_dirs] if isinstance(package_dirs, (str, Path)) else list(package_dirs)
    own = sc.get("package_dirs", [])
    own = [own] if isinstance(own, str) else own
    if not isinstance(own, list) or not all(isinstance(d, str) and d for d in own):
        raise ctx.fail("scenario.package_dirs", f"must be a list of folders (relative to the file), got {own!r}")
    here = path.parent if path is not None else Path.cwd()
    dirs = [*given, *((here / Path(d).expanduser()).resolve() for d in own)]
    name = robot_name
    if path is not None and not robot_name.startswith("erd:") and robot_name not in available_robots():
        candidate = path.parent / Path(robot_name).expanduser()
        if Path(robot_name).suffix or candidate.exists():  # a file (or folder) beside the scenario
            name = str(candidate.resolve())
    try:
        return load_robot(name, package_dirs=dirs)
    except GprojError as exc:
        raise ctx.fail("scenario.robot", str(exc)) from exc


def scenario_from_dict(
    data: Mapping[str, Any], *, path: Path | None = None, package_dirs: Any = (), **overrides: Any
) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML (``path`` only for messages and relative
    files; ``package_dirs``: folders of a URDF robot's ``package://`` meshes)."""
    ctx = _Ctx(path)
    if not isinstance(data, Mapping):
        raise ctx.fail("", "a scenario is a TOML document with tables")
    top_allowed = {"scenario", "tasks", "contacts", "phases", "plant", "qp"}
    unknown = sorted(set(data) - top_allowed)
    if unknown:
        raise ctx.fail("", f"unknown table(s) {unknown}; allowed are {sorted(top_allowed)}")
    sc = dict(ctx.table(data, "scenario", "scenario"))
    for key, v in overrides.items():
        if key not in _SCENARIO_KEYS:
            raise ScenarioError(f"cannot override {key!r}; allowed are {sorted(_SCENARIO_KEYS)}", path=path)
        if v is not None:
            sc[key] = v
    ctx.check_keys(sc, _SCENARIO_KEYS, "scenario")
    name = ctx.string(sc, "name", "scenario")
    try:  # the default run folder is runs/<name>-<backend>
        check_folder_name(name, "the scenario name", "runs/")
    except InputError as exc:
        raise ctx.fail("scenario.name", str(exc)) from exc
    robot = _robot(ctx, sc, path, package_dirs)
    init = sc.get("initial_q", "home")
    q_init = robot.q0.copy() if init == "home" else ctx.vector(init, robot.nq, "scenario.initial_q")
    rate = ctx.number(sc, "control_rate", "scenario", default=1.0 / robot.dt, positive=True)
    if "base" in sc:
        raise ctx.fail("scenario.base", "'base' is only read from files (load_scenario)")
    phase_T = ctx.number(sc, "phase_transition", "scenario", default=0.0, low=0.0) if "phase_transition" in sc else None
    scale = ctx.number(sc, "torque_limit_scale", "scenario", default=1.0, positive=True)

    tasks_spec = data.get("tasks")
    if not isinstance(tasks_spec, list) or not tasks_spec:
        raise ctx.fail("tasks", "missing [[tasks]]: a scenario needs at least one task")
    stack = TaskStack()
    for k, spec in enumerate(tasks_spec):
        task, active = _task(ctx, spec, k, robot, q_init)
        try:
            stack.add(task, active=active)
        except GprojError as exc:
            raise ctx.fail(f"tasks[{k}]", str(exc)) from exc

    contacts_spec = data.get("contacts", [])
    if "contacts" in sc:  # [scenario] contacts = "feet"
        if sc["contacts"] != "feet":
            raise ctx.fail("scenario.contacts", f'must be "feet" (or give [[contacts]] tables), got {sc["contacts"]!r}')
        if contacts_spec:
            raise ctx.fail("scenario.contacts", '"feet" or [[contacts]] tables, not both')
        contacts_spec = "feet"
    if contacts_spec == "feet":
        contacts_spec = _feet(ctx, robot)
    if not isinstance(contacts_spec, list):
        raise ctx.fail("contacts", f'[[contacts]] is a list of tables, or contacts = "feet"; got {contacts_spec!r}')
    for k, cs in enumerate(contacts_spec):
        entry = f"contacts[{k}]"
        cs = ctx.entry_table(cs, entry, "contact", _CONTACT_KEYS)
        cname = ctx.string(cs, "name", entry)
        entry = f"contacts[{k}] ({cname})"
        active = cs.get("active", True)
        if not isinstance(active, bool):
            raise ctx.fail(f"{entry}.active", f"must be true or false, got {active!r}")
        try:
            contact = Contact(
                cname, robot, ctx.string(cs, "frame", entry), kind=cs.get("kind", "surface"), points=cs.get("points"),
                mu=ctx.number(cs, "mu", entry, default=0.7, positive=True),
                f_max=ctx.number(cs, "f_max", entry, positive=True) if "f_max" in cs else None,
            )  # fmt: skip
            stack.add_contact(contact, active=active)
        except ScenarioError:
            raise
        except GprojError as exc:
            raise ctx.fail(entry, str(exc)) from exc
    contact_T = ctx.number(sc, "contact_transition", "scenario", low=0.0) if "contact_transition" in sc else None
    phases_spec = data.get("phases")
    if not isinstance(phases_spec, list) or not phases_spec:
        raise ctx.fail("phases", "missing [[phases]]: the first phase gives the initial priority")
    phases: list[PhaseSpec] = []
    t = 0.0
    for k, ph in enumerate(phases_spec):
        entry = f"phases[{k}]"
        ph = ctx.entry_table(ph, entry, "phase", _PHASE_KEYS)
        prio = ctx.string(ph, "priority", entry)
        label = ph.get("label", prio)
        entry = f"phases[{k}] ({label})"
        hold = ctx.number(ph, "hold", entry, low=0.0)
        remove = ctx.names(ph, "remove", entry)
        insert = ctx.names(ph, "insert", entry)
        release = ctx.names(ph, "release", entry)
        engage = ctx.names(ph, "engage", entry)
        soft = _soft(ctx, ph.get("soft"), f"{entry}.soft")
        try:
            if k == 0:
                if "transition" in ph or remove or insert or release or engage:
                    raise ctx.fail(
                        entry,
                        "the first phase sets the initial priority: no transition, remove, insert, release or engage",
                    )
                initial = stack.build_matrix(prio, removed=stack.inactive_names, soft=soft)
                stack.set_priority(initial, label=label)
                t1 = t2 = 0.0
            else:
                T = phase_T if phase_T else ctx.number(ph, "transition", entry, positive=True)
                t1 = ctx.number(ph, "start", entry, default=t, low=0.0)
                if t1 < t - 1e-12:
                    raise ctx.fail(
                        f"{entry}.start",
                        f"starts at {t1} s, before the previous phase ends ({t} s): time cannot go back",
                    )
                t2 = t1 + T
                stack.transition_to(prio, t1, T, remove=remove, insert=insert, soft=soft or None, label=label)
                Tc = contact_T
                if Tc is None:
                    Tc = ctx.number(ph, "contact_transition", entry, default=T, low=0.0)
                for cname in release:
                    stack.release(cname, t1, Tc, label=f"{label}: {cname} released")
                for cname in engage:
                    stack.engage(cname, t1, Tc, label=f"{label}: {cname} engaged")
        except ScenarioError:
            raise
        except GprojError as exc:
            raise ctx.fail(entry, str(exc)) from exc
        t = t2 + hold
        phases.append(PhaseSpec(label, t1, t2, t))
    duration = ctx.number(sc, "duration", "scenario", default=t, positive=True)

    plant = ctx.table(data, "plant", "plant", required=False)
    ctx.check_keys(plant, _PLANT_KEYS, "plant")
    try:
        mismatch = PlantMismatch(
            mass_scale=ctx.number(plant, "mass_scale", "plant", default=1.0, positive=True),
            payload_mass=ctx.number(plant, "payload_mass", "plant", default=0.0, low=0.0),
            payload_offset=tuple(ctx.vector(plant.get("payload_offset", [0.0, 0.0, 0.05]), 3, "plant.payload_offset")),
            q_noise_std=ctx.number(plant, "q_noise_std", "plant", default=0.0, low=0.0),
            dq_noise_std=ctx.number(plant, "dq_noise_std", "plant", default=0.0, low=0.0),
            seed=ctx.whole(plant, "seed", "plant"),
            latency_cycles=ctx.whole(plant, "latency_cycles", "plant"),
        )
    except GprojError as exc:
        raise ctx.fail("plant", str(exc)) from exc
    qp = dict(ctx.table(data, "qp", "qp", required=False))
    return Scenario(
        name=name,
        description=str(sc.get("description", "")),
        path=path,
        robot=robot,
        stack=stack,
        duration=duration,
        control_rate=rate,
        torque_limit_scale=scale,
        initial_q=q_init,
        mismatch=mismatch,
        qp_options=qp,
        phases=phases,
    )
