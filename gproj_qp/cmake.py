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

__all__ = ["main", "prefix_path"]


def prefix_path() -> str:
    """The CMake prefix path (``;``-separated) of gproj_qp's package and of the cmeel prefix.
    A :class:`~gproj_qp.errors.GprojError` when the gproj_qp imported has no C++ library
    (the compiled core is not installed, or the package imported is a source checkout's)."""
    import importlib.util

    from .errors import GprojError

    spec = importlib.util.find_spec("gproj_qp._core")  # the installed package's folder (an editable
    origin = getattr(spec, "origin", None)  # install keeps its compiled files apart from the sources)
    here = Path(origin).parent if origin else Path(__file__).resolve().parent
    config = here / "lib" / "cmake" / "gproj_qp" / "gproj_qpConfig.cmake"
    if not config.is_file():
        where = Path(__file__).resolve().parent
        hint = (
            f"the gproj_qp imported is {where}, without its compiled core: run this from outside a "
            "source checkout (Python imports the sources of the current folder before the installed "
            "package), or install the package (pip install '.[cpp]')"
            if not origin
            else "reinstall the package (pip install '.[cpp]'), whose build installs it"
        )
        raise GprojError(f"gproj_qp's C++ library is not installed: no {config}; {hint}")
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


def main() -> int:
    """``python -m gproj_qp.cmake``: the prefix path on stdout, or why there is none on stderr
    (exit 1)."""
    from .errors import GprojError

    try:
        print(prefix_path())
    except GprojError as e:
        print(f"gproj_qp.cmake: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover - a command
    sys.exit(main())
