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

import ctypes
from collections.abc import Sequence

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
    """Unit rows; rows negligible with respect to their block become exactly zero."""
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
    single = _single_row_projector(m, n, rtol, float(zero_tol), band)
    if single is not None:
        return single(J, w)
    return _generalized_projector_numpy(J, w, rtol, float(zero_tol), band)


def _generalized_projector_numpy(J: np.ndarray, w: np.ndarray, rtol: float, zero_tol: float, band: float) -> np.ndarray:
    m, n = J.shape
    Jn = _normalise_rows(J, [slice(0, m)], zero_tol)
    levels = np.unique(w[w > 0.0])[::-1]  # a_1 > a_2 > ... > a_L
    P = np.eye(n)
    for l, a_l in enumerate(levels):
        c = a_l - (levels[l + 1] if l + 1 < len(levels) else 0.0)
        P -= c * span_projector(Jn[w >= a_l], rtol, band)
    return P


class _SingleProjector:
    """One task's projector through the compiled stack kernel: every row of ``J`` is a
    one-row block and the task's weights are row 0 of the priority matrix."""

    def __init__(self, m: int, n: int, rtol: float, zero_tol: float, band: float) -> None:
        self.sp = StackProjector([1] * m, n, rtol=rtol, zero_tol=zero_tol, singular_band=band, backend="native")
        self.zero_tol = zero_tol
        self.alpha = np.zeros((m, m))
        self.out = np.empty((m, n, n))
        self.J = np.empty((m, n))

    def __call__(self, J: np.ndarray, w: np.ndarray) -> np.ndarray:
        # rows negligible against the longest row of J are zero (the one-block rule of
        # the numpy path); the kernel then normalises each remaining row
        norms = np.sqrt(np.einsum("ij,ij->i", J, J))
        np.multiply(J, (norms > self.zero_tol * norms.max())[:, None], out=self.J)
        self.alpha[0] = w
        self.sp.compute(self.J, self.alpha, self.out)
        return self.out[0].copy()


_SINGLE_CACHE: dict[tuple[int, int, float, float, float], _SingleProjector | None] = {}


def _single_row_projector(m: int, n: int, rtol: float, zero_tol: float, band: float) -> _SingleProjector | None:
    """The cached compiled path for one task's projector, or None (no kernel, m > 64)."""
    key = (m, n, rtol, zero_tol, band)
    if key not in _SINGLE_CACHE:
        from . import native

        ok = 0 < m <= 64 and native.load() is not None
        if len(_SINGLE_CACHE) > 64:
            _SINGLE_CACHE.clear()
        _SINGLE_CACHE[key] = _SingleProjector(m, n, rtol, zero_tol, band) if ok else None
    return _SINGLE_CACHE[key]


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
        rtol, zero_tol, singular_band: see :func:`generalized_projector`.
        backend: ``"auto"`` (native kernel if available, else numpy), ``"native"``, ``"numpy"``.

    The plan (which cumulative sets of blocks each task needs, with which coefficients)
    depends only on the priority matrix and is cached while it does not change; the
    projectors onto the distinct sets are recomputed at every call, once per set.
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
        sizes = [int(s) for s in block_sizes]
        if not sizes or any(s <= 0 for s in sizes):
            raise InputError(f"block sizes must be positive integers, got {list(block_sizes)}")
        self.block_sizes = tuple(sizes)
        self.nt = len(sizes)
        self.n = int(n)
        self.m = sum(sizes)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.blocks = [slice(int(offsets[j]), int(offsets[j + 1])) for j in range(self.nt)]
        self.rtol = _check_rtol(rtol)
        self.zero_tol = float(zero_tol)
        self.singular_band = _check_band(singular_band, self.rtol)
        self._plan_key: bytes | None = None
        self._sets: list[tuple[int, ...]] = []
        self._rows: list[np.ndarray] = []
        self._coef = np.zeros((self.nt, 0))
        self._last_alpha: np.ndarray | None = None
        if backend not in ("auto", "native", "numpy"):
            from .errors import UnknownNameError

            raise UnknownNameError(backend, ("auto", "native", "numpy"), what="projector backend")
        from . import native

        self._lib = None if backend == "numpy" else native.load()
        if backend == "native" and self._lib is None:
            from .errors import GprojError

            raise GprojError(f"the native projector kernel is not available: {native.status()}")
        self.backend = "native" if self._lib is not None else "numpy"
        if self._lib is not None:
            # one prebuilt argument struct per kernel: a call passes one pointer (ctypes
            # converts each argument at ~0.5 us; 15 of them cost more than the maths)
            self._block_start = np.array([sl.start for sl in self.blocks] + [self.m], dtype=np.int32)
            self._work = np.empty(2 * self.m * self.n + self.n * self.n)
            self._rows_work = np.empty(max(sizes), dtype=np.int32)
            self._set_ptr = np.zeros(1, dtype=np.int32)
            self._set_rows = np.zeros(1, dtype=np.int32)
            self._coef_c = np.zeros((self.nt, 1))
            self._args = native.KernelArgs(
                m=self.m,
                n=self.n,
                nblocks=self.nt,
                nsets=0,
                nt=self.nt,
                zero_tol=self.zero_tol,
                rtol=self.rtol,
                band=self.singular_band,
                block_start=self._block_start.ctypes.data,
                work=self._work.ctypes.data,
                rows=self._rows_work.ctypes.data,
            )
            if self.nt > 64:
                raise InputError(f"the native kernel handles at most 64 tasks, got {self.nt}; use backend='numpy'")
            self._iwork = np.zeros(3 * self.nt * self.nt + self.m + self.nt, dtype=np.int32)
            self._dwork = np.zeros(2 * self.nt * self.nt)
            self._args.iwork = self._iwork.ctypes.data
            self._args.dwork = self._dwork.ctypes.data
            self._alpha_ptr: tuple[int, int] = (0, 0)
            self._args_addr = ctypes.addressof(self._args)
            self._fn_stack = self._lib.gproj_stack_projectors_s
            self._fn = self._lib.gproj_projectors_s
            self._fn_null = self._lib.gproj_block_nullspaces_s
            self._J_ptr: tuple[int, int] = (0, 0)  # (id of the last J, its address)
            self._out_ptr: tuple[int, int] = (0, 0)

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
        if self._lib is not None:
            ptr = np.cumsum([0] + [len(r) for r in self._rows])
            self._set_ptr = np.ascontiguousarray(ptr, dtype=np.int32)
            flat = np.concatenate(self._rows) if self._rows else np.zeros(1)
            self._set_rows = np.ascontiguousarray(flat, dtype=np.int32)
            self._coef_c = np.ascontiguousarray(coef, dtype=float)
            a = self._args
            a.nsets = len(self._sets)
            a.set_ptr = self._set_ptr.ctypes.data
            a.set_rows = self._set_rows.ctypes.data
            a.coef = self._coef_c.ctypes.data

    @property
    def sets(self) -> list[tuple[int, ...]]:
        """The cumulative block sets of the last priority matrix (tuples of block indices),
        each projected once per cycle whichever tasks need it."""
        if self._last_alpha is not None and self._last_alpha.tobytes() != self._plan_key:
            self._make_plan(self._last_alpha)
            self._plan_key = self._last_alpha.tobytes()
        return list(self._sets)

    def check_alpha(self, alpha: np.ndarray) -> np.ndarray:
        alpha = as_matrix(alpha, (self.nt, self.nt), "alpha")
        if np.any(alpha < 0.0) or np.any(alpha > 1.0):
            raise RangeError(f"alpha entries must lie in [0, 1], got min {alpha.min()} and max {alpha.max()}")
        return alpha

    def compute(self, J: np.ndarray, alpha: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """All projectors: an array ``(nt, n, n)`` whose ``[i]`` is ``P_i``.

        ``J`` is the stacked Jacobian (``m x n``), ``alpha`` the ``nt x nt`` priority
        matrix (``alpha[i, j]``: priority of task ``j`` with respect to task ``i``). Inputs
        are trusted (validated by the callers); :func:`task_projectors` checks them.
        """
        n = self.n
        if out is None:
            out = np.empty((self.nt, n, n))
        self._last_alpha = alpha
        if self._lib is not None:  # the kernel plans from alpha itself: no Python planning
            self._bind(J, out)
            if not (alpha.flags.c_contiguous and alpha.dtype == np.float64):
                alpha = np.ascontiguousarray(alpha, dtype=float)
            if self._alpha_ptr[0] != id(alpha):
                self._alpha_ptr = (id(alpha), alpha.ctypes.data)
                self._alpha_ref = alpha
                self._args.alpha = self._alpha_ptr[1]
            code = self._fn_stack(self._args_addr)
            if code != 0:  # pragma: no cover - sizes are checked at construction
                raise InputError(f"native projector kernel failed with code {code}")
            return out
        key = alpha.tobytes()
        if key != self._plan_key:
            self._make_plan(alpha)
            self._plan_key = key
        out[:] = np.eye(n)
        if not self._sets:
            return out
        Jn = _normalise_rows(J, self.blocks, self.zero_tol)
        projs = np.stack([span_projector(Jn[rows], self.rtol, self.singular_band) for rows in self._rows])
        out -= (self._coef @ projs.reshape(len(self._sets), n * n)).reshape(self.nt, n, n)
        return out

    def _bind(self, J: np.ndarray, out: np.ndarray) -> None:
        """Point the kernel's arguments at J and out (addresses cached per array object)."""
        if not (J.flags.c_contiguous and J.dtype == np.float64 and J.shape == (self.m, self.n)):
            J = np.ascontiguousarray(J, dtype=float)
            self._J_keep = J
        if not (out.flags.c_contiguous and out.dtype == np.float64 and out.shape == (self.nt, self.n, self.n)):
            raise InputError(f"out must be a C-contiguous float64 array of shape ({self.nt}, {self.n}, {self.n})")
        if self._J_ptr[0] != id(J):
            self._J_ptr = (id(J), J.ctypes.data)
            self._J_ref = J
            self._args.J = self._J_ptr[1]
        if self._out_ptr[0] != id(out):
            self._out_ptr = (id(out), out.ctypes.data)
            self._out_ref = out
            self._args.out = self._out_ptr[1]

    def block_svd(self, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Singular values ``S`` (m,) and unit right singular vectors ``V`` (m x n) of each
        block's rows (task units, not normalised): the rows of block ``j`` of ``V`` span the
        row space of ``J_j``; a dependent row gets ``S = 0`` and a zero vector."""
        m, n = self.m, self.n
        S = np.zeros(m)
        V = np.zeros((m, n))
        if self._lib is not None:
            Jc = J if (J.flags.c_contiguous and J.dtype == np.float64) else np.ascontiguousarray(J, dtype=float)
            self._lib.gproj_block_svd(
                m,
                n,
                Jc.ctypes.data,
                self.nt,
                self._block_start.ctypes.data,
                self._work.ctypes.data,
                S.ctypes.data,
                V.ctypes.data,
            )
            return S, V
        for sl in self.blocks:
            _, s, Vt = np.linalg.svd(J[sl], full_matrices=False)
            keep = s > 1e-14 * (s[0] if s.size else 0.0)
            k = int(np.count_nonzero(keep))
            S[sl.start : sl.start + k] = s[:k]
            V[sl.start : sl.start + k] = Vt[:k]
        return S, V

    def block_nullspaces(self, J: np.ndarray) -> np.ndarray:
        """``N_j = I - Pi(rows of J_j)`` for each block alone, with the same rank
        decisions as the projectors (hard, at ``rtol``): ``(nt, n, n)``."""
        if self._lib is not None:
            out = np.empty((self.nt, self.n, self.n))
            self._bind(J, out)
            self._fn_null(self._args_addr)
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
    alpha = sp.check_alpha(alpha)
    P = sp.compute(np.vstack(mats), alpha)
    return [P[i].copy() for i in range(sp.nt)]
