"""A module imported when first used: the controller library names MuJoCo (the plant of a
loaded robot, the gains' check on it) without loading it when ``gproj_qp`` is imported."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = ["lazy_module", "mujoco"]


class _LazyModule:
    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str) -> Any:
        return getattr(importlib.import_module(self._name), attr)

    def __repr__(self) -> str:
        return f"<module {self._name!r}, imported when first used>"


def lazy_module(name: str) -> Any:
    """``name``'s module, imported at its first attribute's use."""
    return _LazyModule(name)


if TYPE_CHECKING:
    import mujoco
else:
    mujoco = lazy_module("mujoco")  # what the library's modules import (from ._lazy import mujoco)
