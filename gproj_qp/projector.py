r"""The generalized projector (Liu, Hak, Padois, ICRA 2015, eq. 4, Algorithms 1-2).

For task :math:`i`, every row of the augmented Jacobian :math:`J = [J_1; \dots; J_{n_t}]`
carries a weight (the rows of block ``j`` carry :math:`\alpha_{ij}`). The paper sorts the
rows by decreasing weight, orthonormalises them in that order (skipping dependent rows)
into :math:`B_i` (``r x n``) and forms

.. math::  P_i = I_n - B_i^T \operatorname{diag}(a) B_i .

This module computes the same matrix in its basis-free form. With the distinct positive
weights :math:`a_1 > a_2 > \dots > a_L` (and :math:`a_{L+1} = 0`), :math:`S_l` the span
of the rows of weight :math:`\ge a_l` and :math:`\Pi(S)` the orthogonal projector onto a
span,

.. math::  P_i = I - \sum_l a_l \bigl(\Pi(S_l) - \Pi(S_{l-1})\bigr)
               = I - \sum_l (a_l - a_{l+1})\, \Pi(S_l) .

Why this form (and not a literal Gram-Schmidt over sorted rows):

* It does not depend on any order of the rows, so ties are exactly harmless, and two
  weights that cross give a continuous :math:`P` (at the tie the two nested spans merge
  with coefficient :math:`a_l - a_{l+1} = 0`).
* Every :math:`\Pi(S_l)` is built from the SVD of the *row-normalised* stack (units are
  mixed: rad, m), so rank decisions are invariant to the scaling of any row; a direction
  counts when its singular value exceeds the relative tolerance ``rtol``.
* Optionally (``singular_band``), the projector onto a span is the spectral function
  :math:`V f(\Sigma) V^T` with :math:`f` rising smoothly from 0 at ``rtol`` to 1 at the
  band: :math:`P` is then continuous through singularities too, and strictness is relaxed
  only along directions that the higher tasks can barely act on (singular value below
  the band), by at most that singular value.
* It is symmetric with eigenvalues in [0, 1] by construction, nothing is inverted, the
  basis is never padded (the original C++ padded it to ``n x n``), and rank deficiency is
  normal. On generic full-rank input it equals Algorithms 1-2.
* :class:`StackProjector` shares work between the tasks of a stack: each distinct
  cumulative set of blocks is projected once per cycle, whichever tasks need it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import InputError, RangeError, ShapeError
from .validation import as_matrix, as_vector

__all__ = [
    "DEFAULT_RTOL",
    "DEFAULT_SINGULAR_BAND",
    "DEFAULT_ZERO_TOL",
    "StackProjector",
    "band_factor",
    "generalized_projector",
    "hierarchy_rank",
    "span_projector",
    "task_projectors",
]

#: Relative singular value (rows normalised) at or below which a direction does not count.
DEFAULT_RTOL = 1e-8
#: A row whose norm is below this fraction of its block's largest row norm is a zero row.
DEFAULT_ZERO_TOL = 1e-12
#: Singular band the controllers use by default (see :func:`generalized_projector`).
DEFAULT_SINGULAR_BAND = 1e-3


def _check_rtol(rtol: float) -> float:
    rtol = float(rtol)
    if not (0.0 < rtol < 1.0):
        raise RangeError(f"rtol must be in (0, 1), got {rtol}")
    return rtol


def _check_band(band: float, rtol: float) -> float:
    band = float(band)
    if not (band == 0.0 or rtol < band < 1.0):
        raise RangeError(f"singular_band must be 0 (off) or in (rtol, 1) = ({rtol}, 1), got {band}")
    return band


def band_factor(sigma: np.ndarray, rtol: float, band: float) -> np.ndarray:
    """Weight of a direction with singular value ``sigma`` (rows normalised): 0 at or below
    ``rtol``; with ``band > rtol``, a C1 ramp up to 1 at ``band``; else 1 above ``rtol``."""
    sigma = np.asarray(sigma, dtype=float)
    if band <= rtol:
        return (sigma > rtol).astype(float)
    x = np.clip((sigma - rtol) / (band - rtol), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _normalise_rows(J: np.ndarray, blocks: Sequence[slice], zero_tol: float) -> np.ndarray:
    """Unit rows; rows at or below ``zero_tol`` times their block's longest row are zero."""
    norms = np.sqrt(np.einsum("ij,ij->i", J, J))
    Jn = np.zeros_like(J)
    for sl in blocks:
        nb = norms[sl]
        if nb.size == 0:
            continue
        top = nb.max()
        if not top > 0.0:
            continue
        keep = nb > zero_tol * top
        rows = np.arange(sl.start, sl.stop)[keep]
        Jn[rows] = J[rows] / norms[rows, None]
    return Jn


def row_fade(J: np.ndarray, blocks: Sequence[slice], zero_tol: float, band: float) -> np.ndarray:
    """The fade ``phi`` of every row (m,): with ``band > 0``, a C1 smoothstep of the row's
    length relative to its block's longest row, 0 at ``zero_tol`` and 1 at ``band``.

    A row's priority weight is multiplied by it: a row that vanishes relative to its block
    (an axis a task loses at a singularity, such as the LWR's vertical ee direction at the
    stretched posture) hands its direction over continuously, instead of counting fully
    until it drops under ``zero_tol`` (a torque jump at the singular configuration itself).
    Away from singularities every row's relative length exceeds the band: ``phi = 1``.
    """
    norms = np.sqrt(np.einsum("ij,ij->i", J, J))
    phi = np.zeros(J.shape[0])
    for sl in blocks:
        nb = norms[sl]
        top = nb.max() if nb.size else 0.0
        if not top > 0.0:
            continue
        rho = nb / top
        phi[sl] = band_factor(rho, zero_tol, band) if band > 0.0 else (rho > zero_tol).astype(float)
    return phi


def span_projector(rows: np.ndarray, rtol: float = DEFAULT_RTOL, band: float = 0.0) -> np.ndarray:
    """``Pi = V f(S) V^T``: projector onto the span of (unit or zero) ``rows`` (``k x n``)."""
    n = rows.shape[1]
    if rows.shape[0] == 0:
        return np.zeros((n, n))
    _, s, Vt = np.linalg.svd(rows, full_matrices=False)
    f = band_factor(s, rtol, band)
    return (Vt.T * f) @ Vt


def generalized_projector(
    J: np.ndarray,
    weights: np.ndarray,
    *,
    rtol: float = DEFAULT_RTOL,
    zero_tol: float = DEFAULT_ZERO_TOL,
    singular_band: float = 0.0,
) -> np.ndarray:
    """The generalized projector of one task, eq. 4.

    Args:
        J: augmented Jacobian ``m x n`` (any mix of units; rows are normalised).
        weights: the ``m`` per-row priority weights in [0, 1] (the rows of block ``j``
            carry ``alpha_ij``).
        rtol: relative singular value at or below which a direction of a span does not
            count (the rank tolerance).
        zero_tol: rows shorter than ``zero_tol`` times the longest row of ``J`` are zero.
        singular_band: 0 (the paper's hard rank decision) or a relative singular value
            in (rtol, 1): directions below it count only partly, with a weight rising
            smoothly from 0 at ``rtol`` to 1 at the band (continuity through
            singularities).

    Returns:
        ``P`` (``n x n``), symmetric with eigenvalues in [0, 1].
    """
    J = as_matrix(J, (None, None), "J")
    m, n = J.shape
    w = as_vector(weights, m, "weights")
    if np.any(w < 0.0) or np.any(w > 1.0):
        raise RangeError(f"weights must lie in [0, 1], got min {w.min()} and max {w.max()}")
    rtol = _check_rtol(rtol)
    band = _check_band(singular_band, rtol)
    core = _core_module()
    if core is not None and m > 0:
        P = np.empty((n, n))
        core.generalized_projector(np.ascontiguousarray(J), w, rtol, float(zero_tol), band, P)
        return P
    return _generalized_projector_numpy(J, w, rtol, float(zero_tol), band)


def _core_module():
    from . import core

    return core.load()


def _generalized_projector_numpy(J: np.ndarray, w: np.ndarray, rtol: float, zero_tol: float, band: float) -> np.ndarray:
    m, n = J.shape
    Jn = _normalise_rows(J, [slice(0, m)], zero_tol)
    w = w * row_fade(J, [slice(0, m)], zero_tol, band)
    levels = np.unique(w[w > 0.0])[::-1]  # a_1 > a_2 > ... > a_L
    P = np.eye(n)
    for l, a_l in enumerate(levels):
        c = a_l - (levels[l + 1] if l + 1 < len(levels) else 0.0)
        P -= c * span_projector(Jn[w >= a_l], rtol, band)
    return P


def hierarchy_rank(alpha: np.ndarray) -> np.ndarray:
    """Score of each task in the hierarchy: how much the others yield to it minus how much
    it yields to them (``sum_k alpha_kj - sum_k alpha_jk``, diagonal excluded). In a
    strict ladder of ``nt`` tasks it runs from ``nt - 1`` (top) down by 2 per level."""
    off = alpha - np.diag(np.diag(alpha))
    return off.sum(axis=0) - off.sum(axis=1)


class StackProjector:
    """Every task's generalized projector for a stack, recomputed at each control cycle.

    Args:
        block_sizes: the task dimensions ``m_j``, in stack order.
        n: number of joints (columns of each Jacobian).
        rtol, zero_tol, singular_band: see :func:`generalized_projector` (``zero_tol`` and
            the band's row rule are relative to each block's longest row).
        backend: ``"auto"`` (the compiled core if it is in use, else numpy), ``"native"``
            (require the compiled core) or ``"numpy"``.

    :meth:`compute` checks its inputs (shapes, finiteness, ``alpha`` in [0, 1]);
    :meth:`compute_unchecked` is the controllers' entry, whose inputs are built by the
    package itself. The numpy path caches the plan (which cumulative sets of blocks each
    task needs, with which coefficients) while the priority matrix does not change; the
    compiled kernel plans from ``alpha`` at every call (it costs less than the check).
    """

    def __init__(
        self,
        block_sizes: Sequence[int],
        n: int,
        *,
        rtol: float = DEFAULT_RTOL,
        zero_tol: float = DEFAULT_ZERO_TOL,
        singular_band: float = 0.0,
        backend: str = "auto",
    ) -> None:
        try:
            sizes = [int(s) for s in block_sizes]
        except (TypeError, ValueError) as exc:
            raise InputError(f"block sizes must be positive integers, got {block_sizes!r}") from exc
        if not sizes or any(s <= 0 for s in sizes):
            raise InputError(f"block sizes must be positive integers, got {list(block_sizes)}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) <= 0:
            raise InputError(f"n (the number of joints) must be a positive integer, got {n!r}")
        self.block_sizes = tuple(sizes)
        self.nt = len(sizes)
        self.n = int(n)
        self.m = sum(sizes)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.blocks = [slice(int(offsets[j]), int(offsets[j + 1])) for j in range(self.nt)]
        self.rtol = _check_rtol(rtol)
        self.zero_tol = float(zero_tol)
        if not (0.0 <= self.zero_tol < 1.0):
            raise RangeError(f"zero_tol must be in [0, 1), got {zero_tol}")
        self.singular_band = _check_band(singular_band, self.rtol)
        self._plan_key: bytes | None = None
        self._sets: list[tuple[int, ...]] = []
        self._rows: list[np.ndarray] = []
        self._coef = np.zeros((self.nt, 0))
        self._last_alpha: np.ndarray | None = None
        if backend not in ("auto", "native", "numpy"):
            from .errors import UnknownNameError

            raise UnknownNameError(backend, ("auto", "native", "numpy"), what="projector backend")
        from . import core

        mod = None if backend == "numpy" else core.load()
        if backend == "native" and mod is None:
            from .errors import GprojError

            raise GprojError(f"the compiled projector kernel is not available: {core.status()}")
        if mod is not None and self.nt > 64:
            if backend == "native":
                raise InputError(f"the compiled kernel handles at most 64 tasks, got {self.nt}; use backend='numpy'")
            mod = None
        self._kernel = (
            None
            if mod is None
            else mod.ProjectorKernel(list(sizes), self.n, self.rtol, self.zero_tol, self.singular_band)
        )
        self.backend = "native" if self._kernel is not None else "numpy"

    def _make_plan(self, alpha: np.ndarray) -> None:
        """The distinct cumulative sets and, per task, the coefficient of each set."""
        sets: dict[tuple[int, ...], int] = {}
        entries: list[tuple[int, int, float]] = []
        for i in range(self.nt):
            row = alpha[i]
            levels = np.unique(row[row > 0.0])[::-1]
            for l, a_l in enumerate(levels):
                c = float(a_l - (levels[l + 1] if l + 1 < len(levels) else 0.0))
                key = tuple(int(j) for j in np.flatnonzero(row >= a_l))
                k = sets.setdefault(key, len(sets))
                entries.append((i, k, c))
        self._sets = list(sets)
        self._rows = [
            np.concatenate([np.arange(self.blocks[j].start, self.blocks[j].stop) for j in key]) for key in self._sets
        ]
        coef = np.zeros((self.nt, len(self._sets)))
        for i, k, c in entries:
            coef[i, k] += c
        self._coef = coef

    @property
    def sets(self) -> list[tuple[int, ...]]:
        """The cumulative block sets of the last priority matrix (tuples of block indices),
        each projected once per cycle whichever tasks need it."""
        if self._last_alpha is not None and self._last_alpha.tobytes() != self._plan_key:
            self._make_plan(self._last_alpha)
            self._plan_key = self._last_alpha.tobytes()
        return list(self._sets)

    def check_alpha(self, alpha: Any) -> np.ndarray:
        """``alpha`` as a float ``(nt, nt)`` array with entries in [0, 1], or an error."""
        alpha = as_matrix(alpha, (self.nt, self.nt), "alpha")
        if np.any(alpha < 0.0) or np.any(alpha > 1.0):
            raise RangeError(f"alpha entries must lie in [0, 1], got min {alpha.min()} and max {alpha.max()}")
        return alpha

    def check_jacobian(self, J: Any) -> np.ndarray:
        """``J`` as a finite float ``(m, n)`` array, or an error naming the expected shape."""
        return as_matrix(J, (self.m, self.n), f"J (the {self.nt} stacked task Jacobians, {self.m} rows)")

    def compute(self, J: Any, alpha: Any, out: np.ndarray | None = None) -> np.ndarray:
        """All projectors: an array ``(nt, n, n)`` whose ``[i]`` is ``P_i``.

        ``J`` is the stacked Jacobian (``m x n``), ``alpha`` the ``nt x nt`` priority
        matrix (``alpha[i, j]``: priority of task ``j`` with respect to task ``i``, in
        [0, 1]); ``out``, if given, a C-contiguous float64 ``(nt, n, n)`` array. Wrong
        shapes, non-finite entries or weights outside [0, 1] raise an
        :class:`~gproj_qp.errors.InputError` subclass.
        """
        J = np.ascontiguousarray(self.check_jacobian(J))
        alpha = np.ascontiguousarray(self.check_alpha(alpha))
        if out is not None and not (
            isinstance(out, np.ndarray)
            and out.dtype == np.float64
            and out.shape == (self.nt, self.n, self.n)
            and out.flags.c_contiguous
            and out.flags.writeable
        ):
            raise ShapeError(
                f"out must be a writeable C-contiguous float64 array of shape ({self.nt}, {self.n}, {self.n})"
            )
        return self.compute_unchecked(J, alpha, out)

    def compute_unchecked(self, J: np.ndarray, alpha: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """:meth:`compute` without the checks: for inputs the package built itself (float64
        arrays of the right shapes, ``alpha`` a valid priority matrix)."""
        n = self.n
        if out is None:
            out = np.empty((self.nt, n, n))
        self._last_alpha = alpha
        if self._kernel is not None:
            self._kernel.stack_projectors(J, alpha, out)
            return out
        Jn = _normalise_rows(J, self.blocks, self.zero_tol)
        if self.singular_band > 0.0:
            phi = row_fade(J, self.blocks, self.zero_tol, self.singular_band)
            if np.any((phi > 0.0) & (phi < 1.0)):
                return self._row_projectors(Jn, alpha, phi, out)
        key = alpha.tobytes()
        if key != self._plan_key:
            self._make_plan(alpha)
            self._plan_key = key
        out[:] = np.eye(n)
        if not self._sets:
            return out
        projs = np.stack([span_projector(Jn[rows], self.rtol, self.singular_band) for rows in self._rows])
        out -= (self._coef @ projs.reshape(len(self._sets), n * n)).reshape(self.nt, n, n)
        return out

    def _row_projectors(self, Jn: np.ndarray, alpha: np.ndarray, phi: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Near a singularity (a row fading out): every row of block ``j`` carries the weight
        ``alpha[i, j] * phi[row]``, and ``P_i`` is the basis-free form over rows."""
        blk = np.concatenate([np.full(sl.stop - sl.start, j) for j, sl in enumerate(self.blocks)])
        for i in range(self.nt):
            w = alpha[i, blk] * phi
            levels = np.unique(w[w > 0.0])[::-1]
            P = np.eye(self.n)
            for l, a_l in enumerate(levels):
                c = a_l - (levels[l + 1] if l + 1 < len(levels) else 0.0)
                P -= c * span_projector(Jn[w >= a_l], self.rtol, self.singular_band)
            out[i] = P
        return out

    def block_svd(self, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Singular values ``S`` (m,) and unit right singular vectors ``V`` (m x n) of each
        block's rows (task units, not normalised): the rows of block ``j`` of ``V`` span the
        row space of ``J_j``; a dependent row gets ``S = 0`` and a zero vector."""
        m, n = self.m, self.n
        S = np.zeros(m)
        V = np.zeros((m, n))
        if self._kernel is not None:
            self._kernel.block_svd(np.ascontiguousarray(J, dtype=float), S, V)
            return S, V
        for sl in self.blocks:
            _, s, Vt = np.linalg.svd(J[sl], full_matrices=False)
            keep = s > 1e-14 * (s[0] if s.size else 0.0)
            k = int(np.count_nonzero(keep))
            S[sl.start : sl.start + k] = s[:k]
            V[sl.start : sl.start + k] = Vt[:k]
        return S, V

    def block_nullspaces(self, J: np.ndarray) -> np.ndarray:
        """``N_j = I - Pi(rows of J_j)`` for each block alone (rows normalised as for the
        projectors, hard rank decision at ``rtol``): ``(nt, n, n)``."""
        if self._kernel is not None:
            out = np.empty((self.nt, self.n, self.n))
            self._kernel.block_nullspaces(np.ascontiguousarray(J, dtype=float), out)
            return out
        Jn = _normalise_rows(J, self.blocks, self.zero_tol)
        eye = np.eye(self.n)
        return np.stack([eye - span_projector(Jn[sl], self.rtol) for sl in self.blocks])


def task_projectors(
    jacobians: Sequence[np.ndarray],
    alpha: np.ndarray,
    *,
    rtol: float = DEFAULT_RTOL,
    zero_tol: float = DEFAULT_ZERO_TOL,
    singular_band: float = 0.0,
    backend: str = "auto",
) -> list[np.ndarray]:
    """The generalized projector of every task of a stack.

    Args:
        jacobians: the task Jacobians ``J_j`` (``m_j x n`` each), in stack order.
        alpha: ``nt x nt`` priority matrix; ``alpha[i, j]`` is the priority of task ``j``
            with respect to task ``i`` (1: ``j`` strictly above ``i``; 0: ``j`` has no
            influence on ``i``; ``alpha[i, i]`` = 1 removes task ``i``).
        rtol, zero_tol, singular_band: see :func:`generalized_projector` (``zero_tol`` is
            relative to each block's longest row).
        backend: ``"auto"`` (the native kernel if it could be built, else numpy),
            ``"native"`` or ``"numpy"``.

    Returns:
        ``[P_1, ..., P_nt]``, each ``n x n``.
    """
    if len(jacobians) == 0:
        raise InputError("jacobians must hold at least one task Jacobian")
    mats = [as_matrix(Jj, (None, None), f"jacobians[{j}]") for j, Jj in enumerate(jacobians)]
    n = mats[0].shape[1]
    for j, Jj in enumerate(mats):
        if Jj.shape[1] != n:
            raise ShapeError(
                f"every Jacobian must have {n} columns (the first has {n}); jacobians[{j}] has shape {Jj.shape}"
            )
        if Jj.shape[0] == 0:
            raise ShapeError(f"jacobians[{j}] has no rows")
    sp = StackProjector(
        [Jj.shape[0] for Jj in mats], n, rtol=rtol, zero_tol=zero_tol, singular_band=singular_band, backend=backend
    )
    P = sp.compute(np.vstack(mats), alpha)
    return [P[i].copy() for i in range(sp.nt)]
