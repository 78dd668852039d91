r"""The task contract.

A task reads the cycle's :class:`~gproj_qp.state.RobotState` and returns its
:class:`TaskTerms`: error :math:`e` (desired minus actual), its rate :math:`\dot e`,
Jacobian :math:`J` (``m x n``, :math:`\dot x = J \dot q`), drift :math:`\dot J \dot q`
and the target's acceleration. From them, its PD law gives

* a wrench :math:`w = K_p e + K_d \dot e + w_{ff}` (analytical and ``wrench`` backends;
  N and N m, from gains in N/m, N s/m or N m/rad, N m s/rad), and
* a desired task acceleration :math:`a^* = \ddot x_d + K_p^a e + K_d^a \dot e`
  (``dynamics`` formulation; gains in 1/s^2 and 1/s).

Gains are non-negative scalars or symmetric matrices: ``kp`` positive definite, ``kd``
positive semi-definite.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..changes import CHANGES  # bumped by every setter (gproj_qp.changes)
from ..errors import GainError, InputError
from ..validation import readonly

if TYPE_CHECKING:
    from ..state import RobotState

__all__ = ["Gain", "Task", "TaskTerms"]

_UNSET: Any = object()  # an argument of Task.set_gains not given


@dataclass
class TaskTerms:
    """What a task gives a controller at one cycle (task units, world axes)."""

    error: np.ndarray  #: e = desired - actual
    error_rate: np.ndarray  #: de/dt (velocity error)
    jacobian: np.ndarray  #: J, m x n
    drift: np.ndarray | None  #: dJ/dt dq (None unless requested)
    target_acceleration: np.ndarray  #: desired task acceleration (feed-forward)


class Gain:
    """A scalar or a symmetric matrix gain of a ``dim``-dimensional task.

    ``definite=True`` requires positive definiteness (stiffness), else semi-definiteness
    (damping). Scalars are kept as scalars (fast path). Immutable: to change a task's
    gain, assign a new one (``task.kp = Gain(...)`` or ``task.kp = 200.0``).
    """

    __slots__ = ("_frozen", "dim", "is_scalar", "matrix", "name", "value")
    value: float
    matrix: np.ndarray
    is_scalar: bool
    dim: int
    name: str

    def __init__(self, value: Any, dim: int, name: str, *, definite: bool) -> None:
        self.dim = dim
        self.name = name
        if isinstance(value, Gain):
            value = value.matrix if not value.is_scalar else value.value
        arr = None
        if not isinstance(value, (bool, str)):
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                arr = None
        if arr is None:
            raise GainError(f"{name} must be a number or a {dim} x {dim} matrix, got {value!r}")
        if not np.all(np.isfinite(arr)):
            raise GainError(f"{name} must be finite, got {value!r}")
        if arr.ndim == 0:
            g = float(arr)
            if g < 0.0 or (definite and g == 0.0):
                need = "> 0" if definite else ">= 0"
                raise GainError(f"{name} must be {need}, got {g}")
            self.is_scalar = True
            self.value = g
            self.matrix = readonly(np.eye(dim) * g)
            self._frozen = True
            return
        if arr.ndim == 1 and arr.shape == (dim,):
            arr = np.diag(arr)
        if arr.shape != (dim, dim):
            raise GainError(
                f"{name} must be a scalar, {dim} diagonal entries or a {dim} x {dim} matrix, got shape {arr.shape}"
            )
        if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
            raise GainError(f"{name} must be symmetric; got {arr.tolist()}")
        arr = 0.5 * (arr + arr.T)
        eig = np.linalg.eigvalsh(arr)
        if eig.min() < 0.0 or (definite and eig.min() <= 0.0):
            need = "positive definite" if definite else "positive semi-definite"
            raise GainError(f"{name} must be {need}; its smallest eigenvalue is {eig.min():.6g}")
        self.is_scalar = False
        self.value = float("nan")
        self.matrix = readonly(arr)
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        # immutable once built: a controller may have compiled it (replace the task's gain)
        if getattr(self, "_frozen", False):
            raise GainError(f"{self.name} is immutable; assign a new gain to the task instead (task.kp = ...)")
        object.__setattr__(self, name, value)

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.value * x if self.is_scalar else self.matrix @ x

    def __repr__(self) -> str:
        return f"{self.value:g}" if self.is_scalar else f"matrix {self.matrix.tolist()}"


class Task(ABC):
    """Base class of every task.

    Args:
        name: unique name in a stack.
        dim: task dimension ``m``.
        kp, kd: torque-level gains of the wrench law (analytical and ``wrench``).
        accel_kp, accel_kd: acceleration-level gains [1/s^2], [1/s] (``dynamics``);
            ``None`` if the task is only used by torque-level backends.
        weight: weight of the task's objective in the QP backends (scalar or matrix).
        wrench_feedforward: constant feed-forward wrench ``w_ff`` (task units).
        gains: ``"auto"``: instead of kp, kd, accel_kp, accel_kd, gains scaled to the robot at
            its ``q0`` (:meth:`set_auto_gains`) with ``bandwidth`` [rad/s] (default
            :attr:`default_bandwidth`) and ``damping_ratio`` (default 1).
    """

    #: Units of the task coordinates, for plots and reports.
    units: str = ""
    #: Natural frequency [rad/s] of ``gains="auto"`` when no bandwidth is given.
    default_bandwidth: float = 10.0
    #: ``gains="auto"``: smallest mobility of a direction, relative to the largest, scaled
    #: to (see :func:`gproj_qp.gains.auto_gains`).
    auto_mobility_floor: float = 0.05
    #: Sizes of the groups of rows that share a unit (``None``: all rows, one unit; a pose
    #: task: 3 in m and 3 in rad): ``gains="auto"`` floors each group's mobility on its own.
    unit_groups: tuple[int, ...] | None = None

    def __init__(
        self,
        name: str,
        dim: int,
        *,
        kp: Any = None,
        kd: Any = None,
        accel_kp: Any = None,
        accel_kd: Any = None,
        weight: Any = 1.0,
        wrench_feedforward: Any = None,
        gains: str | None = None,
        bandwidth: float | None = None,
        damping_ratio: float = 1.0,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise InputError(f"a task name must be a non-empty string, got {name!r}")
        self.name = name
        self.dim = int(dim)
        self._rev = 0  #: bumped by every setter (gains, targets, see _touch): the compiled cycle notices it
        self._auto_pending: tuple[float | None, float] | None = None
        if gains is not None:
            if gains != "auto":
                raise GainError(f"task {name!r}: gains must be 'auto' or omitted, got {gains!r}")
            given = [
                k for k, v in (("kp", kp), ("kd", kd), ("accel_kp", accel_kp), ("accel_kd", accel_kd)) if v is not None
            ]
            if given:
                raise GainError(
                    f"task {name!r}: gains='auto' computes kp, kd, accel_kp and accel_kd; do not also give {given}"
                )
            self._auto_pending = (bandwidth, damping_ratio)
            kp, kd = 1.0, 0.0  # replaced by _finish_init once the subclass can compute its Jacobian
        elif kp is None or kd is None:
            raise GainError(f"task {name!r}: give both kp and kd (torque-level gains), or gains='auto'")
        elif bandwidth is not None:
            raise GainError(f"task {name!r}: bandwidth is only used with gains='auto'")
        if (accel_kp is None) != (accel_kd is None):
            raise GainError(f"task {name!r}: give both accel_kp and accel_kd, or neither")
        self.kp = kp
        self.kd = kd
        self.accel_kp = accel_kp
        self.accel_kd = accel_kd
        self.weight = weight
        self.wrench_feedforward = wrench_feedforward

    def _finish_init(self, robot: Any) -> None:
        """Called by every task's constructor once it can compute its Jacobian: applies
        ``gains="auto"``."""
        if self._auto_pending is not None:
            bandwidth, zeta = self._auto_pending
            self._auto_pending = None
            self.set_auto_gains(robot, bandwidth=bandwidth, damping_ratio=zeta)

    def set_auto_gains(
        self, robot: Any, *, bandwidth: float | None = None, damping_ratio: float = 1.0, q: Any = None
    ) -> Any:
        """Replace the gains by gains scaled to the robot at ``q`` (default ``q0``): a critically
        damped task of natural frequency ``bandwidth`` [rad/s] (default
        :attr:`default_bandwidth`), see :func:`gproj_qp.gains.auto_gains`. Returns the
        :class:`~gproj_qp.gains.AutoGains`."""
        from ..gains import auto_gains

        g = auto_gains(robot, self, bandwidth=bandwidth, damping_ratio=damping_ratio, q=q)
        self.set_gains(kp=g.kp, kd=g.kd, accel_kp=g.accel_kp, accel_kd=g.accel_kd)
        return g

    def set_gains(
        self, *, kp: Any = _UNSET, kd: Any = _UNSET, accel_kp: Any = _UNSET, accel_kd: Any = _UNSET,
        weight: Any = _UNSET,
    ) -> None:  # fmt: skip
        """Replace several gains (and the weight) at once: each is validated, then the
        controllers using the task check them together as one change (one at a time, a new
        kp with the old kd could be refused), then all are assigned. A refused change leaves
        every one as it was."""
        given = {
            a: v
            for a, v in (("kp", kp), ("kd", kd), ("accel_kp", accel_kp), ("accel_kd", accel_kd), ("weight", weight))
            if v is not _UNSET
        }
        new = {a: self._gain(a, v) for a, v in given.items()}
        pa = new.get("accel_kp", self.accel_kp)
        pd = new.get("accel_kd", self.accel_kd)
        if (pa is None) != (pd is None):
            raise GainError(f"task {self.name!r}: give both accel_kp and accel_kd, or neither")
        self._vet(new)
        for a, v in new.items():
            setattr(self, "_" + a, v)
        if new:
            self._touch()

    def _gain(self, attr: str, value: Any) -> Gain | None:
        """``value`` as the validated gain ``attr`` of this task (None for a missing acceleration gain)."""
        if value is None and attr in ("accel_kp", "accel_kd"):
            return None
        return Gain(value, self.dim, f"task {self.name!r}: {attr}", definite=attr in ("kp", "weight", "accel_kp"))

    def _vet(self, new: dict[str, Any]) -> None:
        """Have every controller using this task check the new values before they are
        assigned (:func:`gproj_qp.gains.vet_task_change`; a GainError leaves the task as it
        was). Nothing to do before a controller is built."""
        if new and self.__dict__.get("_watchers"):
            from ..gains import vet_task_change

            vet_task_change(self, new)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_watchers", None)  # weak references to the controllers: not copied or pickled
        return state

    # Gains and the feed-forward may be replaced between cycles (each assignment is
    # validated and makes a new object, which the compiled cycle notices); a Gain itself
    # is immutable.
    @property
    def kp(self) -> Gain:
        """Stiffness of the wrench law (N/m, N m/rad), positive definite."""
        return self._kp

    @kp.setter
    def kp(self, value: Any) -> None:
        g = Gain(value, self.dim, f"task {self.name!r}: kp", definite=True)
        self._vet({"kp": g})
        self._kp = g
        self._touch()

    @property
    def kd(self) -> Gain:
        """Damping of the wrench law (N s/m, N m s/rad), positive semi-definite."""
        return self._kd

    @kd.setter
    def kd(self, value: Any) -> None:
        g = Gain(value, self.dim, f"task {self.name!r}: kd", definite=False)
        self._vet({"kd": g})
        self._kd = g
        self._touch()

    @property
    def accel_kp(self) -> Gain | None:
        """Stiffness of the acceleration law [1/s^2] (``dynamics``), or None."""
        return self._accel_kp

    @accel_kp.setter
    def accel_kp(self, value: Any) -> None:
        g = self._gain("accel_kp", value)
        self._vet({"accel_kp": g})
        self._accel_kp = g
        self._touch()

    @property
    def accel_kd(self) -> Gain | None:
        """Damping of the acceleration law [1/s] (``dynamics``), or None."""
        return self._accel_kd

    @accel_kd.setter
    def accel_kd(self, value: Any) -> None:
        g = self._gain("accel_kd", value)
        self._vet({"accel_kd": g})
        self._accel_kd = g
        self._touch()

    @property
    def weight(self) -> Gain:
        """Weight of the task's objective in the QP backends (scalar or matrix), positive definite."""
        return self._weight

    @weight.setter
    def weight(self, value: Any) -> None:
        g = Gain(value, self.dim, f"task {self.name!r}: weight", definite=True)
        self._vet({"weight": g})
        self._weight = g
        self._touch()

    @property
    def wrench_feedforward(self) -> np.ndarray | None:
        """Constant feed-forward wrench ``w_ff`` (task units), or None."""
        return self._wrench_feedforward

    @wrench_feedforward.setter
    def wrench_feedforward(self, value: Any) -> None:
        if value is None:
            self._wrench_feedforward = None
        else:
            from ..validation import as_vector

            self._wrench_feedforward = readonly(as_vector(value, self.dim, f"task {self.name!r}: wrench_feedforward"))
        self._touch()

    def _touch(self) -> None:
        """Note that a gain or the target was replaced (every setter calls it, once the new
        value is in place: a cycle running in between, from another thread, sees the old
        value and then this change): the compiled cycle hands this task to the core again
        before its next step."""
        self._rev = getattr(self, "_rev", 0) + 1
        CHANGES[0] += 1

    @abstractmethod
    def compute(self, state: RobotState, t: float, *, with_drift: bool = False) -> TaskTerms:
        """Error, rate, Jacobian (and drift if asked) at the state's configuration."""

    def desired(self, t: float) -> np.ndarray:
        """The target's position at time ``t`` (task units), for logs and plots."""
        raise NotImplementedError

    def wrench(self, terms: TaskTerms) -> np.ndarray:
        """``w = Kp e + Kd de (+ w_ff)`` in task units (N, N m)."""
        if self.kp.is_scalar and self.kd.is_scalar:  # the common case, without method calls
            w = self.kp.value * terms.error + self.kd.value * terms.error_rate
        else:
            w = self.kp @ terms.error + self.kd @ terms.error_rate
        if self.wrench_feedforward is not None:
            w = w + self.wrench_feedforward
        return w

    def acceleration(self, terms: TaskTerms) -> np.ndarray:
        """``a* = xdd_d + Kp^a e + Kd^a de``: desired task acceleration (m/s^2, rad/s^2)."""
        if self.accel_kp is None or self.accel_kd is None:
            raise GainError(
                f"task {self.name!r} has no acceleration gains (accel_kp, accel_kd), which the "
                "'dynamics' formulation needs"
            )
        return terms.target_acceleration + self.accel_kp @ terms.error + self.accel_kd @ terms.error_rate

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"
