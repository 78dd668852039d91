"""QP solvers behind one interface: ProxQP (default), any qpsolvers backend, casadi conic.

Names:

* ``"proxqp"`` -- proxsuite's dense ProxQP, the QP object kept across cycles and warm
  started from the previous solution (the default);
* any name in ``qpsolvers.available_solvers`` (``"daqp"``, ``"quadprog"``, ``"osqp"``...),
  optionally written ``"qpsolvers:<name>"``;
* ``"casadi:<plugin>"`` -- casadi's ``conic`` interface (``casadi:qpoases``,
  ``casadi:osqp``, ...), an independent implementation used as an oracle.

Tolerances are always set explicitly (ProxQP's default ``eps_abs`` is 1e-3).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..errors import SolverNotFoundError
from .qp_problem import QPProblem, QPSolution

__all__ = ["CasadiSolver", "ProxQPSolver", "QPSolver", "QpsolversSolver", "available_solvers", "make_solver"]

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


def available_solvers() -> list[str]:
    """Every solver name that :func:`make_solver` accepts on this machine."""
    import qpsolvers

    names = ["proxqp"]
    names += [s for s in qpsolvers.available_solvers if s != "proxqp"]
    names += ["qpsolvers:proxqp"] if "proxqp" in qpsolvers.available_solvers else []
    names += [f"casadi:{p}" for p in _casadi_plugins()]
    return names


def make_solver(name: str, *, eps: float = DEFAULT_EPS, max_iter: int = 200) -> QPSolver:
    """A solver by name; an unknown name raises an error listing the installed ones."""
    if not isinstance(name, str):
        raise SolverNotFoundError(repr(name), available_solvers())
    if name == "proxqp":
        return ProxQPSolver(eps=eps, max_iter=max_iter)
    if name.startswith("casadi:"):
        plugin = name.split(":", 1)[1]
        if plugin not in _casadi_plugins():
            raise SolverNotFoundError(name, available_solvers())
        return CasadiSolver(plugin, eps=eps)
    import qpsolvers

    inner = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
    if inner not in qpsolvers.available_solvers:
        raise SolverNotFoundError(name, available_solvers())
    return QpsolversSolver(inner, eps=eps)


class QPSolver(ABC):
    """Solves :class:`QPProblem` instances; may keep state (warm starts) between calls."""

    name = "solver"

    @abstractmethod
    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        """Solve; never raises for a solver failure (``found=False`` instead)."""

    def reset(self) -> None:  # noqa: B027 - stateless solvers need not override it
        """Forget warm-start data."""


class ProxQPSolver(QPSolver):
    """Dense ProxQP, re-initialised only when the problem's dimensions change, warm
    started from the previous solution; a failed solve resets it."""

    name = "proxqp"

    def __init__(
        self,
        *,
        eps: float = DEFAULT_EPS,
        max_iter: int = 200,
        warm_max_iter: int = 50,
        update_preconditioner: bool = False,
    ) -> None:
        import proxsuite

        self._px = proxsuite.proxqp
        self.eps = float(eps)
        self.max_iter = int(max_iter)
        self.warm_max_iter = int(warm_max_iter)
        # consecutive cycles give close problems: the equilibration of the last cold start
        # is kept (recomputing it costs ~5x the warm solve); if it has gone stale and the
        # warm solve stalls, the cold retry recomputes it
        self.update_preconditioner = bool(update_preconditioner)
        self._qp: Any = None
        self._dims: tuple[int, int, int] | None = None

    def reset(self) -> None:
        self._qp = None
        self._dims = None

    def _new(self, p: QPProblem) -> Any:
        qp = self._px.dense.QP(p.nx, p.n_eq, p.n_in)
        s = qp.settings
        s.eps_abs = self.eps
        s.eps_rel = 0.0
        s.max_iter = self.max_iter
        s.verbose = False
        s.initial_guess = self._px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(p.H, p.g, p.A if p.n_eq else None, p.b if p.n_eq else None, p.C, p.l, p.u)
        return qp

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        t0 = time.perf_counter()
        dims = (problem.nx, problem.n_eq, problem.n_in)
        warm = self._qp is not None and dims == self._dims
        if warm:
            # warm start from the previous cycle's solution (closed-loop solves take <= 10
            # iterations); if the problem moved too far for it (warm_max_iter), solve again
            # from scratch (max_iter): a failing cycle costs a bounded time
            self._qp.settings.max_iter = self.warm_max_iter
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
            self._qp.solve()
            iterations = int(self._qp.results.info.iter)
            if self._qp.results.info.status == self._px.PROXQP_SOLVED:
                return self._result(t0, iterations)
        else:
            iterations = 0
        self._qp = self._new(problem)
        self._dims = dims
        self._qp.solve()
        result = self._result(t0, iterations + int(self._qp.results.info.iter))
        if not result.found:
            self.reset()  # a failed solve must not poison the next warm start
        result.extras["retried_cold"] = warm
        return result

    def _result(self, t0: float, iterations: int) -> QPSolution:
        res = self._qp.results
        status = res.info.status
        found = status == self._px.PROXQP_SOLVED
        x = np.array(res.x, dtype=float) if found else None
        return QPSolution(
            x,
            found,
            str(status).split(".")[-1],
            time.perf_counter() - t0,
            iterations,
            {"pri_res": float(res.info.pri_res), "dua_res": float(res.info.dua_res)},
        )


class QpsolversSolver(QPSolver):
    """Any solver of the qpsolvers package (``G x <= h`` form built from ``l <= C x <= u``)."""

    def __init__(self, solver: str, *, eps: float = DEFAULT_EPS) -> None:
        self.solver = solver
        self.name = solver
        self.eps = float(eps)

    def _settings(self) -> dict[str, Any]:
        e = self.eps
        return {
            "proxqp": {"eps_abs": e, "eps_rel": 0.0},
            "osqp": {"eps_abs": e, "eps_rel": 0.0, "polish": True, "max_iter": 20000, "verbose": False},
            "clarabel": {"tol_feas": e, "tol_gap_abs": e, "tol_gap_rel": e},
            "daqp": {"primal_tol": e},
        }.get(self.solver, {})

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        import qpsolvers

        t0 = time.perf_counter()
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
            sol = qpsolvers.solve_problem(qp, solver=self.solver, initvals=x0, **self._settings())
        except Exception as exc:  # solver libraries raise their own types
            return QPSolution(None, False, f"error: {exc}", time.perf_counter() - t0)
        found = bool(sol.found) and sol.x is not None and bool(np.all(np.isfinite(sol.x)))
        return QPSolution(
            np.array(sol.x) if found else None, found, "solved" if found else "failed", time.perf_counter() - t0
        )


class CasadiSolver(QPSolver):
    """casadi ``conic`` with a given plugin; the solver function is rebuilt on a size change."""

    def __init__(self, plugin: str, *, eps: float = DEFAULT_EPS) -> None:
        import casadi

        self._ca = casadi
        self.plugin = plugin
        self.name = f"casadi:{plugin}"
        self.eps = float(eps)
        self._fn: Any = None
        self._dims: tuple[int, int] | None = None

    def _options(self) -> dict[str, Any]:
        e = self.eps
        opts: dict[str, Any] = {"error_on_fail": False}
        if self.plugin == "qpoases":
            opts.update({"printLevel": "none", "sparse": False, "terminationTolerance": e})
        elif self.plugin == "osqp":
            opts["osqp"] = {"eps_abs": e, "eps_rel": 0.0, "verbose": False, "polish": True, "max_iter": 20000}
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

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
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
        return QPSolution(
            x if found else None,
            found,
            str(stats.get("return_status", "")),
            time.perf_counter() - t0,
            int(stats.get("iter_count", 0) or 0),
        )
