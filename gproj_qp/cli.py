"""The ``gproj-qp`` command.

Subcommands: ``info`` (a robot's joints, limits and frames), ``render`` (an image of a
robot), ``run`` (a scenario in simulation, with metrics, tables and figures), ``demo``
(the paper's experiments with every backend), ``bench`` (timing figures).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__
from .errors import GprojError

__all__ = ["main"]


def _cmd_info(args: argparse.Namespace) -> int:
    from .robot import load_robot

    print(load_robot(args.robot).describe())
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from .render import render_image
    from .robot import load_robot

    robot = load_robot(args.robot)
    path = render_image(robot, args.out, width=args.width, height=args.height, camera=args.camera)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gproj-qp", description="Hierarchical torque control with the generalized projector."
    )
    p.add_argument("--version", action="version", version=f"gproj-qp {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    info = sub.add_parser("info", help="print a robot's joints, limits and frames")
    info.add_argument("robot", help="a shipped robot name (lwr4) or an MJCF path")
    info.set_defaults(func=_cmd_info)

    render = sub.add_parser("render", help="render a robot at its home posture into a PNG file")
    render.add_argument("robot", help="a shipped robot name (lwr4) or an MJCF path")
    render.add_argument("--out", default="lwr4.png", help="output PNG path (default: %(default)s)")
    render.add_argument("--width", type=int, default=960)
    render.add_argument("--height", type=int, default=720)
    render.add_argument("--camera", default=None, help="a camera of the model (default: overview)")
    render.set_defaults(func=_cmd_render)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except GprojError as exc:
        print(f"gproj-qp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
