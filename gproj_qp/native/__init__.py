"""The native (C) kernels, compiled at first use with the machine's C compiler.

``projector.c`` computes every projector of a stack in one call (the algorithm of
:mod:`gproj_qp.projector`, with a one-sided Jacobi SVD) and the backends' commands;
``cycle.c`` (the root of the build: it includes ``projector.c``) adds the serial-chain
model (kinematics, g, M, h), the task terms and the whole control cycle in one call
(:mod:`gproj_qp.controllers.compiled`). The library is compiled once per machine
into a cache folder (``$GPROJ_QP_CACHE``, else ``$XDG_CACHE_HOME/gproj_qp``, else
``~/.cache/gproj_qp``) and loaded with ctypes; nothing is downloaded. Where no compiler
works, or with ``GPROJ_QP_NATIVE=0``, gproj_qp uses its numpy implementation (same
results to ~1e-13, slower): :func:`status` says which is in use and why.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["CycleArgs", "KernelArgs", "ModelArgs", "TaskArgs", "available", "load", "status"]

logger = logging.getLogger(__name__)

_SOURCE = Path(__file__).with_name("cycle.c")  # includes projector.c
_SOURCES = (_SOURCE, Path(__file__).with_name("projector.c"))
_LIB: ctypes.CDLL | None = None
_TRIED = False
_STATUS = "not loaded yet"


def _cache_dir() -> Path:
    env = os.environ.get("GPROJ_QP_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "gproj_qp"


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc and shutil.which(cc.split()[0]):
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    return None


class KernelArgs(ctypes.Structure):
    """Mirror of ``gproj_args`` in projector.c (every argument of a kernel call)."""

    _fields_ = [
        ("m", ctypes.c_int),
        ("n", ctypes.c_int),
        ("nblocks", ctypes.c_int),
        ("nsets", ctypes.c_int),
        ("nt", ctypes.c_int),
        ("zero_tol", ctypes.c_double),
        ("rtol", ctypes.c_double),
        ("band", ctypes.c_double),
        ("J", ctypes.c_void_p),
        ("block_start", ctypes.c_void_p),
        ("set_ptr", ctypes.c_void_p),
        ("set_rows", ctypes.c_void_p),
        ("coef", ctypes.c_void_p),
        ("work", ctypes.c_void_p),
        ("rows", ctypes.c_void_p),
        ("out", ctypes.c_void_p),
        ("alpha", ctypes.c_void_p),
        ("iwork", ctypes.c_void_p),
        ("dwork", ctypes.c_void_p),
    ]


class WrenchArgs(ctypes.Structure):
    """Mirror of ``gproj_wrench_args`` in projector.c."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),
        ("nt", ctypes.c_int),
        ("build", ctypes.c_int),
        ("has_tau_lim", ctypes.c_int),
        ("has_bounds", ctypes.c_int),
        *[
            (name, ctypes.c_void_p)
            for name in ("block_start", "J", "P", "W", "g", "Mt", "bias", "tau_lim", "lo", "hi", "factors", "user_w")
        ],
        ("reg", ctypes.c_double),
        ("slack_weight", ctypes.c_double),
        *[
            (name, ctypes.c_void_p)
            for name in ("G", "K", "Minv", "tau0", "ddq0", "a_free", "H", "gq", "C", "l", "u", "feasible", "work")
        ],
    ]


class AnalyticalArgs(ctypes.Structure):
    """Mirror of ``gproj_analytical_args`` in projector.c."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("nt", ctypes.c_int),
        *[(name, ctypes.c_void_p) for name in ("block_start", "P", "J", "W", "g", "v", "tau")],
    ]


class BoundsArgs(ctypes.Structure):
    """Mirror of ``gproj_bounds_args`` in projector.c."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("position", ctypes.c_int),
        ("velocity", ctypes.c_int),
        ("damped", ctypes.c_int),
        *[
            (name, ctypes.c_void_p)
            for name in ("q", "dq", "qmin", "qmax", "a", "adt", "adt2", "two_a", "vmax", "finite_lo", "finite_hi")
        ],
        ("dt", ctypes.c_double),
        ("w", ctypes.c_double),
        ("tau_v", ctypes.c_double),
        ("lo", ctypes.c_void_p),
        ("hi", ctypes.c_void_p),
    ]


class DynamicsArgs(ctypes.Structure):
    """Mirror of ``gproj_dynamics_args`` in projector.c."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),
        ("nt", ctypes.c_int),
        ("build", ctypes.c_int),
        ("has_tau_lim", ctypes.c_int),
        ("has_bounds", ctypes.c_int),
        *[
            (name, ctypes.c_void_p)
            for name in ("block_start", "J", "P", "B", "w_task", "Mt", "bias", "tau_lim", "lo", "hi")
        ],
        ("ns_reg", ctypes.c_double),
        ("band", ctypes.c_double),
        ("rtol", ctypes.c_double),
        ("zero_tol", ctypes.c_double),
        ("slack_weight", ctypes.c_double),
        *[
            (name, ctypes.c_void_p)
            for name in ("Hblk", "fblk", "y0", "ddq0", "tau0", "H", "gq", "C", "l", "u", "feasible", "work", "rows")
        ],
    ]


class ModelArgs(ctypes.Structure):
    """Mirror of ``gproj_model_args`` in cycle.c."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("dynamics", ctypes.c_int),
        *[
            (name, ctypes.c_void_p)
            for name in (
                "jtype", "Rp", "pp", "axis", "mass", "lever", "Icom", "armature", "gravity", "q", "dq",
                "R", "o", "z", "S", "g", "M", "h", "work", "V", "Ab",
            )
        ],
    ]  # fmt: skip


class TaskArgs(ctypes.Structure):
    """Mirror of ``gproj_task_args`` in cycle.c."""

    _fields_ = [
        ("ntask", ctypes.c_int),
        ("m", ctypes.c_int),
        ("n", ctypes.c_int),
        *[
            (name, ctypes.c_void_p)
            for name in (
                "ttype", "row0", "sel_ptr", "sel", "fjoint", "fR", "fp", "tgt_ptr", "target", "gain_ptr",
                "kp", "kd", "ff", "q", "dq", "R", "o", "z", "jtype", "E", "dE", "J", "W",
                "kpa", "kda", "V", "Ab", "A", "B",
            )
        ],
        ("accel", ctypes.c_int),
    ]  # fmt: skip


class CycleArgs(ctypes.Structure):
    """Mirror of ``gproj_cycle_args`` in cycle.c."""

    _fields_ = [
        (name, ctypes.c_void_p)
        for name in ("model", "tasks", "proj", "ana", "bounds", "wrench", "dtD", "damping", "dynamics")
    ]


def _declare(lib: ctypes.CDLL) -> None:
    vp, ci, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    lib.gproj_projectors.argtypes = [ci, ci, vp, ci, vp, cd, ci, vp, vp, ci, vp, cd, cd, vp, vp]
    lib.gproj_projectors.restype = ci
    lib.gproj_block_nullspaces.argtypes = [ci, ci, vp, ci, vp, cd, cd, vp, vp, vp]
    lib.gproj_block_nullspaces.restype = ci
    lib.gproj_joint_bounds.argtypes = [vp]
    lib.gproj_joint_bounds.restype = ci
    lib.gproj_analytical_torque_s.argtypes = [vp]
    lib.gproj_analytical_torque_s.restype = ci
    lib.gproj_wrench_qp.argtypes = [vp]
    lib.gproj_wrench_qp.restype = ci
    lib.gproj_dynamics_qp.argtypes = [vp]
    lib.gproj_dynamics_qp.restype = ci
    lib.gproj_block_svd.argtypes = [ci, ci, vp, ci, vp, vp, vp, vp]
    lib.gproj_block_svd.restype = ci
    for name in ("gproj_model", "gproj_tasks", "gproj_cycle"):
        fn = getattr(lib, name)
        fn.argtypes = [vp]
        fn.restype = ci
    for name in ("gproj_projectors_s", "gproj_block_nullspaces_s", "gproj_stack_projectors_s"):
        fn = getattr(lib, name)
        fn.argtypes = [vp]  # the address of a KernelArgs
        fn.restype = ci


def _build(cc: str, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    cmd = [*cc.split(), "-O2", "-std=c99", "-fPIC", "-shared", str(_SOURCE), "-o", tmp, "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if proc.returncode != 0:
            raise OSError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[:500]}")
        os.replace(tmp, target)  # atomic: concurrent processes never load a partial file
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load() -> ctypes.CDLL | None:
    """The compiled kernels (building them on first use), or None if unavailable."""
    global _LIB, _TRIED, _STATUS
    if _TRIED:
        return _LIB
    _TRIED = True
    if os.environ.get("GPROJ_QP_NATIVE", "1").strip().lower() in ("0", "false", "off", "no"):
        _STATUS = "disabled by GPROJ_QP_NATIVE=0: numpy implementation"
        return None
    cc = _compiler()
    if cc is None:
        _STATUS = "no C compiler found (cc, gcc, clang or $CC): numpy implementation"
        logger.info("gproj_qp native kernels: %s", _STATUS)
        return None
    src = b"".join(p.read_bytes() for p in _SOURCES)
    key = hashlib.sha256(src + cc.encode() + platform.machine().encode() + sys.version.encode()).hexdigest()[:16]
    target = _cache_dir() / f"libgproj_qp_{key}.so"
    try:
        if not target.exists():
            _build(cc, target)
        lib = ctypes.CDLL(str(target))
        _declare(lib)
    except (OSError, subprocess.SubprocessError) as exc:
        _STATUS = f"could not build or load the kernels ({exc}): numpy implementation"
        logger.warning("gproj_qp native kernels: %s", _STATUS)
        return None
    _LIB = lib
    _STATUS = f"native kernels in use ({target})"
    return lib


def available() -> bool:
    return load() is not None


def status() -> str:
    """Which projector implementation is in use, and why."""
    load()
    return _STATUS
