r"""A dense convex QP, built apart from solving it.

.. math::
    \min_x \tfrac12 x^T H x + g^T x
    \quad\text{s.t.}\quad A x = b,\quad l \le C x \le u

Rows of ``C`` carry labels (``"tau[j2]"``, ``"ddq[j4]"``, ``"user:name[0]"``), so that
the active ones can be reported, and tests can inspect, save and check a problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ShapeError

__all__ = ["QPProblem", "QPSolution"]


@dataclass
class QPProblem:
    """``min 1/2 x'Hx + g'x  s.t.  A x = b,  l <= C x <= u`` (``l``/``u`` may be infinite)."""

    H: np.ndarray
    g: np.ndarray
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    A: np.ndarray | None = None
    b: np.ndarray | None = None
    row_labels: tuple[str, ...] = ()
    var_labels: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        nx = self.g.shape[0]
        if self.H.shape != (nx, nx):
            raise ShapeError(f"H must be {nx} x {nx}, got {self.H.shape}")
        if (
            self.C.ndim != 2
            or self.C.shape[1] != nx
            or self.l.shape != (self.C.shape[0],)
            or self.u.shape != self.l.shape
        ):
            raise ShapeError(
                f"C, l, u must be (k, {nx}), (k,), (k,); got {self.C.shape}, {self.l.shape}, {self.u.shape}"
            )
        if self.A is None:
            self.A = np.zeros((0, nx))
            self.b = np.zeros(0)
        if self.b is None or self.A.shape[1] != nx or self.b.shape != (self.A.shape[0],):
            raise ShapeError(f"A, b must be (k, {nx}), (k,)")

    @property
    def nx(self) -> int:
        return int(self.g.shape[0])

    @property
    def n_in(self) -> int:
        return int(self.C.shape[0])

    @property
    def n_eq(self) -> int:
        return int(self.A.shape[0]) if self.A is not None else 0

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.H @ x + self.g @ x)

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation at ``x`` (0 if feasible)."""
        Cx = self.C @ x
        v = max(float(np.max(self.l - Cx, initial=0.0)), float(np.max(Cx - self.u, initial=0.0)))
        if self.n_eq:
            assert self.A is not None
            assert self.b is not None
            v = max(v, float(np.max(np.abs(self.A @ x - self.b))))
        return v

    def active_rows(self, x: np.ndarray, tol: float = 1e-7) -> tuple[str, ...]:
        """Labels of the inequality rows at a bound (within ``tol`` (1 + |bound|))."""
        Cx = self.C @ x
        with np.errstate(invalid="ignore"):
            at_lo = Cx - self.l <= tol * (1.0 + np.abs(self.l))
            at_hi = self.u - Cx <= tol * (1.0 + np.abs(self.u))
        if not (at_lo.any() or at_hi.any()):
            return ()
        labels = self.row_labels or tuple(f"row{k}" for k in range(self.n_in))
        return tuple(
            [f"{labels[k]}>=" for k in np.flatnonzero(at_lo)] + [f"{labels[k]}<=" for k in np.flatnonzero(at_hi)]
        )

    def save(self, path: str | Path) -> Path:
        """Write the problem to an ``.npz`` file (for bug reports and offline checks)."""
        path = Path(path)
        A = self.A if self.A is not None else np.zeros((0, self.nx))
        b = self.b if self.b is not None else np.zeros(0)
        np.savez(
            path,
            H=self.H,
            g=self.g,
            C=self.C,
            l=self.l,
            u=self.u,
            A=A,
            b=b,
            row_labels=np.array(self.row_labels, dtype=str),
            var_labels=np.array(self.var_labels, dtype=str),
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> QPProblem:
        with np.load(path) as z:
            return cls(
                z["H"],
                z["g"],
                z["C"],
                z["l"],
                z["u"],
                z["A"],
                z["b"],
                tuple(str(s) for s in z["row_labels"]),
                tuple(str(s) for s in z["var_labels"]),
            )


@dataclass
class QPSolution:
    """A solver's answer."""

    x: np.ndarray | None
    found: bool
    status: str
    solve_time: float = 0.0  #: [s]
    iterations: int = 0
    extras: dict = field(default_factory=dict)
