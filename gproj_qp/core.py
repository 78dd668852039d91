"""The compiled core (``gproj_qp._core``): C++ on Pinocchio with its own QP solver, built at
install.

``pip install .`` compiles ``cpp/`` with CMake (scikit-build-core, nanobind) against the
``pin`` and ``cmeel-eigen`` wheels' own headers and libraries. Where no C++
compiler works the install still succeeds, without the core, and gproj_qp runs its
reference implementation (numpy and Pinocchio's Python bindings: the same numbers, slower).
Nothing is compiled, downloaded or cached at run time.

:func:`status` says which implementation is in use and why; ``gproj-qp info`` prints it.
The core is refused (the reference path runs, and :func:`status` says so) when

* ``GPROJ_QP_NATIVE=0`` is set;
* it was not built (no compiler at install time);
* the Pinocchio found at run time is not the version it was built against (a
  mismatched Pinocchio imports fine and then crashes inside the core, so it is checked
  before the core is imported);
* the library is not the one that was built: its size and SHA-256, recorded at install in
  ``_core_build.json``, are checked before it is loaded (a truncated library would kill the
  process when mapped, another one would run its own code).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import logging
import os
from pathlib import Path
from types import ModuleType

import numpy as np

__all__ = ["available", "load", "require", "status"]

logger = logging.getLogger(__name__)

_CORE: ModuleType | None = None
_TRIED = False
_STATUS = "not loaded yet"


def _disabled() -> bool:
    return os.environ.get("GPROJ_QP_NATIVE", "1").strip().lower() in ("0", "false", "off", "no")


def load() -> ModuleType | None:
    """The compiled core module, or None (see :func:`status` for why)."""
    global _CORE, _TRIED, _STATUS
    if _TRIED:
        return _CORE
    _TRIED = True
    if _disabled():
        _STATUS = "disabled by GPROJ_QP_NATIVE=0: the reference implementation (numpy + Pinocchio's Python API) runs"
        return None
    import pinocchio  # loads the wheel's libpinocchio before the core links to it

    try:
        spec = importlib.util.find_spec("gproj_qp._core")  # locates the module, runs nothing
    except (ImportError, ValueError):
        spec = None
    origin = getattr(spec, "origin", None)
    record = Path(origin).with_name("_core_build.json") if origin else Path(__file__).with_name("_core_build.json")
    if origin is None or not record.is_file():
        _STATUS = (
            "the compiled core is not installed: 'pip install .' builds it when a C++ compiler and "
            "CMake work, and installs without it when the build fails (its log says why): the "
            "reference implementation runs"
        )
        logger.info("gproj_qp: %s", _STATUS)
        return None
    try:
        built_info = json.loads(record.read_text())
        built = str(built_info["pinocchio"])
        size, digest = int(built_info["size"]), str(built_info["sha256"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        _STATUS = f"the compiled core's build record {record} is unreadable ({exc}): the reference implementation runs"
        logger.warning("gproj_qp: %s", _STATUS)
        return None
    # the library must be the one that was built: a truncated file kills the process when it
    # is mapped (a bus error), another file runs its own code
    library = Path(origin)
    try:
        ok = library.stat().st_size == size and hashlib.sha256(library.read_bytes()).hexdigest() == digest
    except OSError:
        ok = False
    if not ok:
        _STATUS = (
            f"the compiled core {library} is not the library that was built (its size or SHA-256 differs "
            f"from {record.name}): it is not loaded; reinstall gproj_qp. The reference implementation runs"
        )
        logger.warning("gproj_qp: %s", _STATUS)
        return None
    running = pinocchio.__version__
    if built != running:
        # the core's symbols resolve against whatever libpinocchio is loaded; a different
        # version crashes inside it, so it is not even imported
        _STATUS = (
            f"the compiled core was built against pinocchio {built}, but pinocchio {running} is installed: "
            "reinstall gproj_qp (pip install --force-reinstall .) or the version it pins; the reference "
            "implementation runs"
        )
        logger.warning("gproj_qp: %s", _STATUS)
        return None
    try:
        core = importlib.import_module("gproj_qp._core")
    except ImportError as exc:
        _STATUS = f"the compiled core is installed but cannot be imported ({exc}): the reference implementation runs"
        logger.warning("gproj_qp: %s", _STATUS)
        return None
    if built != core.PINOCCHIO_VERSION:  # pragma: no cover - a tampered record
        _STATUS = "the compiled core does not match its build record: the reference implementation runs"
        return None
    _CORE = core
    _STATUS = (
        f"compiled core in use ({core.__file__}; gproj_qp {core.CORE_VERSION}, pinocchio {built}, "
        f"{core.BUILD_TYPE} build)"
    )
    return core


def available() -> bool:
    """Whether the compiled core is in use."""
    return load() is not None


def status() -> str:
    """Which implementation runs the control cycle, and why."""
    load()
    return _STATUS


def symmetric_eig(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of a symmetric matrix, as
    :func:`numpy.linalg.eigh`: in the compiled core (Eigen, one thread) when it is in use.
    numpy's LAPACK is OpenBLAS, threaded: on the project's 2-core machine a 29 x 29
    decomposition took 5.9 to 15 ms while another process ran (114 us in one thread, 51 us
    in the core), which put a humanoid's whole-body cycle out of its 5 ms budget."""
    mod = load()
    if mod is None:
        return np.linalg.eigh(A)
    n = A.shape[0]
    w = np.empty(n)
    V = np.empty((n, n))
    mod.sym_eig(np.ascontiguousarray(A, dtype=float), w, V)
    return w, V


def dependent_rows(S: np.ndarray, rel: float) -> np.ndarray | None:
    """The rows of a positive semi-definite ``S`` that depend on the others (a pivoted
    LDLT's pivots at or below ``rel`` times its first), in the compiled core; None when the
    core is not in use (:func:`gproj_qp.controllers.qp_problem.active_set_solve` then runs
    its numpy reference of the same test)."""
    mod = load()
    if mod is None:
        return None
    return np.asarray(mod.dependent_rows(np.ascontiguousarray(S, dtype=float), float(rel)), dtype=int)


def require() -> ModuleType:
    """The compiled core, or a :class:`~gproj_qp.errors.GprojError` that says why not."""
    core = load()
    if core is None:
        from .errors import GprojError

        raise GprojError(f"the compiled core is required but not available: {_STATUS}")
    return core
