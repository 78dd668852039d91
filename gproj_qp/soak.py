"""Long runs: random priority swaps, insertions, removals and targets, with invariants
checked at every cycle.

``gproj-qp soak --minutes 10 --backend qp`` simulates the LWR with the paper's three
tasks for that long. Every few seconds a random event happens: a swap of two tasks, the
removal of an active task (one or two stay active), the insertion of a removed one at a
random place, or a soft priority; the end-effector and elbow targets move to new
reachable points (forward kinematics of one random configuration for both, so that they
can be reached together inside the joint ranges) with minimum-jerk moves.
Every cycle checks: a finite torque, the QP within its torque limits, the joints inside
their ranges. Per simulated minute: the median and the 99th percentile of the cycle
time (the tail shows a cost that grows only in some cycles, e.g. during transitions)
and the process's memory.
"""

from __future__ import annotations

import math
import resource
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .controllers import make_controller
from .errors import GprojError
from .priority import PriorityMatrix
from .robot import Robot, load_robot
from .simulation import Simulation
from .stack import TaskStack
from .tasks import PositionTask, PostureTask
from .trajectories import Trajectory

__all__ = ["RandomMoves", "SoakReport", "random_stack", "soak"]


class RandomMoves(Trajectory):
    """Piecewise minimum-jerk moves between given points, each over ``[t_k, t_k + T]``."""

    def __init__(self, points: np.ndarray, times: np.ndarray, move_time: float) -> None:
        self.points = np.asarray(points, dtype=float)
        self.times = np.asarray(times, dtype=float)
        self.T = float(move_time)
        self.dim = self.points.shape[1]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        if k < 0:
            z = np.zeros(self.dim)
            return self.points[0], z, z
        p0 = self.points[k]
        p1 = self.points[min(k + 1, len(self.points) - 1)]
        tau = min(max((t - self.times[k]) / self.T, 0.0), 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.T if 0 < tau < 1 else 0.0
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / self.T**2 if 0 < tau < 1 else 0.0
        d = p1 - p0
        return p0 + s * d, ds * d, dds * d


def _reachable(
    robot: Robot, frames: list[str], rng: np.random.Generator, count: int, spread: float = 0.5
) -> list[np.ndarray]:
    """Points of several frames at the same random configurations (inside 80 % of the
    ranges): targets that are reachable together, inside the joint ranges."""
    st = robot.state()
    pts: list[list[np.ndarray]] = [[] for _ in frames]
    lo, hi = robot.q_min * 0.8, robot.q_max * 0.8
    for _ in range(count):
        q = np.clip(robot.q0 + rng.uniform(-spread, spread, robot.nv), lo, hi)
        st.update(q, np.zeros(robot.nv))
        for k, f in enumerate(frames):
            pts[k].append(st.frame_position(robot.frame_id(f)).copy())
    return [np.array(p) for p in pts]


def random_stack(
    robot: Robot, duration: float, seed: int = 0, event_every: tuple[float, float] = (3.0, 6.0)
) -> tuple[TaskStack, list[str]]:
    """The paper's three tasks with a random schedule of priority events and targets.

    Returns the stack and the events that were drawn but refused (with the reason)."""
    rng = np.random.default_rng(seed)
    n_moves = int(duration / 5.0) + 2
    move_times = np.arange(n_moves) * 5.0 + 1.0
    ee_pts, elbow_pts = _reachable(robot, ["ee", "elbow"], rng, n_moves + 1)
    ee = RandomMoves(ee_pts, move_times, 2.0)
    elbow = RandomMoves(elbow_pts, move_times, 2.0)
    tasks = [
        PostureTask("posture", robot, kp=5.0, kd=0.01, accel_kp=9.0, accel_kd=6.0),
        PositionTask("ee", robot, "ee", ee, kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0),
        PositionTask("elbow", robot, "elbow", elbow, kp=300.0, kd=80.0, accel_kp=100.0, accel_kd=20.0),
    ]
    stack = TaskStack(tasks, priority="ee > elbow > posture")
    names = list(stack.names)
    skipped: list[str] = []
    t = 2.0
    while t < duration - 2.0:
        T = float(rng.uniform(0.3, 3.0))
        cur: PriorityMatrix = stack.final_priority
        active = [n for n in names if not cur.is_removed(n)]
        removed = [n for n in names if cur.is_removed(n)]
        kind = rng.choice(["reorder", "reorder", "swap", "remove", "insert", "soft"])
        try:
            if kind == "remove" and len(active) > 1:
                stack.remove(str(rng.choice(active)), t, T)
            elif kind == "insert" and removed:
                name = str(rng.choice(removed))
                others = [n for n in active]
                rng.shuffle(others)
                k = int(rng.integers(0, len(others) + 1))
                stack.insert(name, t, T, above=others[k:], below=others[:k])
            elif kind == "soft" and len(active) >= 2:
                a, b = rng.choice(active, size=2, replace=False)
                stack.set_soft(str(a), str(b), float(rng.uniform(0.0, 1.0)), t, T)
            elif kind == "swap" and len(active) >= 2:
                # a pairwise swap is a valid hierarchy for adjacent levels only: pick two
                # tasks next to each other in the current order (by hierarchy rank)
                from .projector import hierarchy_rank

                rank = hierarchy_rank(cur.values)
                ordered = sorted(active, key=lambda n: -rank[names.index(n)])
                k = int(rng.integers(0, len(ordered) - 1))
                stack.swap(ordered[k], ordered[k + 1], t, T)
            elif len(active) >= 2:  # reorder: a random strict ladder of the active tasks
                order = [str(x) for x in rng.permutation(active)]
                stack.transition_to(" > ".join(order), t, T)
        except GprojError as exc:  # an event that would make the matrix invalid is skipped
            skipped.append(f"t = {t:.1f} s, {kind}: {exc}")
        t += T + float(rng.uniform(*event_every))
    return stack, skipped


@dataclass
class SoakReport:
    backend: str
    simulated_s: float
    cycles: int
    wall_s: float
    non_finite_torques: int
    fallback_cycles: int
    max_torque_ratio: float
    max_joint_excursion: float  #: [rad] beyond a position limit (max over the run)
    events: int
    skipped_events: int
    minute_median_us: list[float] = field(default_factory=list)
    minute_p99_us: list[float] = field(default_factory=list)
    minute_rss_mb: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        first, last = self.minute_median_us[0], self.minute_median_us[-1]
        return (
            f"soak {self.backend}: {self.simulated_s:.0f} s simulated in {self.wall_s:.0f} s, {self.cycles} cycles, "
            f"{self.events} priority events; non-finite torques {self.non_finite_torques}, fallback cycles "
            f"{self.fallback_cycles}, max torque/limit {self.max_torque_ratio:.3f}, max joint-limit excursion "
            f"{self.max_joint_excursion:.2e} rad; cycle time median first/last minute {first:.0f}/{last:.0f} us, "
            f"p99 {self.minute_p99_us[0]:.0f}/{self.minute_p99_us[-1]:.0f} us; "
            f"memory first/last minute {self.minute_rss_mb[0]:.0f}/{self.minute_rss_mb[-1]:.0f} MB"
        )


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * (resource.getpagesize() / 2**20)
    except OSError:  # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def soak(
    backend: str = "qp",
    seconds: float = 600.0,
    *,
    seed: int = 0,
    formulation: str = "wrench",
    progress: bool = False,
    controller_options: dict[str, Any] | None = None,
) -> SoakReport:
    """Run the random schedule for ``seconds`` simulated seconds; check every cycle.

    ``controller_options`` go to the controller (e.g. ``{"solver_budget": None}``)."""
    robot = load_robot("lwr4")
    stack, skipped = random_stack(robot, seconds, seed)
    opts = {"formulation": formulation} if backend == "qp" else {}
    opts.update(controller_options or {})
    ctrl = make_controller(backend, robot, stack, **opts)
    sim = Simulation(ctrl)
    lim = ctrl.tau_limit
    stats = {"nonfinite": 0, "ratio": 0.0, "excursion": 0.0}
    minute: list[float] = []
    medians: list[float] = []
    p99s: list[float] = []
    rss: list[float] = []
    data = sim.data

    def check(t: float, res: Any) -> None:
        tau = res.tau
        if not np.all(np.isfinite(tau)):
            stats["nonfinite"] += 1
        else:
            stats["ratio"] = max(stats["ratio"], float(np.max(np.abs(tau) / lim)))
        q = data.qpos
        stats["excursion"] = max(stats["excursion"], float(np.max(np.maximum(q - robot.q_max, robot.q_min - q))))
        minute.append(res.compute_time)
        if len(minute) >= 60_000 or math.isclose(t + sim.control_dt, seconds, abs_tol=1e-9):
            medians.append(float(np.median(minute)) * 1e6)
            p99s.append(float(np.percentile(minute, 99)) * 1e6)
            rss.append(_rss_mb())
            minute.clear()

    t0 = time.perf_counter()
    res = sim.run(seconds, log=False, keep_log=False, on_cycle=check, progress=progress)
    if minute:
        medians.append(float(np.median(minute)) * 1e6)
        p99s.append(float(np.percentile(minute, 99)) * 1e6)
        rss.append(_rss_mb())
    return SoakReport(
        backend=backend + (f"/{formulation}" if backend == "qp" else ""),
        simulated_s=res.duration,
        cycles=res.cycles,
        wall_s=time.perf_counter() - t0,
        non_finite_torques=int(stats["nonfinite"]),
        fallback_cycles=res.fallback_cycles,
        max_torque_ratio=stats["ratio"],
        max_joint_excursion=max(0.0, stats["excursion"]),
        events=len(stack.schedule.transitions),
        skipped_events=len(skipped),
        minute_median_us=medians,
        minute_p99_us=p99s,
        minute_rss_mb=rss,
    )
