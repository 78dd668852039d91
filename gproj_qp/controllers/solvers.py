"""QP solvers behind one interface: the core's dual active-set solver (default), ProxQP,
any qpsolvers backend, casadi conic.

Names:

* ``"gi"`` -- the compiled core's dual active-set solver (Goldfarb-Idnani), the one every
  compiled cycle solves with: exact (the optimum of its active set), a certificate of
  infeasibility naming the rows that conflict, and the clock read at every step, so a
  solve stops within one step (microseconds) of its deadline. The default where the core
  is installed; without it, ``"quadprog"`` (the same method, no deadline inside a solve);
* ``"proxqp"`` -- proxsuite's dense ProxQP, the QP object kept across cycles and warm
  started from the previous solution;
* any name in ``qpsolvers.available_solvers`` (``"daqp"``, ``"quadprog"``, ``"osqp"``...),
  optionally written ``"qpsolvers:<name>"``;
* ``"casadi:<plugin>"`` -- casadi's ``conic`` interface (``casadi:qpoases``,
  ``casadi:osqp``, ...), an independent implementation used as an oracle.

Tolerances are always set explicitly (ProxQP's default ``eps_abs`` is 1e-3).

Every solver has a hard iteration cap and honours a wall-clock ``deadline``
(``time.perf_counter()`` value) passed by the controller: ``"gi"`` reads the clock at every
step; ProxQP runs its iterations in
batches and stops between two of them once the deadline has passed (a warm solve converges
within the first batch); the qpsolvers backends get a time limit where their solver has
one, and a result that arrives after the deadline is reported as such. A solve that
stops unconverged returns ``found=False`` with ``failure`` (``"budget exceeded"``,
``"infeasible"``, ``"max iterations"``, ``"error"``) and a ``reason`` sentence.
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..errors import SolverNotFoundError
from .qp_problem import QPProblem, QPSolution

__all__ = [
    "CasadiSolver",
    "DualActiveSetSolver",
    "ProxQPSolver",
    "QPSolver",
    "QpsolversSolver",
    "available_solvers",
    "default_solver",
    "make_solver",
]

logger = logging.getLogger(__name__)

#: Absolute tolerance used by default for every solver.
DEFAULT_EPS = 1e-9

_CASADI_PLUGINS = ("qpoases", "osqp", "qrqp", "highs", "proxqp", "daqp", "hpipm")


def _casadi_plugins() -> list[str]:
    try:
        import casadi
    except ImportError:  # pragma: no cover - casadi is a dependency
        return []
    out = []
    for p in _CASADI_PLUGINS:
        try:
            if casadi.has_conic(p):
                out.append(p)
        except Exception:  # pragma: no cover - a broken plugin is simply not offered
            continue
    return out


def default_solver() -> str:
    """The solver a controller uses unless told: ``"gi"`` where the compiled core is
    installed, else ``"quadprog"``."""
    from .. import core

    return "gi" if core.available() else "quadprog"


def available_solvers() -> list[str]:
    """Every solver name that :func:`make_solver` accepts on this machine."""
    import qpsolvers

    from .. import core

    names = (["gi"] if core.available() else []) + ["proxqp"]
    names += [s for s in qpsolvers.available_solvers if s != "proxqp"]
    names += ["qpsolvers:proxqp"] if "proxqp" in qpsolvers.available_solvers else []
    names += [f"casadi:{p}" for p in _casadi_plugins()]
    return names


def make_solver(name: str, *, eps: float = DEFAULT_EPS, max_iter: int = 200) -> QPSolver:
    """A solver by name; an unknown name raises an error listing the installed ones.

    ``max_iter`` caps ProxQP's outer iterations of a cold solve (a warm solve gets a
    quarter of them) and the iterations of the qpsolvers backends that take a cap."""
    return _make_solver(name, eps=eps, max_iter=max_iter)


def _make_solver(name: str, *, eps: float, max_iter: int) -> QPSolver:
    if not isinstance(name, str):
        raise SolverNotFoundError(repr(name), available_solvers())
    if name == "gi":
        from .. import core

        if not core.available():
            from ..errors import InputError

            raise InputError(f"the solver 'gi' is the compiled core's, which cannot run here: {core.status()}")
        return DualActiveSetSolver()
    if name == "proxqp":
        return ProxQPSolver(eps=eps, max_iter=max_iter, warm_max_iter=max(1, max_iter // 4))
    if name.startswith("casadi:"):
        plugin = name.split(":", 1)[1]
        if plugin not in _casadi_plugins():
            raise SolverNotFoundError(name, available_solvers())
        return CasadiSolver(plugin, eps=eps, max_iter=max_iter)
    import qpsolvers

    inner = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
    if inner not in qpsolvers.available_solvers:
        raise SolverNotFoundError(name, available_solvers())
    return QpsolversSolver(inner, eps=eps, max_iter=max_iter)


class QPSolver(ABC):
    """Solves :class:`QPProblem` instances; may keep state (warm starts) between calls."""

    name = "solver"

    @abstractmethod
    def solve(self, problem: QPProblem, x0: np.ndarray | None = None, *, deadline: float | None = None) -> QPSolution:
        """Solve; never raises for a solver failure (``found=False`` instead). ``deadline``:
        the ``time.perf_counter()`` value by which the solve must stop (None: no limit)."""

    def reset(self) -> None:  # noqa: B027 - stateless solvers need not override it
        """Forget warm-start data."""


def _diagonal_blocks(H: np.ndarray) -> list[tuple[int, int]]:
    """The diagonal blocks (start, size) of H's pattern: the finest split with no entry
    coupling two blocks."""
    nx = H.shape[0]
    nz = H != 0.0
    # last[i]: the largest column with an entry in rows 0..i (the block of row i ends at or
    # after it); a block ends at i where no row up to i reaches past i
    reach = np.maximum.accumulate(np.where(nz.any(axis=1), nx - 1 - np.argmax(nz[:, ::-1], axis=1), 0))
    ends = np.flatnonzero(reach <= np.arange(nx))
    out, start = [], 0
    for e in ends:
        out.append((start, int(e) + 1 - start))
        start = int(e) + 1
    return out


class DualActiveSetSolver(QPSolver):
    """The compiled core's dual active-set solver (``gproj_qp._core.DenseQP``, the solver of
    every compiled cycle): Goldfarb and Idnani's method on H's diagonal blocks, from the
    unconstrained optimum. Each step is O(nx^2) and reads the clock: a solve stops within a
    step of its deadline. An infeasible problem is certified, with the rows that conflict
    (``failure="infeasible"``). No warm start here: the controllers try the previous
    cycle's active set before calling a solver.

    Args:
        max_iter: cap on the method's steps (0: ``10 (nx + rows) + 50``); a safeguard, the
            method ends in finitely many.
    """

    name = "gi"
    #: infeasibility is certified, never guessed: the controllers need no elastic check
    certifies_infeasibility = True

    def __init__(self, *, max_iter: int = 0) -> None:
        from .. import core

        self._mod = core.require()
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            from ..errors import InputError

            raise InputError(f"DualActiveSetSolver: max_iter must be an integer >= 0, got {max_iter!r}")
        self.max_iter = int(max_iter)
        self._qps: dict[tuple, Any] = {}

    def reset(self) -> None:
        self._qps = {}  # (a copy of this solver shares nothing after its reset)

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None, *, deadline: float | None = None) -> QPSolution:
        t0 = time.perf_counter()
        blocks = _diagonal_blocks(problem.H)
        key = (problem.nx, problem.n_eq, problem.n_in, tuple(blocks))
        qp = self._qps.get(key)
        if qp is None:
            if len(self._qps) > 16:
                self._qps.clear()
            qp = self._qps[key] = self._mod.DenseQP(problem.nx, problem.n_eq, problem.n_in, blocks)
        A = problem.A if problem.A is not None else np.zeros((0, problem.nx))
        b = problem.b if problem.b is not None else np.zeros(0)
        budget = -1.0 if deadline is None else max(deadline - time.perf_counter(), 1e-9)
        c = np.ascontiguousarray
        code = qp.solve(
            c(problem.H), c(problem.g), c(A), c(b), c(problem.C), c(problem.l), c(problem.u), budget, self.max_iter
        )
        names = {0: "solved", 1: "out of time", 2: "step cap", 3: "infeasible", 4: "not convex"}
        found = code == 0
        sol = QPSolution(qp.x if found else None, found, names[code], time.perf_counter() - t0, qp.iterations)
        if not found:
            if code == 1:
                sol.failure = "budget exceeded"
                sol.reason = f"out of the cycle's time budget after {qp.iterations} steps (not converged)"
            elif code == 3:
                labels = problem.row_labels or ()
                ne = problem.n_eq

                def label(k: int) -> str:
                    if k < ne:
                        return f"equality {k}"
                    return labels[k - ne] if k - ne < len(labels) else f"row{k - ne}"

                sol.failure = "infeasible"
                sol.reason = "the constraints cannot all hold: " + ", ".join(label(k) for k in qp.conflict)
                sol.extras["conflict"] = tuple(qp.conflict)
            elif code == 4:
                sol.failure = "error"
                sol.reason = "the QP's Hessian is not positive definite (or not finite)"
            else:
                sol.failure = "max iterations"
                sol.reason = f"no convergence within {qp.iterations} steps"
        return sol


#: ProxQP's tolerance on its primal and dual infeasibility certificates (its default: 1e-4)
INFEASIBILITY_EPS = 1e-8


class ProxQPSolver(QPSolver):
    """Dense ProxQP, re-initialised only when the problem's dimensions change, warm
    started from the previous solution; a failed solve resets it.

    Args:
        eps: absolute tolerance (``eps_rel`` is 0).
        max_iter: outer iterations of a cold solve (ProxQP's ``max_iter``).
        warm_max_iter: outer iterations of a warm solve before the cold retry.
        max_iter_in: inner iterations per outer iteration (ProxQP's ``max_iter_in``,
            whose default 1500 let one failing solve run 300 000 iterations).
        chunk_iter: outer iterations of the first batch of a solve before the time per outer
            iteration has been measured; after that a batch is as many outer iterations as
            the time left fits (measured, with a margin), the deadline checked between
            batches. Each call into ProxQP restarts its inner tolerance schedule: batches of
            one iteration (what this solver did first) made a warm solve of the G1's
            ``wrench`` QP take 91 outer iterations where one call takes 3 to 6.
        min_outer: outer iterations a solve always gets before the deadline can stop it (a
            pause of the machine then does not fail a solve that converges in a few).
    """

    name = "proxqp"

    def __init__(
        self,
        *,
        eps: float = DEFAULT_EPS,
        max_iter: int = 200,
        warm_max_iter: int = 50,
        max_iter_in: int = 20,
        chunk_iter: int = 1,
        min_outer: int = 3,
        update_preconditioner: bool = False,
    ) -> None:
        import proxsuite

        self._px = proxsuite.proxqp
        self.eps = float(eps)
        for label, v in (("max_iter", max_iter), ("warm_max_iter", warm_max_iter), ("max_iter_in", max_iter_in),
                         ("chunk_iter", chunk_iter)):  # fmt: skip
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                from ..errors import InputError

                raise InputError(f"ProxQPSolver: {label} must be a positive integer, got {v!r}")
        self.max_iter = int(max_iter)
        self.warm_max_iter = int(warm_max_iter)
        self.max_iter_in = int(max_iter_in)
        self.chunk_iter = int(chunk_iter)
        self.min_outer = max(0, int(min_outer))
        # consecutive cycles give close problems: the equilibration of the last cold start
        # is kept (recomputing it costs ~5x the warm solve); if it has gone stale and the
        # warm solve stalls, the cold retry recomputes it
        self.update_preconditioner = bool(update_preconditioner)
        self._qp: Any = None
        self._dims: tuple[int, int, int] | None = None
        #: the time of one outer iteration [s]: the largest measured, decaying by 10 % a solve
        self.outer_time: float | None = None

    def reset(self) -> None:
        self._qp = None
        self._dims = None

    def _new(self, p: QPProblem) -> Any:
        qp = self._px.dense.QP(p.nx, p.n_eq, p.n_in)
        s = qp.settings
        s.eps_abs = self.eps
        s.eps_rel = 0.0
        # the infeasibility certificates' tolerance (ProxQP's default 1e-4 declared a
        # feasible whole-body QP of the G1, forces of hundreds of N, primal infeasible after 8
        # iterations; at 1e-8 it solves in 11): infeasibility is then declared later, and
        # the elastic check names the conflicting rows
        s.eps_primal_inf = INFEASIBILITY_EPS
        s.eps_dual_inf = INFEASIBILITY_EPS
        s.max_iter = self.max_iter
        s.max_iter_in = self.max_iter_in
        s.verbose = False
        s.initial_guess = self._px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(p.H, p.g, p.A if p.n_eq else None, p.b if p.n_eq else None, p.C, p.l, p.u)
        return qp

    def _batch(self, left: int, outer: int, deadline: float | None) -> int:
        """The outer iterations of the next call: all that are left without a deadline; with
        one, as many as the time left fits at the measured time per outer iteration (80 %
        of it, at least ``min_outer`` in all), ``chunk_iter`` while that time is unknown."""
        if deadline is None:
            return left
        if self.outer_time is None:
            return min(left, max(self.chunk_iter, self.min_outer - outer, 1))
        fits = int(0.8 * (deadline - time.perf_counter()) / self.outer_time)
        return min(left, max(fits, self.min_outer - outer, 1))

    def _run(self, max_outer: int, deadline: float | None) -> tuple[Any, int, bool]:
        """Solve in as few calls as the deadline allows until solved, ``max_outer`` or the
        deadline: (ProxQP status, iterations, whether the deadline stopped it)."""
        qp = self._qp
        max_it = self._px.PROXQP_MAX_ITER_REACHED
        outer = iters = 0
        clock = time.perf_counter
        while True:
            qp.settings.max_iter = self._batch(max_outer - outer, outer, deadline)
            t0 = clock()
            qp.solve()
            dt = clock() - t0
            info = qp.results.info
            done = int(info.iter_ext)
            iters += int(info.iter)
            outer += done
            if done > 0:
                per = dt / done
                self.outer_time = per if self.outer_time is None else max(per, 0.9 * self.outer_time)
            if info.status != max_it:
                return info.status, iters, False
            if outer >= max_outer or done == 0:
                return info.status, iters, False
            # the deadline stops a solve only after its first min_outer iterations, so that
            # a pause of the machine does not fail a solve that would converge in a few
            if outer >= self.min_outer and deadline is not None and clock() > deadline:
                return info.status, iters, True

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None, *, deadline: float | None = None) -> QPSolution:
        t0 = time.perf_counter()
        dims = (problem.nx, problem.n_eq, problem.n_in)
        warm = self._qp is not None and dims == self._dims
        iterations = 0
        timed_out = False
        status = None
        if warm:
            # warm start from the previous cycle's solution (closed-loop solves take <= 10
            # iterations); if the problem moved too far for it (warm_max_iter), solve again
            # from scratch (max_iter), time permitting
            self._qp.update(
                update_preconditioner=self.update_preconditioner,
                H=problem.H,
                g=problem.g,
                A=problem.A if problem.n_eq else None,
                b=problem.b if problem.n_eq else None,
                C=problem.C,
                l=problem.l,
                u=problem.u,
            )
            status, iterations, timed_out = self._run(self.warm_max_iter, deadline)
            if status == self._px.PROXQP_SOLVED:
                return self._result(t0, iterations)
            timed_out = timed_out or (deadline is not None and time.perf_counter() > deadline)
        # a cold start (equilibration and a first factorization: a few hundred microseconds on
        # a hard problem) only if most of the time is left
        if deadline is not None and not timed_out and time.perf_counter() > t0 + 0.33 * (deadline - t0):
            timed_out = warm
        if not timed_out:
            self._qp = self._new(problem)
            self._dims = dims
            status, it, timed_out = self._run(self.max_iter, deadline)
            iterations += it
        result = self._result(t0, iterations, timed_out=timed_out)
        if not result.found and result.failure != "budget exceeded":
            self.reset()  # a failed solve must not poison the next warm start
        # a solve stopped by the budget keeps its iterate: the next cycle's solve continues
        # from it (warm), instead of starting a cold solve it could not finish either
        result.extras["retried_cold"] = warm
        return result

    def _result(self, t0: float, iterations: int, *, timed_out: bool = False) -> QPSolution:
        res = self._qp.results
        status = res.info.status
        found = status == self._px.PROXQP_SOLVED
        x = np.array(res.x, dtype=float) if found else None
        name = str(status).split(".")[-1]
        sol = QPSolution(
            x,
            found,
            name,
            time.perf_counter() - t0,
            iterations,
            {"pri_res": float(res.info.pri_res), "dua_res": float(res.info.dua_res)},
        )
        if not found:
            if timed_out:
                sol.failure = "budget exceeded"
                sol.reason = f"out of the cycle's time budget after {iterations} iterations (not converged)"
            elif status in (self._px.PROXQP_PRIMAL_INFEASIBLE, self._px.PROXQP_DUAL_INFEASIBLE):
                sol.failure = "infeasible"
                sol.reason = f"the problem is infeasible ({name})"
            else:
                sol.failure = "max iterations"
                sol.reason = f"no convergence within {iterations} iterations"
        return sol


class QpsolversSolver(QPSolver):
    """Any solver of the qpsolvers package (``G x <= h`` form built from ``l <= C x <= u``)."""

    def __init__(self, solver: str, *, eps: float = DEFAULT_EPS, max_iter: int = 200) -> None:
        self.solver = solver
        self.name = solver
        self.eps = float(eps)
        self.max_iter = int(max_iter)

    def _settings(self, time_left: float | None) -> dict[str, Any]:
        """Tolerances, iteration caps and (where the solver has one) a time limit [s]."""
        e = self.eps
        k = self.max_iter
        out: dict[str, Any] = {
            "proxqp": {"eps_abs": e, "eps_rel": 0.0, "max_iter": k, "max_iter_in": 20},
            "osqp": {"eps_abs": e, "eps_rel": 0.0, "polish": True, "max_iter": 100 * k, "verbose": False},
            "clarabel": {"tol_feas": e, "tol_gap_abs": e, "tol_gap_rel": e, "max_iter": k},
            "daqp": {"primal_tol": e, "iter_limit": 10 * k},
            "highs": {"primal_feasibility_tolerance": e, "dual_feasibility_tolerance": e},
        }.get(self.solver, {})
        if time_left is not None:
            t = max(time_left, 1e-6)
            if self.solver in ("osqp", "clarabel", "highs"):
                out["time_limit"] = t
        return out

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None, *, deadline: float | None = None) -> QPSolution:
        import qpsolvers

        t0 = time.perf_counter()
        time_left = None if deadline is None else deadline - t0
        hi = np.isfinite(problem.u)
        lo = np.isfinite(problem.l)
        G = np.vstack([problem.C[hi], -problem.C[lo]])
        h = np.concatenate([problem.u[hi], -problem.l[lo]])
        qp = qpsolvers.Problem(
            problem.H,
            problem.g,
            G if G.shape[0] else None,
            h if G.shape[0] else None,
            problem.A if problem.n_eq else None,
            problem.b if problem.n_eq else None,
        )
        try:
            sol = qpsolvers.solve_problem(qp, solver=self.solver, initvals=x0, **self._settings(time_left))
        except Exception as exc:  # solver libraries raise their own types
            out = QPSolution(None, False, f"error: {exc}", time.perf_counter() - t0)
            out.failure, out.reason = "error", f"{self.solver} raised {type(exc).__name__}: {exc}"
            return out
        found = bool(sol.found) and sol.x is not None and bool(np.all(np.isfinite(sol.x)))
        out = QPSolution(
            np.array(sol.x) if found else None, found, "solved" if found else "failed", time.perf_counter() - t0
        )
        if not found:
            late = deadline is not None and time.perf_counter() > deadline
            out.failure = "budget exceeded" if late else "max iterations"
            out.reason = f"{self.solver} found no solution" + (" within the cycle's time budget" if late else "")
        return out


class CasadiSolver(QPSolver):
    """casadi ``conic`` with a given plugin; the solver function is rebuilt on a size change."""

    def __init__(self, plugin: str, *, eps: float = DEFAULT_EPS, max_iter: int = 200) -> None:
        import casadi

        self._ca = casadi
        self.plugin = plugin
        self.name = f"casadi:{plugin}"
        self.eps = float(eps)
        self.max_iter = int(max_iter)
        self._fn: Any = None
        self._dims: tuple[int, int] | None = None

    def _options(self) -> dict[str, Any]:
        e = self.eps
        opts: dict[str, Any] = {"error_on_fail": False}
        if self.plugin == "qpoases":
            opts.update({"printLevel": "none", "sparse": False, "terminationTolerance": e, "nWSR": 50 * self.max_iter})
        elif self.plugin == "osqp":
            opts["osqp"] = {
                "eps_abs": e,
                "eps_rel": 0.0,
                "verbose": False,
                "polish": True,
                "max_iter": 100 * self.max_iter,
            }
        elif self.plugin == "qrqp":
            opts.update(
                {
                    "print_iter": False,
                    "print_header": False,
                    "print_info": False,
                    "constr_viol_tol": e,
                    "dual_inf_tol": e,
                }
            )
        elif self.plugin == "highs":
            opts["highs"] = {"output_flag": False, "primal_feasibility_tolerance": e, "dual_feasibility_tolerance": e}
        return opts

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None, *, deadline: float | None = None) -> QPSolution:
        ca = self._ca
        t0 = time.perf_counter()
        nx, nc = problem.nx, problem.n_in + problem.n_eq
        if self._fn is None or self._dims != (nx, nc):
            spec = {"h": ca.Sparsity.dense(nx, nx), "a": ca.Sparsity.dense(nc, nx)}
            self._fn = ca.conic("gproj_qp", self.plugin, spec, self._options())
            self._dims = (nx, nc)
        assert problem.A is not None
        assert problem.b is not None
        a = np.vstack([problem.C, problem.A])
        big = 1e20
        lba = np.concatenate([np.maximum(problem.l, -big), problem.b])
        uba = np.concatenate([np.minimum(problem.u, big), problem.b])
        args: dict[str, Any] = {"h": problem.H, "g": problem.g, "a": a, "lba": lba, "uba": uba}
        if x0 is not None:
            args["x0"] = x0
        out = self._fn(**args)
        stats = self._fn.stats()
        x = np.array(out["x"], dtype=float).ravel()
        found = bool(stats.get("success", False)) and bool(np.all(np.isfinite(x)))
        out = QPSolution(
            x if found else None,
            found,
            str(stats.get("return_status", "")),
            time.perf_counter() - t0,
            int(stats.get("iter_count", 0) or 0),
        )
        if not found:
            late = deadline is not None and time.perf_counter() > deadline
            out.failure = "budget exceeded" if late else "max iterations"
            out.reason = f"casadi {self.plugin}: {out.status}"
        return out
