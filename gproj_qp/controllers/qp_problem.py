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

__all__ = [
    "QPProblem",
    "QPSolution",
    "active_labels_of",
    "active_rows_of",
    "active_set_solve",
    "conflicting_set",
    "elastic_check",
    "polish",
]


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
    #: why no solution was returned: "budget exceeded", "infeasible", "max iterations", "error"
    failure: str = ""
    #: a sentence saying the same, with the numbers
    reason: str = ""


def active_rows_of(problem: QPProblem, x: np.ndarray) -> np.ndarray:
    """Which rows a solver's answer ``x`` leaves at a finite bound (within ``1e-6 (1 +
    |bound|)``): -1 lower, 1 upper, 2 both (an equality row ``l = u``), 0 free."""
    lo, hi = problem.l, problem.u
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    alo = np.where(fin_lo, np.abs(lo), 0.0)
    ahi = np.where(fin_hi, np.abs(hi), 0.0)
    cx = problem.C @ x
    side = np.zeros(problem.n_in, dtype=int)
    side[fin_hi & (hi - cx <= 1e-6 * (1.0 + ahi))] = 1
    side[fin_lo & (cx - lo <= 1e-6 * (1.0 + alo))] = -1
    side[fin_lo & fin_hi & (lo == hi)] = 2
    return side


def active_set_solve(
    problem: QPProblem, side: np.ndarray, *, passes: int = 4
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The exact optimum of ``problem`` from a guess of its active set: ``(x, side, passes)``
    or None.

    ``side`` marks the rows held at a bound (-1 lower, 1 upper, 2 both, 0 free). The
    optimum with those rows as equalities solves an equality-constrained QP, computed in
    variables scaled to a unit Hessian diagonal through the Schur complement of the
    Hessian's inverse. Rows the exact point violates (by more than ``1e-9 (1 + |bound|)``)
    join the set, rows whose multiplier has the wrong sign leave it, for at most ``passes``
    rounds. When that settles the KKT conditions hold, so ``x`` is the unique optimum of the
    (strictly convex) QP. None if it does not settle or a system is singular. Equality rows
    ``A x = b`` are held throughout (``side`` covers the inequality rows only). The compiled
    core runs the same algorithm.
    """
    H, g, C, lo, hi = problem.H, problem.g, problem.C, problem.l, problem.u
    ni = C.shape[0]
    if ni == 0:
        return None
    n_eq = problem.n_eq
    if n_eq:
        assert problem.A is not None and problem.b is not None
        C = np.vstack([problem.A, C])
        lo = np.concatenate([problem.b, lo])
        hi = np.concatenate([problem.b, hi])
        side = np.concatenate([np.full(n_eq, 2), side])
    D = 1.0 / np.sqrt(np.maximum(np.diagonal(H), 1e-300))
    try:
        L = np.linalg.cholesky(H * np.outer(D, D))
    except np.linalg.LinAlgError:
        return None
    Li = np.linalg.inv(L)
    Hi = Li.T @ Li  # the scaled Hessian's inverse
    Cs = C * D
    y0 = Hi @ -(D * g)
    HiCt = Hi @ Cs.T
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    lo_tol = np.where(fin_lo, lo - 1e-9 * (1.0 + np.where(fin_lo, np.abs(lo), 0.0)), -np.inf)
    hi_tol = np.where(fin_hi, hi + 1e-9 * (1.0 + np.where(fin_hi, np.abs(hi), 0.0)), np.inf)
    side = np.array(side, dtype=int)
    for k in range(1, passes + 1):
        idx = np.flatnonzero(side)
        y = y0
        lam = np.zeros(0)
        sa = side[idx]
        if idx.size:
            b = np.where(sa == -1, lo[idx], hi[idx])
            r = Cs[idx] @ y0 - b
            S = Cs[idx] @ HiCt[:, idx]
            # rows at a bound that depend on others (an unloaded contact point: f_z >= 0 and
            # its four pyramid rows on three forces) leave the optimum unique and its
            # multipliers not: a pivoted factorisation's (near-)zero pivots name them, and they
            # are set free (they hold with the others; a violated one rejoins below)
            dep = _dependent_rows(S)
            dep = dep[idx[dep] >= n_eq]
            if dep.size:
                side[idx[dep]] = 0
                idx = np.flatnonzero(side)
                sa = side[idx]
                b = np.where(sa == -1, lo[idx], hi[idx])
                r = Cs[idx] @ y0 - b
                S = Cs[idx] @ HiCt[:, idx]
            try:
                lam = np.linalg.solve(S, r)
            except np.linalg.LinAlgError:
                return None
            if not (np.linalg.norm(S @ lam - r) <= 1e-9 * (1.0 + np.linalg.norm(r))) or not np.all(np.isfinite(lam)):
                return None
            y = y0 - HiCt[:, idx] @ lam
        xp = D * y
        cp = C @ xp
        changed = False
        if idx.size:
            tol_lam = 1e-9 * (1.0 + np.max(np.abs(lam)))
            wrong = ((sa == -1) & (lam > tol_lam)) | ((sa == 1) & (lam < -tol_lam))
            if wrong.any():
                side[idx[wrong]] = 0
                changed = True
        free = side == 0
        below = free & (cp < lo_tol)
        above = free & (cp > hi_tol)
        if below.any() or above.any():
            side[below] = -1
            side[above] = 1
            changed = True
        if not changed:
            return (xp, side[n_eq:], k) if np.all(np.isfinite(xp)) else None
    return None


#: whether _dependent_rows may use the compiled core's (tests set False to run the numpy one)
_core_rows = True


def _dependent_rows(S: np.ndarray, rel: float = 1e-10) -> np.ndarray:
    """The rows of a positive semi-definite ``S`` that depend on the others: those left when
    a Cholesky factorisation pivoting on the largest remaining diagonal (Eigen's LDLT, the
    compiled core's) meets pivots at or below ``rel`` times its first."""
    A = np.array(S, dtype=float)
    n = A.shape[0]
    if _core_rows:  # the same test in the compiled core (a numpy loop costs ~0.3 ms a call)
        from .. import core

        fast = core.dependent_rows(A, rel)
        if fast is not None:
            return fast
    try:  # the common case, no dependent row: one factorisation says so
        dL = np.diagonal(np.linalg.cholesky(A))
        if n == 0 or float(dL.min()) ** 2 > 10.0 * rel * float(np.max(np.abs(np.diagonal(A)))):
            return np.zeros(0, dtype=int)
    except np.linalg.LinAlgError:
        pass
    perm = np.arange(n)
    d0 = 0.0
    for k in range(n):
        j = k + int(np.argmax(np.abs(np.diagonal(A)[k:])))
        if j != k:
            A[[k, j]] = A[[j, k]]
            A[:, [k, j]] = A[:, [j, k]]
            perm[[k, j]] = perm[[j, k]]
        d = A[k, k]
        if k == 0:
            d0 = abs(d)
        if abs(d) <= rel * d0:
            return np.sort(perm[k:])
        col = A[k + 1 :, k] / d
        A[k + 1 :, k + 1 :] -= np.outer(col, A[k, k + 1 :])
    return np.zeros(0, dtype=int)


def polish(problem: QPProblem, x: np.ndarray, *, passes: int = 4) -> np.ndarray | None:
    """The exact optimum on the active set of a solver's answer ``x`` (accurate only to the
    solver's tolerance), or None (the caller then keeps ``x``): :func:`active_set_solve`
    started from the rows ``x`` leaves at a bound."""
    out = active_set_solve(problem, active_rows_of(problem, x), passes=passes)
    return None if out is None else out[0]


def elastic_check(
    problem: QPProblem, *, deadline: float | None = None, max_iter: int = 200
) -> tuple[bool | None, np.ndarray]:
    """Whether the constraints of ``problem`` can hold at once: ``(infeasible, violation)``.

    Solves the elastic problem ``min 1/2 ||s||^2 + mu/2 ||x||^2`` subject to
    ``l <= C x + s <= u`` (rows of ``C`` scaled to unit norm, ``mu = 1e-12``; tolerance
    1e-8 in those units), which is
    always feasible. The constraints conflict when the least-squares violation ``s`` is
    not zero: ``infeasible`` is True when ``max |s|`` exceeds ``1e-6 (1 + |bound|)`` on
    some row, False when it does not, None when the check ran out of time or did not
    converge. ``violation`` is ``s`` in the rows' own units (0 where they hold). The
    compiled core runs the same check.
    """
    import time

    import proxsuite

    px = proxsuite.proxqp
    C, lo, hi = problem.C, problem.l, problem.u
    ni, nx = C.shape
    if ni == 0:
        return False, np.zeros(0)
    norms = np.sqrt(np.einsum("ij,ij->i", C, C))
    scale = np.where(norms > 0.0, norms, 1.0)
    Cn = C / scale[:, None]
    ln, un = lo / scale, hi / scale
    H = np.diag(np.concatenate([np.full(nx, 1e-12), np.ones(ni)]))
    Ce = np.hstack([Cn, np.eye(ni)])
    qp = px.dense.QP(nx + ni, 0, ni)
    st = qp.settings
    st.eps_abs = 1e-8
    st.eps_rel = 0.0
    st.max_iter_in = 20
    st.verbose = False
    st.initial_guess = px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    qp.init(H, np.zeros(nx + ni), None, None, Ce, ln, un)
    outer = 0
    while True:
        st.max_iter = 1
        qp.solve()
        info = qp.results.info
        outer += int(info.iter_ext)
        if info.status == px.PROXQP_SOLVED:
            break
        if info.status != px.PROXQP_MAX_ITER_REACHED or outer >= max_iter or int(info.iter_ext) == 0:
            return None, np.zeros(ni)
        if deadline is not None and time.perf_counter() > deadline:
            return None, np.zeros(ni)
    sv = np.array(qp.results.x[nx:], dtype=float)
    bound = np.maximum(np.where(np.isfinite(ln), np.abs(ln), 0.0), np.where(np.isfinite(un), np.abs(un), 0.0))
    bad = np.abs(sv) > 1e-6 * (1.0 + bound)
    return bool(np.any(bad)), np.where(bad, sv * scale, 0.0)


def conflicting_set(problem: QPProblem, *, max_iter: int = 400) -> list[tuple[int, int]] | None:
    """A smallest set of constraint rows of ``problem`` that cannot hold together (an
    irreducible infeasible subset: drop any one of them and the others can hold), as
    ``[(row, side), ...]`` with ``side`` -1 for the row's lower bound, 1 for its upper; None
    when the constraints can all hold (or the check does not converge).

    The deletion filter: starting from every row with a finite bound, each row is dropped
    for good when the rows left still conflict (:func:`elastic_check` decides). It costs one
    elastic check per row: for a diagnosis after a failure, not inside a control cycle.
    """
    rows = [k for k in range(problem.n_in) if np.isfinite(problem.l[k]) or np.isfinite(problem.u[k])]

    def check(sel: list[int]) -> tuple[bool | None, np.ndarray]:
        sub = QPProblem(np.eye(problem.nx), np.zeros(problem.nx), problem.C[sel], problem.l[sel], problem.u[sel])
        return elastic_check(sub, max_iter=max_iter)

    infeasible, _ = check(rows)
    if not infeasible:
        return None
    keep = list(rows)
    for r in rows:
        trial = [k for k in keep if k != r]
        if trial and check(trial)[0]:
            keep = trial
    infeasible, violation = check(keep)
    if not infeasible:  # pragma: no cover - the filter only keeps conflicting sets
        return None
    out = []
    for k in keep:
        v = violation[keep.index(k)]
        side = (-1 if v > 0.0 else 1) if v != 0.0 else (1 if np.isfinite(problem.u[k]) else -1)
        out.append((k, side))
    return out


def active_labels_of(labels: tuple[str, ...], flags: np.ndarray) -> tuple[str, ...]:
    """Labels of a compiled QP's active rows, on either base (``flags``: -1 lower, 1 upper,
    2 both, per row of ``labels``)."""
    lo = [f"{labels[k]}>=" for k in np.flatnonzero((flags == -1) | (flags == 2))]
    hi = [f"{labels[k]}<=" for k in np.flatnonzero(flags >= 1)]
    return tuple(lo + hi)
