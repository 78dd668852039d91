"""Closed loop: a controller driving the MuJoCo plant.

The plant is a copy of the robot's MuJoCo model (so that mismatch studies can change it
without touching the controller's Pinocchio model). It steps at its own timestep (1 ms
for the LWR); the controller runs every ``steps_per_cycle`` steps, at the controller's
``control_dt`` (the plant step by default), and its torque is held in between
(zero-order hold). The plant's motors saturate at the (scaled) torque limits, as real
drives do.

Commanded torques beyond the (scaled) torque limits and joint speeds beyond the velocity
limits are counted per joint (:class:`LimitExceedances`), warned about once per run and
reported in ``metrics.json`` and the run summary: an unstable gain shows there.

Every control cycle is logged (:mod:`gproj_qp.runlog`): time, true ``q`` and ``dq``,
commanded and applied torque, the priority matrix, every task's error and target, and
the cycle's compute time.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .controllers.base import Controller, ControlResult
from .errors import InputError
from .runlog import RunLogWriter
from .validation import as_float, as_vector

__all__ = [
    "FaultSummary",
    "LimitExceedances",
    "PlantMismatch",
    "Simulation",
    "SimulationResult",
    "budget_overrun_sentence",
    "log_bytes_per_second",
    "log_columns",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlantMismatch:
    """Differences between the plant and the controller's model, and sensor noise.

    Attributes:
        mass_scale: multiplies the mass and inertia of every moving link of the plant.
        payload_mass: a point mass [kg] at the flange that the model does not know.
        payload_offset: its position [m] in the flange (last link) frame.
        q_noise_std: standard deviation [rad] of white noise on measured joint positions.
        dq_noise_std: standard deviation [rad/s] of white noise on measured velocities.
        seed: seed of the noise generator.
        latency_cycles: control latency: the torque computed at cycle k reaches the motors at
            cycle k + ``latency_cycles`` (0: the same cycle). Until the first command arrives
            the motors get the controller's safe torque (gravity compensation at ``q0`` for
            a fixed base).
    """

    mass_scale: float = 1.0
    payload_mass: float = 0.0
    payload_offset: tuple[float, float, float] = (0.0, 0.0, 0.05)
    q_noise_std: float = 0.0
    dq_noise_std: float = 0.0
    seed: int = 0
    latency_cycles: int = 0

    def __post_init__(self) -> None:
        if (
            isinstance(self.latency_cycles, bool)
            or not isinstance(self.latency_cycles, (int, np.integer))
            or not 0 <= self.latency_cycles <= 1000
        ):
            raise InputError(f"latency_cycles must be a whole number in [0, 1000], got {self.latency_cycles!r}")
        as_float(self.mass_scale, "mass_scale", low=0.0, low_open=True)
        as_float(self.payload_mass, "payload_mass", low=0.0)
        as_vector(self.payload_offset, 3, "payload_offset")
        as_float(self.q_noise_std, "q_noise_std", low=0.0)
        as_float(self.dq_noise_std, "dq_noise_std", low=0.0)

    @property
    def is_nominal(self) -> bool:
        return (
            self.mass_scale == 1.0
            and self.payload_mass == 0.0
            and self.q_noise_std == 0.0
            and self.dq_noise_std == 0.0
            and self.latency_cycles == 0
        )

    def apply(self, m: mujoco.MjModel) -> None:
        """Change a plant model in place."""
        if self.mass_scale != 1.0:
            for b in range(1, m.nbody):
                if m.body_jntnum[b] > 0 or m.body_parentid[b] != 0:
                    m.body_mass[b] *= self.mass_scale
                    m.body_inertia[b] *= self.mass_scale
        if self.payload_mass > 0.0:
            b = m.nbody - 1  # the last link carries the flange
            m0, c0, I0 = float(m.body_mass[b]), np.array(m.body_ipos[b]), np.array(m.body_inertia[b])
            mp, cp = self.payload_mass, np.array(self.payload_offset, dtype=float)
            mt = m0 + mp
            c = (m0 * c0 + mp * cp) / mt
            # inertia about the new COM, in the link's principal axes (payload a point mass);
            # off-diagonal terms from the shift are dropped (the COMs lie on the flange axis
            # for the default offset)
            d0, dp = c0 - c, cp - c
            Idiag = I0 + m0 * (np.dot(d0, d0) - d0**2) + mp * (np.dot(dp, dp) - dp**2)
            m.body_mass[b] = mt
            m.body_ipos[b] = c
            m.body_inertia[b] = Idiag


def log_columns(controller: Controller) -> dict[str, tuple[int, str]]:
    """The log's columns for a controller's robot and stack."""
    r = controller.robot
    cols = columns_for(
        r.nv, len(controller.stack), controller.stack.dim, nq=r.nq, n_act=r.n_joints, nc=len(controller.stack.contacts)
    )
    labels = controller.constraint_labels
    if labels:
        # per constraint row (controller.constraint_labels, in the schema's meta): -1 at its
        # lower bound, 1 at its upper bound, 0 free (NaN: no QP decided the cycle)
        cols["active"] = (len(labels), "side")
    return cols


def log_bytes_per_second(robot: Any, nt: int, m: int, control_rate: float, nc: int = 0) -> float:
    """Size of the run log [bytes] per simulated second (float64 rows, one per cycle)."""
    cols = columns_for(robot.nv, nt, m, nq=robot.nq, n_act=robot.n_joints, nc=nc)
    return 8.0 * sum(w for w, _ in cols.values()) * control_rate


def columns_for(
    n: int, nt: int, m: int, *, nq: int | None = None, n_act: int | None = None, nc: int = 0
) -> dict[str, tuple[int, str]]:
    """The log's columns for ``n`` velocity coordinates (``nq`` configuration ones, ``n_act``
    actuated joints; all ``n`` for an arm), ``nt`` tasks of ``m`` rows in all and ``nc``
    contacts. ``q`` and ``dq`` follow Pinocchio's conventions (a floating base: position,
    quaternion x y z w, joints; base velocity in the base frame)."""
    nq = n if nq is None else nq
    n_act = n if n_act is None else n_act
    cols = {
        "t": (1, "s"),
        "q": (nq, "rad"),
        "dq": (n, "rad/s"),
        "tau_cmd": (n_act, "N m"),
        "tau_applied": (n_act, "N m"),
        "alpha": (nt * nt, "1"),
        "err_norm": (nt, "task units"),
        "err": (m, "task units"),
        "desired": (m, "task units"),
        "ddq_pred": (n, "rad/s^2"),
        "compute_us": (1, "us"),
        "solve_us": (1, "us"),
        "iterations": (1, "1"),
        "fallback": (1, "bool"),
        "unconstrained": (1, "bool"),
        "n_active": (1, "1"),
        "task_dev": (nt, "1"),  # per task: how far the QP moved its command, relative (NaN: no QP decided)
    }
    if nc:
        cols.update(
            {
                "com": (3, "m"),
                "contact_s": (nc, "1"),  # activations
                "contact_force": (3 * nc, "N"),  # the controller's total force per contact, world axes
                "plant_force": (3 * nc, "N"),  # the plant's contact force on each contact's body, world axes
                "contact_pos": (3 * nc, "m"),  # each contact frame's position
                "cop_margin": (nc, "m"),  # how far inside its sole the plant's centre of pressure is
                "cone_margin": (nc, "1"),  # min over the contact's points of mu f_n - |f_t| (plant) / f_n
                # a shadow controller's difference on the same state (Simulation.shadow; NaN outside
                # its windows): the largest torque difference, and per contact the normal loads'
                "shadow_step": (1, "N m"),
                "shadow_load": (nc, "N"),
            }
        )
    return cols


class FaultSummary:
    """What went wrong during a run, for the run summary and ``metrics.json``: failed
    cycles by status (count, first time and message), the cycles the limits made
    ``"limited"`` (solved, with joint bounds no torque could meet relaxed: not failed, but
    flagged), and the joints whose gravity torque exceeded their limit (cycles, largest
    need)."""

    def __init__(self) -> None:
        self.by_status: dict[str, dict[str, Any]] = {}
        self.limited: dict[str, Any] = {}
        self.gravity: dict[str, dict[str, float]] = {}

    def add(self, t: float, res: ControlResult) -> bool:
        """Count a failed (fallback) or limited cycle; True if it is the first of its
        status in the run."""
        if res.fallback:
            entry = self.by_status.get(res.status)
            first = entry is None
            if entry is None:
                entry = self.by_status[res.status] = {"cycles": 0, "first_t": t, "first_message": res.message}
        else:
            first = not self.limited
            if first:
                self.limited.update({"cycles": 0, "first_t": t, "first_message": res.message})
            entry = self.limited
        entry["cycles"] += 1
        for joint, need, limit in res.gravity_exceeds:
            g = self.gravity.setdefault(joint, {"cycles": 0, "max_needed": 0.0, "limit": limit})
            g["cycles"] += 1
            g["max_needed"] = max(g["max_needed"], need)
        return first

    @property
    def cycles(self) -> int:
        """The failed (fallback) cycles."""
        return sum(int(e["cycles"]) for e in self.by_status.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "fallback_cycles": self.cycles,
            "by_status": self.by_status,
            "limited_cycles": int(self.limited.get("cycles", 0)),
            "limited": self.limited,
            "gravity_exceeds_limit": self.gravity,
        }

    def sentences(self) -> list[str]:
        """One line per kind of failure, for the limited cycles and per joint that cannot
        hold gravity."""
        out = [
            f"{e['cycles']} cycles {status} (first at t = {e['first_t']:.3f} s: {e['first_message']})"
            + (f"; there, {e['conflict']}" if e.get("conflict") else "")
            for status, e in self.by_status.items()
        ]
        if self.limited:
            e = self.limited
            out.append(
                f"{e['cycles']} cycles limited, not failed (first at t = {e['first_t']:.3f} s: {e['first_message']})"
                + (f"; there, {e['conflict']}" if e.get("conflict") else "")
            )
        out += [
            f"{joint} cannot hold gravity in {g['cycles']} flagged cycles: it needs up to {g['max_needed']:.3g} N m, "
            f"its limit is {g['limit']:.3g} N m"
            for joint, g in self.gravity.items()
        ]
        return out


def support_margin(points: np.ndarray, p: np.ndarray) -> float:
    """Signed distance [m] of the 2-D point ``p`` to the convex hull of ``points``: positive
    inside (its distance to the nearest edge), negative outside."""
    from .controllers.wholebody import _distance_outside, _hull

    out = _distance_outside(points, p)
    if out > 0.0:
        return -out
    hull = _hull(points)
    best = np.inf
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        e = b - a
        nrm = np.array([e[1], -e[0]]) / max(np.linalg.norm(e), 1e-12)
        best = min(best, float(-(nrm @ (p - a))))
    return max(best, 0.0)


class LimitExceedances:
    """Commanded torques beyond the torque limits in force and joint speeds beyond the
    velocity limits, per joint: cycles, the largest ratio to the limit and the first time.
    The first exceedance of a run is logged as a warning (once per kind)."""

    #: relative tolerance: a QP solution on its bound is not an exceedance
    RTOL = 1e-6

    def __init__(self, joint_names: tuple[str, ...], tau_limit: np.ndarray, v_max: np.ndarray) -> None:
        self.names = joint_names
        self.tau_limit = np.asarray(tau_limit, dtype=float)
        self.v_max = np.asarray(v_max, dtype=float)
        self._tau_bound = self.tau_limit * (1.0 + self.RTOL)
        self._v_bound = self.v_max * (1.0 + self.RTOL)
        self.torque: dict[str, dict[str, float]] = {}
        self.velocity: dict[str, dict[str, float]] = {}

    def _add(self, table: dict, kind: str, t: float, ratio: np.ndarray, over: np.ndarray, unit: str, limit) -> None:
        if not table:
            first = int(np.flatnonzero(over)[0])
            logger.warning(
                "t = %.3f s: %s of %s reached %.5g %s, beyond its limit %.5g %s; further exceedances are counted "
                "in the run summary and metrics.json (limits are enforced by the QP backend only; an unstable "
                "gain shows here too)",
                t, kind, self.names[first], ratio[first] * limit[first], unit, limit[first], unit,
            )  # fmt: skip
        for j in map(int, np.flatnonzero(over)):
            e = table.setdefault(self.names[j], {"cycles": 0, "max_ratio": 0.0, "first_t": t, "limit": float(limit[j])})
            e["cycles"] += 1
            e["max_ratio"] = max(e["max_ratio"], float(ratio[j]))

    def check(self, t: float, tau: np.ndarray, dq: np.ndarray) -> None:
        a = np.abs(tau)
        if np.any(a > self._tau_bound):
            self._add(
                self.torque, "the commanded torque", t, a / self.tau_limit, a > self._tau_bound, "N m", self.tau_limit
            )
        v = np.abs(dq)
        if np.any(v > self._v_bound):
            self._add(self.velocity, "the speed", t, v / self.v_max, v > self._v_bound, "rad/s", self.v_max)

    def as_dict(self) -> dict[str, Any]:
        return {"torque": self.torque, "velocity": self.velocity}

    @staticmethod
    def sentences_of(d: dict[str, Any]) -> list[str]:
        """One line per joint that exceeded a limit (from :meth:`as_dict`)."""
        out = []
        for kind, unit, what in (("torque", "N m", "commanded torque"), ("velocity", "rad/s", "speed")):
            for joint, e in (d.get(kind) or {}).items():
                out.append(
                    f"{joint}: {what} beyond its limit ({e['limit']:.4g} {unit}) in {e['cycles']} cycles, up to "
                    f"{e['max_ratio']:.3g} times it (first at t = {e['first_t']:.3f} s)"
                )
        return out


def budget_overrun_sentence(metrics: dict[str, Any]) -> str | None:
    """The run summary's line on the cycles whose wall-clock compute time exceeded the
    control period (``metrics["budget_overruns"]``), None when there were none.

    The simulation waits for every cycle's torque before it steps the plant, so a slow cycle
    changes no simulated result: on a shared machine the count measures the machine's load
    (another process, a pause of the OS), not the controller; only a cycle that ran out of
    its solver budget and sent the safe torque changes the run, and that is a fallback
    cycle, counted apart."""
    n = int(metrics.get("budget_overruns") or 0)
    if n <= 0:
        return None
    cycles = int(metrics.get("cycles") or 0)
    dt = metrics.get("dt")
    worst = (metrics.get("control_time_us") or {}).get("max")
    share = f" of {cycles} ({100.0 * n / cycles:.2g} %)" if cycles else ""
    period = f"the {1e3 * float(dt):g} ms control period" if isinstance(dt, (int, float)) else "the control period"
    longest = f", the longest {float(worst) / 1e3:.3g} ms" if isinstance(worst, (int, float)) else ""
    return (
        f"{n} cycles{share} took longer than {period} in wall-clock time{longest}. The simulation waits for "
        "each cycle, so this alone changes no simulated result (a solve cut short by its time budget shows as a "
        "fallback cycle); on a shared machine it measures the machine's load, not the controller (gproj-qp bench "
        "times the cycle)"
    )


@dataclass
class SimulationResult:
    """What a run produced."""

    folder: Path | None
    cycles: int
    duration: float  #: simulated time reached [s]
    wall_time: float  #: [s]
    fallback_cycles: int
    interrupted: bool = False
    q_final: np.ndarray = field(default_factory=lambda: np.zeros(0))
    log: dict[str, np.ndarray] | None = None
    faults: dict[str, Any] = field(default_factory=dict)  #: :meth:`FaultSummary.as_dict`
    limits: dict[str, Any] = field(default_factory=dict)  #: :meth:`LimitExceedances.as_dict`


class _Progress:
    """A progress bar on a terminal (one line rewritten with ``\\r``); elsewhere (a log
    file, a pipe) one line every ``period`` seconds of wall time, so that a captured log is
    readable."""

    def __init__(self, total: float, enabled: bool, *, period: float = 5.0) -> None:
        self.total = total
        self.enabled = enabled and total >= 3.0
        self.tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
        self.period = 0.5 if self.tty else period
        self.last = time.perf_counter()
        self.t0 = self.last
        self.t_start: float | None = None

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        if self.t_start is None:
            self.t_start = t
        now = time.perf_counter()
        if now - self.last < self.period and t < self.total:
            return
        self.last = now
        done = t - self.t_start
        frac = min(max(done / self.total, 0.0), 1.0)
        rate = done / max(now - self.t0, 1e-9)
        text = f"{t:7.2f}/{self.total:.2f} s simulated ({100 * frac:3.0f} %, {rate:4.2f}x real time)"
        if self.tty:
            sys.stderr.write(f"\r  [{'#' * int(30 * frac):<30}] {text}")
        else:
            sys.stderr.write(f"  {text}\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            self.enabled = False
            if self.tty:
                sys.stderr.write("\n")
                sys.stderr.flush()


class Simulation:
    """A controller in closed loop with the MuJoCo plant.

    Args:
        controller: any :class:`~gproj_qp.controllers.base.Controller`.
        q0, dq0: initial state [rad], [rad/s] (default the robot's ``q0``, at rest).
        control_rate: controller rate [Hz]: the plant's rate divided by a whole number, and
            the controller's ``1 / control_dt`` (the default; a controller's period defaults
            to the plant step: one control cycle per plant step).
        mismatch: plant/model differences and sensor noise (default none).
        torque_limit_scale: scales the plant motors' limits (default: the controller's).
    """

    def __init__(
        self,
        controller: Controller,
        *,
        q0: Any = None,
        dq0: Any = None,
        control_rate: float | None = None,
        mismatch: PlantMismatch | None = None,
        torque_limit_scale: float | None = None,
    ) -> None:
        self.controller = controller
        robot = controller.robot
        self.robot = robot
        self.plant = robot.plant_model()
        scale = (
            controller.torque_limit_scale
            if torque_limit_scale is None
            else as_float(torque_limit_scale, "torque_limit_scale", low=0.0, low_open=True)
        )
        self.plant.actuator_ctrlrange[:] *= scale
        self.plant.jnt_actfrcrange[:] *= scale
        self.tau_limit = robot.tau_max * scale
        self.mismatch = mismatch or PlantMismatch()
        self.mismatch.apply(self.plant)
        self.data = mujoco.MjData(self.plant)
        n = robot.nv
        self.q0 = as_vector(robot.q0 if q0 is None else q0, robot.nq, "q0")
        self.dq0 = as_vector(np.zeros(n) if dq0 is None else dq0, n, "dq0")
        self._contact_geoms = self._find_contact_geoms()
        self._shadow: Controller | None = None
        self._shadow_windows: tuple[tuple[float, float], ...] = ()
        self._weight = float(robot.mass) * 9.81 if getattr(robot, "floating", False) else 0.0  # [N]
        plant_rate = 1.0 / float(self.plant.opt.timestep)
        ctrl_rate = 1.0 / controller.control_dt
        rate = (
            ctrl_rate if control_rate is None else as_float(control_rate, "control_rate [Hz]", low=0.0, low_open=True)
        )
        ratio = plant_rate / rate
        k = round(ratio)
        if k < 1 or abs(ratio - k) > 1e-6 * ratio:
            rates = ", ".join(f"{plant_rate / i:g}" for i in range(1, 11) if plant_rate / i >= 50.0)
            raise InputError(
                f"control_rate {rate:g} Hz must be the plant rate {plant_rate:g} Hz (step {1e3 / plant_rate:g} ms) "
                f"divided by a whole number: {rates}, ... Hz"
            )
        if abs(rate - ctrl_rate) > 1e-9 * rate:
            raise InputError(
                f"control_rate {rate:g} Hz differs from the controller's control period "
                f"{controller.control_dt * 1e3:g} ms "
                f"({ctrl_rate:g} Hz): build the controller with control_dt={1.0 / rate:g} (its joint bounds and gain "
                "check use it), or leave control_rate out"
            )
        self.steps_per_cycle = k
        self.control_dt = k * self.plant.opt.timestep
        self._rng = np.random.default_rng(self.mismatch.seed)
        self.faults = FaultSummary()  #: of the last (or current) run
        self._active_index: dict[str, int] | None = None  # constraint row by name (the log's "active")
        self.limits = self._new_limits()  #: of the last (or current) run
        self.reset()

    def _new_limits(self) -> LimitExceedances:
        return LimitExceedances(self.robot.joint_names, self.tau_limit, self.robot.v_max)

    def reset(self) -> None:
        """Back to the initial state at t = 0 (the stack's clock is rewound too)."""
        self.controller.stack.rewind()
        self.cycle = 0  #: control cycles since the reset; the time is ``cycle * control_dt``
        self._in_flight: deque[np.ndarray] = deque()  # commands delayed by the latency, oldest first
        mujoco.mj_resetData(self.plant, self.data)
        self.data.qpos[:], self.data.qvel[:] = self.robot.plant_state(self.q0, self.dq0)
        mujoco.mj_forward(self.plant, self.data)

    def _measure(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured state in Pinocchio's conventions; noise on the joints only."""
        q, dq = self.robot.model_state(self.data.qpos, self.data.qvel)
        mm = self.mismatch
        r = self.robot
        if mm.q_noise_std > 0.0:
            q[r.joint_q_index] += self._rng.normal(0.0, mm.q_noise_std, r.n_joints)
        if mm.dq_noise_std > 0.0:
            dq[r.joint_v_index] += self._rng.normal(0.0, mm.dq_noise_std, r.n_joints)
        return q, dq

    def _find_contact_geoms(self) -> list[np.ndarray]:
        """Per contact of the stack, the plant's colliding geoms that move with its frame."""
        m = self.plant
        out = []
        for c in self.controller.stack.contacts:
            joint = self.robot.model.names[int(self.robot.model.frames[c.frame_id].parentJoint)]
            geoms = []
            for k in range(m.ngeom):
                if m.geom_contype[k] == 0 and m.geom_conaffinity[k] == 0:
                    continue
                b = int(m.geom_bodyid[k])
                while b > 0 and m.body_jntnum[b] == 0:
                    b = int(m.body_parentid[b])
                if b > 0 and m.joint(int(m.body_jntadr[b])).name == joint:
                    geoms.append(k)
            out.append(np.array(geoms, dtype=int))
        return out

    def plant_contact_forces(self) -> tuple[np.ndarray, list[list[tuple[np.ndarray, np.ndarray]]]]:
        """The plant's contact forces on each stack contact's geoms: per contact the total
        force [N] (world axes) and the list of (position [m], force [N]) of its MuJoCo contacts."""
        m, d = self.plant, self.data
        nc = len(self._contact_geoms)
        total = np.zeros((nc, 3))
        points: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(nc)]
        f6 = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            for k, geoms in enumerate(self._contact_geoms):
                on1, on2 = con.geom1 in geoms, con.geom2 in geoms
                if not (on1 or on2):
                    continue
                mujoco.mj_contactForce(m, d, i, f6)
                f = con.frame.reshape(3, 3).T @ f6[:3]  # on geom2, world axes (normal from geom1 to geom2)
                if on1:
                    f = -f
                total[k] += f
                points[k].append((np.array(con.pos), f))
        return total, points

    def run(
        self,
        duration: float,
        *,
        out: str | Path | None = None,
        progress: bool = False,
        keep_log: bool = True,
        log: bool = True,
        catch_interrupt: bool = False,
        meta: dict[str, Any] | None = None,
        on_cycle: Any = None,
    ) -> SimulationResult:
        """Simulate ``duration`` [s] from the current state.

        Args:
            out: run folder for the log (``log.npz``); None writes it to a temporary folder.
            keep_log: return the log arrays in the result.
            log: write no log at all (long soak runs; ``on_cycle`` still sees every cycle).
            catch_interrupt: on Ctrl-C, finish the log and return (``interrupted=True``)
                instead of re-raising.
            on_cycle: optional ``f(t, result)`` called after every control cycle.
        """
        duration = as_float(duration, "duration", low=0.0, low_open=True)
        ctrl = self.controller
        writer: RunLogWriter | None = None
        labels = ctrl.constraint_labels
        self._active_index = {name: k for k, name in enumerate(labels)} if labels else None
        if labels:
            meta = {**(meta or {}), "active_labels": list(labels)}
        if log:
            cols = log_columns(ctrl)
            if out is not None:
                writer = RunLogWriter(Path(out), cols, meta=meta)
            else:
                import tempfile

                self._tmp = tempfile.TemporaryDirectory(prefix="gproj_qp_run_")
                writer = RunLogWriter(self._tmp.name, cols, meta=meta)
        m, d = self.plant, self.data
        n_cycles = math.floor(duration / self.control_dt + 1e-9)
        dt = self.control_dt
        bar = _Progress(duration, progress)
        latency = self.mismatch.latency_cycles
        self.faults = FaultSummary()
        self.limits = limits = self._new_limits()
        t = self.cycle * dt
        cycles = 0
        fallbacks = 0
        interrupted = False
        wall0 = time.perf_counter()
        prev_tau: np.ndarray | None = None
        est = getattr(ctrl, "mass_estimate", None)
        feel_loads = est is not None and est.mode == "loads" and bool(self._contact_geoms)
        try:
            for _ in range(n_cycles):
                # the time is counted in cycles (MuJoCo's accumulated d.time drifts: 1.99999999999989
                # after 2 s), and the plant's clock is set to the same value
                t = self.cycle * dt
                d.time = t
                q_meas, dq_meas = self._measure()
                if latency and not self._in_flight:  # until the first command arrives: the safe torque
                    self._in_flight.extend(ctrl.safe_torque() for _ in range(latency))
                if feel_loads:  # the feet's force sensors: the plant's normal loads, for the mass estimate
                    ctrl.observe_loads(self.plant_contact_forces()[0][:, 2])  # type: ignore[attr-defined]
                res: ControlResult = ctrl.compute(q_meas, dq_meas, t)
                shadow_res = None
                if self._shadow is not None and any(a <= t <= b for a, b in self._shadow_windows):
                    if hasattr(ctrl, "mass_scale") and hasattr(self._shadow, "mass_scale"):
                        self._shadow.mass_scale = ctrl.mass_scale  # the twin sees the plant as the controller does
                    shadow_res = self._shadow.compute(q_meas, dq_meas, t)  # never applied
                tau = res.tau
                if not np.all(np.isfinite(tau)):  # defence in depth: never send NaN
                    tau = ctrl.safe_torque() if prev_tau is None else prev_tau
                    res.fallback = True
                if latency:
                    self._in_flight.append(tau)
                    d.ctrl[:] = self._in_flight.popleft()
                else:
                    d.ctrl[:] = tau
                row = self._log_cycle(writer, t, tau, res) if writer is not None else None
                if row is not None and shadow_res is not None:
                    self._log_shadow(writer, row, res, shadow_res)  # type: ignore[arg-type]
                if res.fallback or res.status == "limited":
                    fallbacks += res.fallback
                    first = self.faults.add(t, res)
                    if (
                        first
                        and res.status.startswith(("qp failed", "limited"))
                        and hasattr(ctrl, "explain_infeasible")
                    ):
                        # once per kind of failure and run: if the constraints conflict, the
                        # smallest set of them that does (a diagnosis outside the control
                        # cycle, tens of milliseconds; '' when they can all hold)
                        why = ctrl.explain_infeasible(q_meas, dq_meas, t)
                        if why:
                            entry = self.faults.by_status[res.status] if res.fallback else self.faults.limited
                            entry["conflict"] = why
                for _k in range(self.steps_per_cycle):
                    mujoco.mj_step(m, d)
                limits.check(t, tau, d.qvel[self.robot.joint_v_index])
                if row is not None:
                    writer.set(row, "tau_applied", d.actuator_force)  # type: ignore[union-attr]
                    writer.commit()  # type: ignore[union-attr]  # the cycle's row is whole
                prev_tau = tau
                cycles += 1
                self.cycle += 1
                if on_cycle is not None:
                    on_cycle(t, res)
                bar.update(self.cycle * dt)
        except KeyboardInterrupt:
            interrupted = True
            logger.warning("run interrupted at t = %.3f s; keeping the %d cycles simulated", t, cycles)
            if not catch_interrupt:
                raise
        finally:  # an error or an interrupt keeps what was written
            bar.close()
            if writer is not None:
                writer.close()
        arrays = None
        if keep_log and writer is not None:
            from .runlog import load_log

            arrays = load_log(writer.folder)
        return SimulationResult(
            Path(out) if out is not None else None,
            cycles,
            self.cycle * dt,
            time.perf_counter() - wall0,
            fallbacks,
            interrupted=interrupted,
            q_final=d.qpos.copy(),
            log=arrays,
            faults=self.faults.as_dict(),
            limits=self.limits.as_dict(),
        )

    def _log_cycle(self, writer: RunLogWriter, t: float, tau: np.ndarray, res: ControlResult) -> np.ndarray:
        d = self.data
        ctrl = self.controller
        row = writer.row()
        writer.set(row, "t", t)
        q, dq = self.robot.model_state(d.qpos, d.qvel)
        writer.set(row, "q", q)
        writer.set(row, "dq", dq)
        if self._contact_geoms:
            self._log_contacts(writer, row, res)
        writer.set(row, "tau_cmd", tau)
        writer.set(row, "alpha", res.alpha.ravel() if res.alpha is not None else np.nan)
        if res.task_errors:
            errs = res.task_errors
            writer.set(row, "err_norm", [float(np.sqrt(e @ e)) for e in errs])
            base = writer.offsets["err"].start
            for sl, e in zip(ctrl._rows, errs):
                row[base + sl.start : base + sl.stop] = e
        base = writer.offsets["desired"].start
        for sl, task in zip(ctrl._rows, ctrl.stack.tasks):
            row[base + sl.start : base + sl.stop] = task.desired(t)
        if res.ddq is not None:
            writer.set(row, "ddq_pred", res.ddq)
        writer.set(row, "compute_us", res.compute_time * 1e6)
        writer.set(row, "solve_us", res.solve_time * 1e6)
        writer.set(row, "iterations", res.iterations)
        writer.set(row, "fallback", float(res.fallback))
        writer.set(row, "unconstrained", float(res.status == "unconstrained"))
        writer.set(row, "n_active", res.n_active)
        if self._active_index is not None and not res.fallback:
            base = writer.offsets["active"].start
            row[base : base + len(self._active_index)] = 0.0
            if res.n_active:
                for label in res.active:
                    k = self._active_index.get(label[:-2])
                    if k is not None:
                        row[base + k] = -1.0 if label.endswith(">=") else 1.0
        dev = res.task_deviation
        if dev is not None:
            writer.set(row, "task_dev", dev[:, 1])
        return row

    def shadow(self, controller: Controller, windows: Any) -> None:
        """Compute ``controller`` too, at every cycle inside ``windows`` (``(t1, t2)`` pairs
        [s]), on the same measured state as the controller in the loop; its torque is never
        applied. The log gets ``shadow_step``, the largest difference of the two torques [N m],
        and ``shadow_load``, per contact the difference of their commanded normal loads [N]
        (NaN outside the windows, or where either cycle failed).

        A twin whose contact activations lag by one control period
        (``WholeBodyController.activation_lag``) measures what a contact switch alone does
        to the command in one cycle, all else (state, targets, priorities) equal: the step
        the switching law makes, apart from the plant's answer to it."""
        if controller.robot.nv != self.robot.nv or controller.control_dt != self.controller.control_dt:
            raise InputError("a shadow controller must drive the same robot at the same control period")
        if not self.controller.stack.contacts:
            raise InputError("a shadow controller is compared on contacts: the robot in the loop has none")
        pairs = []
        for w in windows:
            try:
                a, b = (float(x) for x in w)
            except (TypeError, ValueError):
                raise InputError(f"shadow windows are (t1, t2) pairs of times [s], got {w!r}") from None
            if not (np.isfinite(a) and np.isfinite(b) and a <= b):
                raise InputError(f"a shadow window needs finite times t1 <= t2 [s], got ({a:g}, {b:g})")
            pairs.append((a, b))
        self._shadow = controller
        self._shadow_windows = tuple(pairs)

    def _log_shadow(self, writer: RunLogWriter, row: np.ndarray, res: ControlResult, other: ControlResult) -> None:
        if res.fallback or other.fallback:
            return
        writer.set(row, "shadow_step", float(np.max(np.abs(res.tau - other.tau))))
        if res.contact_forces is not None and other.contact_forces is not None:
            names = [c.name for c in self.controller.stack.contacts]
            writer.set(
                row,
                "shadow_load",
                [float(res.contact_forces[n][:, 2].sum() - other.contact_forces[n][:, 2].sum()) for n in names],
            )

    def _log_contacts(self, writer: RunLogWriter, row: np.ndarray, res: ControlResult) -> None:
        st = self.controller.cycle_state()  # (the compiled cycle leaves controller.state as it was)
        contacts = self.controller.stack.contacts
        st_ok = getattr(st, "_valid", False)
        if st_ok:
            writer.set(row, "com", st.com()[0])
        if res.activation is not None:
            writer.set(row, "contact_s", res.activation)
        if res.contact_forces is not None:
            writer.set(row, "contact_force", np.concatenate([res.contact_forces[c.name].sum(axis=0) for c in contacts]))
        total, points = self.plant_contact_forces()
        writer.set(row, "plant_force", total.ravel())
        pos = np.zeros((len(contacts), 3))
        cop = np.full(len(contacts), np.nan)
        cone = np.full(len(contacts), np.nan)
        # cones and centres of pressure of the contacts that carry a load (>= 2 % of m g;
        # a grazing contact's few newtons say nothing), cones at the points carrying >= 2 %
        # of it
        floor = 0.02 * self._weight
        for k, c in enumerate(contacts):
            if st_ok:
                pos[k] = st.frame_position(c.frame_id)
            fz = sum(f[2] for _, f in points[k])
            if points[k] and fz > floor:
                cone[k] = min((c.mu * f[2] - np.hypot(f[0], f[1])) / f[2] for _, f in points[k] if f[2] > 0.02 * fz)
                if c.kind == "surface" and st_ok:
                    p = np.asarray(sum(pp * f[2] for pp, f in points[k])) / fz
                    cop[k] = support_margin(c.support_polygon(st)[:, :2], p[:2])
        writer.set(row, "contact_pos", pos.ravel())
        writer.set(row, "cop_margin", cop)
        writer.set(row, "cone_margin", cone)
