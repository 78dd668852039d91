r"""Contacts of a floating-base robot with the floor, and their smooth activation.

A :class:`Contact` is a frame of the robot held still on a flat floor (normal +z, world
frame):

* ``kind="surface"`` (a foot sole): the frame's 6-D acceleration is zero,
  :math:`J_c \ddot q + \dot J_c \dot q = 0` (6 rows), and the floor pushes at the sole's
  corner points (``points``, in the frame) with 3-D forces :math:`f_k` [N], world axes.
  Forces at the corners of the support keep the centre of pressure inside it by
  construction.
* ``kind="point"`` (a quadruped's foot): the frame origin's 3-D acceleration is zero (3
  rows) and one force acts there.

Each point force lies in the friction pyramid inscribed in the cone of coefficient ``mu``
(:math:`|f_x|, |f_y| \le \mu f_z / \sqrt 2`: inside the true cone), is unilateral
(:math:`f_z \ge 0`), and bounded by the activation: :math:`f_z \le s\,f_{max}`.

**Activation** :math:`s_c(t) \in [0, 1]` (:class:`ContactSchedule`) follows the same eq. 7
profile as the priorities: releasing a contact over ``duration`` takes ``s`` from 1 to 0,
engaging it from 0 to 1. The activation acts at once on

1. the normal-force bound :math:`f_z \le s f_{max}` (the load leaves the foot smoothly),
2. a force regularisation :math:`(1 - s)\,w_f \|f\|^2` that pulls the force to zero as
   ``s`` falls,
3. the priority matrix: every task yields to the contact with :math:`\alpha_{i,c} = s`,
   so an engaged contact is strictly above every task (the tasks' projectors remove its
   six directions) and a released one constrains nothing;

and the kinematic constraint holds while ``s > 0``. ``duration=0`` switches abruptly,
what the peers do (for comparison).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .changes import CHANGES
from .errors import InputError, ScheduleError
from .transitions import transition_profile
from .validation import as_float, as_matrix, readonly

if TYPE_CHECKING:
    from .robot import Robot
    from .state import RobotState

__all__ = ["CONTACT_KINDS", "Contact", "ContactSchedule"]

CONTACT_KINDS = ("surface", "point")


@dataclass(frozen=True)
class _Switch:
    t1: float
    t2: float
    target: float  # 0 (release) or 1 (engage)
    label: str


class ContactSchedule:
    """The activation ``s(t)`` of one contact: an initial value, then releases and
    engagements, each along eq. 7 over its window (a step for a zero duration)."""

    def __init__(self, active: bool = True) -> None:
        self.initial = 1.0 if active else 0.0
        self.switches: list[_Switch] = []
        self._rev = 0  # one more at every switch added (the compiled cycle's copy follows it)

    def final(self) -> float:
        return self.switches[-1].target if self.switches else self.initial

    def end(self) -> float:
        """When the last switch ends [s] (0 without any)."""
        return self.switches[-1].t2 if self.switches else 0.0

    def add(self, t1: float, duration: float, target: float, label: str, name: str) -> None:
        if self.switches and t1 < self.switches[-1].t2 - 1e-12:
            last = self.switches[-1]
            raise ScheduleError(
                f"contact {name!r}: a switch at {t1:g} s starts before the previous one ends ({last.t2:g} s)"
            )
        if self.final() == target:
            state = "engaged" if target == 1.0 else "released"
            raise ScheduleError(f"contact {name!r} is already {state} at {t1:g} s")
        self.switches.append(_Switch(float(t1), float(t1 + duration), float(target), label))
        self._rev += 1
        CHANGES[0] += 1

    def value(self, t: float) -> float:
        s = self.initial
        for sw in self.switches:
            if t <= sw.t1:
                return s
            if t < sw.t2:
                return s + (sw.target - s) * transition_profile(t, sw.t1, sw.t2)
            s = sw.target
        return s


class Contact:
    """A rigid contact of a robot frame with the floor (see the module).

    Args:
        name: unique among the stack's tasks and contacts.
        robot: a floating-base robot.
        frame: the contact frame (a sole link, a foot link).
        kind: ``"surface"`` (6-D, force at the ``points``) or ``"point"`` (3-D).
        points: corner points [m] in the frame (``k x 3``) of a surface contact, where the
            floor may push; their convex hull is the support (default for a point
            contact: the frame origin).
        mu: friction coefficient (the pyramid inscribed in its cone is used).
        f_max: the largest normal force [N] of the whole contact (default: 2 m g, the
            robot's weight twice), shared by its points.
        force_regularisation: weight of the force regularisation [1/N^2 relative to the
            task costs]; ``(1 - s)`` times this pulls a releasing contact's force to zero.
    """

    def __init__(
        self,
        name: str,
        robot: Robot,
        frame: str,
        *,
        kind: str = "surface",
        points: Any = None,
        mu: float = 0.7,
        f_max: float | None = None,
        force_regularisation: float = 1.0,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise InputError(f"a contact name must be a non-empty string, got {name!r}")
        if not robot.floating:
            raise InputError(f"contact {name!r}: robot {robot.name!r} has a fixed base (contacts need a floating base)")
        if kind not in CONTACT_KINDS:
            from .errors import UnknownNameError

            raise UnknownNameError(kind, CONTACT_KINDS, what="contact kind")
        self.name = name
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.kind = kind
        if kind == "surface":
            if points is None:
                raise InputError(f"contact {name!r}: a surface contact needs its corner points (k x 3, in {frame!r})")
            pts = as_matrix(points, (None, 3), f"contact {name!r}: points [m]")
            if pts.shape[0] < 3:
                raise InputError(f"contact {name!r}: a surface needs at least 3 corner points, got {pts.shape[0]}")
        else:
            pts = np.zeros((1, 3)) if points is None else as_matrix(points, (1, 3), f"contact {name!r}: points [m]")
        self.points = readonly(pts)
        self.mu = as_float(mu, f"contact {name!r}: mu", low=0.0, low_open=True, high=10.0)
        weight = robot.mass * float(np.linalg.norm(robot.mj_model.opt.gravity))
        self.f_max = as_float(
            2.0 * weight if f_max is None else f_max, f"contact {name!r}: f_max [N]", low=0.0, low_open=True
        )
        self.force_regularisation = as_float(
            force_regularisation, f"contact {name!r}: force_regularisation", low=0.0, low_open=True
        )

    @property
    def dim(self) -> int:
        """Rows of the kinematic constraint: 6 (surface) or 3 (point)."""
        return 6 if self.kind == "surface" else 3

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_forces(self) -> int:
        return 3 * self.n_points

    def terms(self, state: RobotState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(J_c, dJ_c v, G)``: the constraint Jacobian (``dim x nv``, frame rows in
        LOCAL_WORLD_ALIGNED), its drift, and ``G`` (``dim x 3k``) that maps the point forces
        (world axes) to the wrench at the frame origin, so that the generalized force of
        the floor is ``J_c^T G f``."""
        J = state.frame_jacobian(self.frame_id)
        a = state.frame_drift(self.frame_id)
        if self.kind == "point":
            return J[:3], a[:3], np.eye(3)
        R = state.frame_rotation(self.frame_id)
        G = np.zeros((6, self.n_forces))
        for k, p in enumerate(self.points):
            r = R @ p
            G[0:3, 3 * k : 3 * k + 3] = np.eye(3)
            G[3:6, 3 * k : 3 * k + 3] = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        return J, a, G

    def support_polygon(self, state: RobotState) -> np.ndarray:
        """The corner points in the world [m] (``k x 3``)."""
        p, R = state.frame_pose(self.frame_id)
        return p + self.points @ R.T

    def __repr__(self) -> str:
        return f"Contact(name={self.name!r}, frame={self.frame!r}, kind={self.kind!r}, mu={self.mu:g})"
