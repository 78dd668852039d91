"""Where a C++ program finds gproj_qp's C++ library: ``python -m gproj_qp.cmake`` prints the
CMake prefix path (the installed package and the Pinocchio wheels' cmeel prefix), for

    cmake -DCMAKE_PREFIX_PATH="$(python -m gproj_qp.cmake)" -S my_program -B build

then ``find_package(gproj_qp CONFIG REQUIRED)`` and ``target_link_libraries(my_program
PRIVATE gproj_qp::core)`` (see cpp/examples). Building needs Pinocchio's headers and CMake
package from the same wheels: ``pip install 'gproj-qp[cpp]'`` installs them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

__all__ = ["prefix_path"]


def prefix_path() -> str:
    """The CMake prefix path (``;``-separated) of gproj_qp's package and of the cmeel prefix."""
    import importlib.util

    spec = importlib.util.find_spec("gproj_qp._core")  # the installed package's folder (an editable
    origin = getattr(spec, "origin", None)  # install keeps its compiled files apart from the sources)
    here = Path(origin).parent if origin else Path(__file__).resolve().parent
    parts = [str(here / "lib" / "cmake")]
    try:
        cmeel = subprocess.run(
            [sys.executable, "-m", "cmeel", "cmake"], capture_output=True, text=True, check=True, timeout=60
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        cmeel = ""
    if cmeel:
        parts.append(cmeel)
    return ";".join(parts)


if __name__ == "__main__":  # pragma: no cover - a command
    print(prefix_path())
