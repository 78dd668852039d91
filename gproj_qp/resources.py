"""Where the shipped robot models (``robots/``) and scenarios (``tasks/``) live.

A wheel carries them inside the package as ``gproj_qp/_data/robots`` and
``gproj_qp/_data/tasks``; a source checkout (or an editable install) has them at the
repository's top level. Both layouts are found.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["data_dir", "robots_dir", "scenarios_dir"]

_PACKAGE_DIR = Path(__file__).resolve().parent


def data_dir(kind: str) -> Path:
    """Return the folder holding the shipped ``kind`` files (``"robots"`` or ``"tasks"``)."""
    if kind not in ("robots", "tasks"):
        raise ValueError(f"kind must be 'robots' or 'tasks', got {kind!r}")
    installed = _PACKAGE_DIR / "_data" / kind
    if installed.is_dir():
        return installed
    checkout = _PACKAGE_DIR.parent / kind
    if checkout.is_dir():
        return checkout
    from .errors import ModelError

    raise ModelError(
        f"cannot find the shipped {kind!r} folder: looked in {installed} and {checkout}; "
        "reinstall gproj_qp (pip install .) from a complete checkout"
    )


def robots_dir() -> Path:
    return data_dir("robots")


def scenarios_dir() -> Path:
    return data_dir("tasks")
