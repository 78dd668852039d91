"""The ``gproj-qp`` command.

Subcommands: ``list`` (what is shipped and installed), ``info`` (a robot's joints, limits
and frames, and which core runs the cycle), ``render`` (an image of a robot), ``run`` (a
scenario in simulation, with metrics, tables and figures), ``demo`` (the paper's
experiments with every backend), ``bench`` (timing figures), ``soak`` (a long run),
``urdf`` (a URDF generated from a robot's MJCF).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from . import __version__
from .errors import GprojError, InputError

__all__ = ["main"]


def _load_robot(args: argparse.Namespace):
    """The robot named on the command line, its URDF meshes searched in --package-dir too."""
    from .robot import load_robot

    return load_robot(args.robot, package_dirs=args.package_dirs or ())


def _image_name(robot) -> str:
    """The default image file of a robot: its name, a file name ('erd:ur10' -> 'erd-ur10.png')."""
    return robot.name.replace(":", "-").replace("/", "-") + ".png"


def _robot_override(text: str | None) -> dict:
    """``--robot``: the scenario's robot replaced; a path is the caller's (relative to the
    working folder, not to the scenario file)."""
    if text is None:
        return {}
    from pathlib import Path

    from .robot import available_robots

    if text.startswith("erd:") or text in available_robots():
        return {"robot": text}
    p = Path(text).expanduser()
    return {"robot": str(p.resolve()) if (p.suffix or p.exists()) else text}


def _cmd_info(args: argparse.Namespace) -> int:
    from . import core

    if args.robot is None:  # the installation: which core runs the cycle
        from . import __version__

        print(f"gproj-qp {__version__}")
        print(f"control cycle: {core.status()}")
        print("(gproj-qp info ROBOT describes a robot; gproj-qp list names them)")
        return 0
    print(_load_robot(args).describe())
    print(f"  control cycle: {core.status()}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from . import core
    from .controllers import BACKENDS, FORMULATIONS, available_solvers
    from .robot import available_robots
    from .scenario import available_scenarios, scenario_description

    print("scenarios (gproj-qp run NAME):")
    scenarios = available_scenarios()
    width = max(map(len, scenarios), default=0)
    for name, path in scenarios.items():
        print(f"  {name:<{width}}  {scenario_description(path)}")
    print("robots (gproj-qp info NAME):")
    for name in available_robots():
        print(f"  {name}")
    from .erd import ERD_INSTALL, erd_names
    from .errors import ModelError

    try:
        erd = erd_names()
    except ModelError:
        print(f"robots of example-robot-data (erd:NAME): not installed ({ERD_INSTALL})")
    else:
        print(f"robots of example-robot-data (gproj-qp info erd:NAME; {len(erd)}):")
        cells = [f"erd:{n}" for n in erd]
        width = max(map(len, cells), default=0)
        per_line = max(1, 96 // (width + 2))
        for k in range(0, len(cells), per_line):
            print("  " + "  ".join(f"{c:<{width}}" for c in cells[k : k + per_line]).rstrip())
    print(f"backends: {', '.join(BACKENDS)}")
    print(f"QP formulations (--formulation): {', '.join(FORMULATIONS)}")
    print(f"QP solvers installed (--solver): {', '.join(available_solvers())}")
    print(f"control cycle: {core.status()}")
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from .render import render_image

    robot = _load_robot(args)
    out = args.out or _image_name(robot)
    path = render_image(robot, out, width=args.width, height=args.height, camera=args.camera)
    print(f"wrote {path}")
    return 0


def _controller_options(args: argparse.Namespace) -> dict:
    opts: dict = {}
    if getattr(args, "formulation", None):
        opts["formulation"] = args.formulation
    if getattr(args, "solver", None):
        opts["solver"] = args.solver
    if getattr(args, "priority_mode", None):
        opts["priority_mode"] = args.priority_mode
    return opts


def _fmt(value: float | None, scale: float, spec: str) -> str:
    return "n/a" if value is None else format(scale * value, spec)


def _print_outcome(outcome) -> None:
    m = outcome.metrics
    print(f"  {m.get('scenario')} / {m.get('backend')}" + (f" / {m['formulation']}" if m.get("formulation") else ""))
    for ph in m.get("phases", []):
        errs = ", ".join(
            f"{n} {v:.2e}" + ("*" if n in ph["top_tasks"] else "")
            for n, v in ph["steady_state_error"].items()
            if v is not None
        )
        print(f"    {ph['label']:<42} {errs}")
    if "max_torque_ratio" in m:
        print(
            f"    max torque/limit {m['max_torque_ratio']:.3f}, max torque rate {m['max_torque_rate']:.3g} N m/s, "
            f"joint-limit excursion {m['joint_limit_violation']:.2e} rad, fallback cycles {m['fallback_cycles']}, "
            f"control time median {m['control_time_us']['median']:.0f} us (p99 {m['control_time_us']['p99']:.0f} us)"
        )
    moved = [
        f"{name} in {d['cycles_moved']} cycles (up to {100 * d['max']:.3g} % of its command)"
        for name, d in (m.get("task_deviation") or {}).items()
        if d["cycles_moved"] and d["max"] is not None
    ]
    if moved:
        print("    the limits moved " + ", ".join(moved))
    active = m.get("active_constraints") or {}
    if active:
        parts = []
        for name, a in list(active.items())[:4]:
            paid = [f"{task} {n}" for task, n in (a.get("tasks_moved") or {}).items() if n]
            which = f" ({a['limit']}: {a['limit_kind']})" if a.get("limit") else ""
            parts.append(
                f"{name}{which} in {a['cycles']} cycles "
                f"({a['first_t']:.3f}-{a['last_t']:.3f} s" + (f"; moved: {', '.join(paid)}" if paid else "") + ")"
            )
        more = f" and {len(active) - 4} more" if len(active) > 4 else ""
        print("    active constraints: " + "; ".join(parts) + more)
    sup = m.get("support")
    if sup:
        load = sup["double_support_load_ratio"]
        print(
            f"    support: {'FELL' if sup['fell'] else 'stood'}; base height within "
            f"{1e3 * sup['base_height_deviation_m']:.1f} mm, slip <= {1e3 * sup['max_slip_m']:.2f} mm, "
            f"cone margin >= {_fmt(sup['min_cone_margin'], 1.0, '.3f')}, "
            f"CoP margin >= {_fmt(sup['min_cop_margin_m'], 1e3, '.1f')} mm (contacts carrying >= 10 % of m g)"
            + (f", double support at rest carries {load[0]:.4f}-{load[1]:.4f} m g" if load else "")
        )
        if sup["light_load_cycles_outside_cone"] or sup["light_load_cycles_cop_outside"]:
            print(
                f"    lightly loaded contacts (2-10 % of m g): {sup['light_load_cycles_outside_cone']} cycles with a "
                f"point outside the cone, {sup['light_load_cycles_cop_outside']} with the CoP outside the force points"
            )
        for sw in sup["switches"]:
            own = sw.get("switch_torque_step")
            print(
                f"    {sw['kind']} {sw['contact']} at {sw['t_start']:g} s over {sw['duration']:g} s: largest torque "
                f"step {sw['max_torque_step']:.2f} N m, largest normal force rate {sw['max_force_rate']:.3g} N/s"
                + (
                    f"; the switch's own step {own:.3f} N m, load rate {sw['switch_load_rate']:.3g} N/s"
                    if own is not None
                    else ""
                )
            )
    faults = m.get("faults") or {}
    if faults.get("fallback_cycles") or faults.get("limited_cycles"):
        from .simulation import FaultSummary

        fs = FaultSummary()
        fs.by_status = faults.get("by_status", {})
        fs.limited = faults.get("limited", {})
        fs.gravity = faults.get("gravity_exceeds_limit", {})
        for line in fs.sentences():
            print(f"    ! {line}")
    from .simulation import LimitExceedances

    for line in LimitExceedances.sentences_of(m.get("limit_exceedances") or {}):
        print(f"    ! {line}")
    from .simulation import budget_overrun_sentence

    overruns = budget_overrun_sentence(m)
    if overruns:
        print(f"    note: {overruns}")
    print(
        f"    (* top task)  written to {outcome.folder}/" + ("  [PARTIAL: interrupted]" if outcome.interrupted else "")
    )


def _install_sigterm() -> None:
    """Ctrl-C (SIGINT) and SIGTERM end a run, which keeps its log and partial metrics.

    SIGINT gets Python's default handler back explicitly: a process started in the
    background by a non-interactive shell inherits SIGINT ignored, and would not stop."""
    import signal

    def _raise(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _raise)


def _backend(args: argparse.Namespace, scenario: Any = None) -> str:
    """The backend asked for; QP options without --backend select the QP backend (said so),
    and so does a floating-base scenario (the analytical backend needs a fixed base)."""
    qp_opts = [f"--{k.replace('_', '-')}" for k in ("formulation", "solver", "priority_mode") if getattr(args, k, None)]
    if args.backend is None:
        if qp_opts:
            verb = "select" if len(qp_opts) > 1 else "selects"
            print(f"gproj-qp: note: {' and '.join(qp_opts)} {verb} the QP backend (--backend qp)", file=sys.stderr)
            return "qp"
        if scenario is not None and scenario.robot.floating:
            print(
                f"gproj-qp: note: {scenario.robot.name} has a floating base: the QP backend (--backend qp; the "
                "analytical one needs a fixed base)",
                file=sys.stderr,
            )
            return "qp"
        return "analytical"
    if args.backend == "analytical" and qp_opts:
        verb = "apply" if len(qp_opts) > 1 else "applies"
        raise GprojError(
            f"{' and '.join(qp_opts)} {verb} to the QP backend, not to --backend analytical; "
            "use --backend qp (or leave --backend out)"
        )
    return str(args.backend)


def _check_log_size(scenario, duration: float | None, max_gb: float) -> None:
    from .simulation import log_bytes_per_second

    T = scenario.duration if duration is None else duration
    st = scenario.stack
    size = log_bytes_per_second(scenario.robot, len(st), st.dim, scenario.control_rate, len(st.contacts)) * T
    if size > max_gb * 1e9:
        raise GprojError(
            f"--duration {T:g} s would write about {size / 1e9:.3g} GB of log ({size / T / 1e6:.2g} MB per simulated "
            f"second), beyond --max-log-gb {max_gb:g}; choose a shorter --duration or raise --max-log-gb"
        )


def _cmd_view(args: argparse.Namespace) -> int:
    from .viewer import LiveViewer, ReplayViewer, serve_forever

    if args.replay is not None:
        if args.scenario is not None:
            raise InputError("give a scenario to run live, or --replay RUN_DIR to scrub a recorded run, not both")
        viewer: Any = ReplayViewer(args.replay, host=args.host, port=args.port, allow_remote=args.allow_remote).start()
        return serve_forever(viewer)
    if args.scenario is None:
        raise InputError("gproj-qp view needs a scenario (gproj-qp list shows them) or --replay RUN_DIR")
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario, package_dirs=args.package_dirs or (), **_robot_override(args.robot))
    backend = _backend(args, scenario)
    _check_log_size(scenario, args.duration, 2.0)
    viewer = LiveViewer(
        scenario,
        backend,
        options=_controller_options(args),
        out=args.out,
        duration=args.duration,
        speed=args.speed,
        host=args.host,
        port=args.port,
        mujoco_viewer=args.mujoco_viewer,
        allow_remote=args.allow_remote,
    )
    if args.paused:
        viewer.pause()
    viewer.start()
    print(
        f"  {scenario.name} / {backend}: simulating {viewer.duration:g} s live (x{viewer.speed:g}); log in {viewer.out}"
    )
    return serve_forever(viewer)


def _cmd_run(args: argparse.Namespace) -> int:
    from .experiment import run_scenario
    from .scenario import load_scenario

    overrides = {}
    if args.torque_limit_scale is not None:
        overrides["torque_limit_scale"] = args.torque_limit_scale
    if args.contact_transition is not None:
        overrides["contact_transition"] = args.contact_transition
    overrides.update(_robot_override(args.robot))
    scenario = load_scenario(args.scenario, package_dirs=args.package_dirs or (), **overrides)
    backend = _backend(args, scenario)
    contact_flags = (
        ("--contact-transition", args.contact_transition),
        ("--contact-switching", args.contact_switching),
        ("--wrench-projector", args.wrench_projector),
    )
    for flag, value in contact_flags:
        if value is not None and not scenario.stack.contacts:
            raise InputError(f"{flag}: scenario {scenario.name!r} has no contacts (a floating-base robot's)")
    _check_log_size(scenario, args.duration, args.max_log_gb)
    changes = {
        k: v
        for k, v in (
            ("mass_scale", args.mass_scale),
            ("payload_mass", args.payload_mass),
            ("q_noise_std", args.q_noise),
            ("latency_cycles", args.latency),
        )
        if v is not None
    }
    if changes:
        import dataclasses

        scenario.mismatch = dataclasses.replace(scenario.mismatch, **changes)
    _install_sigterm()
    outcome = run_scenario(
        scenario,
        backend,
        args.out,
        duration=args.duration,
        figures=not args.no_figures,
        video=args.video,
        progress=not args.quiet,
        controller_options=_controller_options(args)
        | ({"contact_switching": args.contact_switching} if args.contact_switching else {})
        | ({"wrench_projector": args.wrench_projector} if args.wrench_projector else {}),
    )
    _print_outcome(outcome)
    return 130 if outcome.interrupted else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .experiment import run_scenario
    from .scenario import load_scenario

    _install_sigterm()
    root = args.out
    combos = [("analytical", {}), ("qp", {"formulation": "wrench"}), ("qp", {"formulation": "dynamics"})]
    written = []
    for name in ("icra2015-static", "icra2015-lemniscate"):
        for backend, opts in combos:
            scenario = load_scenario(name)
            tag = backend + (f"-{opts['formulation']}" if opts else "")
            print(f"running {name} with {tag} ...", flush=True)
            outcome = run_scenario(
                scenario,
                backend,
                f"{root}/{name}/{tag}",
                duration=args.duration,
                video=args.video,
                progress=not args.quiet,
                controller_options=opts,
            )
            _print_outcome(outcome)
            written.append(outcome.folder)
            if outcome.interrupted:
                return 130
    print("\ntables (the paper's Table I with ours beside it):")
    for f in written:
        print(f"  {f / 'table1.md'}")
    print("figures (paper Fig. 2/3: priorities_errors.png; Fig. 4: ee_path.png; torques.png, joints.png):")
    for f in written:
        for png in sorted(f.glob("*.png")):
            print(f"  {png}")
    return 0


def _sweep_list() -> str:
    from .sweep import available_sweeps, load_sweep

    lines = ["shipped sweeps:"]
    for name in available_sweeps():
        try:
            spec = load_sweep(name)
            lines.append(f"  {name:28s} {spec.count():4d} runs  {spec.description}")
        except GprojError as exc:  # pragma: no cover - shipped specs are tested
            lines.append(f"  {name:28s} (invalid: {exc})")
    return "\n".join(lines)


def _max_runs() -> int:
    from .sweep import MAX_RUNS

    return MAX_RUNS


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import load_sweep, run_sweep

    spec = load_sweep(args.spec, max_runs=args.max_runs)
    if args.samples is not None:
        spec.samples = args.samples
    _install_sigterm()
    try:
        outcome = run_sweep(
            spec,
            args.out,
            executor=args.executor,
            workers=args.workers,
            address=args.address,
            retry_failed=args.retry_failed,
            progress=not args.quiet,
            figures=not args.no_figures,
        )
    except KeyboardInterrupt:
        print("gproj-qp: sweep interrupted; its finished runs are in the table (rerun to resume)", file=sys.stderr)
        return 130
    counts = ", ".join(f"{v} {k}" for k, v in sorted(outcome.counts.items()))
    ok = sum(bool(r["success"]) for r in outcome.rows)
    print(f"{len(outcome.rows)} runs ({counts}); success {ok}/{len(outcome.rows)}")
    if outcome.ran:
        print(
            f"ran {outcome.ran} runs in {outcome.seconds:.1f} s with {args.workers} {args.executor} worker(s): "
            f"{outcome.runs_per_minute:.1f} runs/min"
        )
    else:
        print("every run already had a result (nothing to do; --retry-failed reruns the failed ones)")
    print(f"table: {outcome.table}")
    for f in outcome.figures:
        print(f"figure: {f}")
    return 0  # failed and crashed runs are rows of the table, not a failed sweep


def _cmd_soak(args: argparse.Namespace) -> int:
    import json

    from .soak import soak

    seconds = args.seconds if args.seconds is not None else 60.0 * args.minutes
    _install_sigterm()
    reports = []
    backends = (
        [("analytical", "wrench"), ("qp", "wrench"), ("qp", "dynamics")]
        if args.backend == "all"
        else [(args.backend, args.formulation or "wrench")]
    )
    for backend, form in backends:
        rep = soak(backend, seconds, seed=args.seed, formulation=form, progress=not args.quiet)
        reports.append(rep)
        if not args.json:
            print(rep.summary(), flush=True)
    if args.json:
        print(json.dumps([r.as_dict() for r in reports], indent=2))
    bad = [r for r in reports if r.non_finite_torques or (r.backend.startswith("qp") and r.max_torque_ratio > 1 + 1e-6)]
    return 1 if bad else 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    from .urdf import mjcf_to_urdf, write_urdf

    robot = _load_robot(args)
    if args.out:
        print(f"wrote {write_urdf(robot, args.out)}")
    else:
        print(mjcf_to_urdf(robot), end="")
    return 0


def _cmd_check_robot(args: argparse.Namespace) -> int:
    """Load a model file (or a shipped robot) and report what a user must know before control."""
    from .gains import stable_gain_table
    from .render import render_image

    robot = _load_robot(args)
    print(robot.describe())
    dt = robot.dt if args.control_dt is None else args.control_dt
    print(
        f"largest stable damping at a control period of {dt * 1e3:g} ms (kp -> 0; the task alone on the robot; "
        "worst over q0 and 8 random configurations inside the limits, and at q0):"
    )
    for row in stable_gain_table(robot, dt, frames=args.frame or None):
        print(f"  {row.what:<40} kd < {row.kd_max:10.4g} {row.unit:<10} (at q0: {row.kd_max_home:.4g})")
    print('  (gproj_qp.gains explains the bound; gains = "auto" on a task scales kp and kd to the robot)')
    feet = robot.floor_contacts()
    if feet:
        print("what touches the floor at the home posture, as a scenario's contacts (points [m] in the link's frame):")
        for c in feet:
            print(f'  [[contacts]]\n  name = "{c["name"]}"\n  frame = "{c["frame"]}"\n  kind = "{c["kind"]}"')
            if "points" in c:
                print(f"  points = {c['points']}")
    if not args.no_render:
        out = args.out or _image_name(robot)
        print(f"wrote {render_image(robot, out)}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from . import bench

    solvers = args.solvers.split(",") if args.solvers else None
    record = bench.run_benchmark(args.cycles, solvers=solvers)
    if args.scaling:
        record["scaling"] = bench.scaling_benchmark(cycles=args.scaling_cycles)
        if args.plot:
            record["scaling_plot"] = str(bench.plot_scaling(record["scaling"], args.plot))
    if args.json:
        print(bench.dump(record))
        return 0
    print(bench.format_table(record))
    if args.scaling:
        print("\nscaling (median us per cycle; QP rows always solve):")
        print(
            f"  {'n':>3} {'nt':>3} {'m':>4} {'proj native':>12} {'proj numpy':>11} {'proj naive':>11} "
            f"{'naive/best':>10} {'qp wrench':>10} {'qp dynamics':>12}"
        )
        for r in record["scaling"]["rows"]:
            best = min(r.get("projectors_native", float("inf")), r["projectors_numpy"])
            print(
                f"  {r['n']:>3} {r['nt']:>3} {r['m']:>4} {r.get('projectors_native', float('nan')):>12.1f} "
                f"{r['projectors_numpy']:>11.1f} {r['projectors_naive']:>11.1f} {r['projectors_naive'] / best:>9.1f}x "
                f"{r['qp_wrench']:>10.1f} {r['qp_dynamics']:>12.1f}"
            )
        print("  growth exponents in n (log-log slope):")
        for k, v in record["scaling"]["exponents_in_n"].items():
            print(f"    {k:<28} {v:5.2f}")
        if args.plot:
            print(f"  plot: {record['scaling_plot']}")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with short errors: one line naming the flag once and where the help is,
    not the whole usage block."""

    def error(self, message: str) -> NoReturn:
        m = re.match(r"argument ([^:]+): (.*)", message, re.S)
        if m:
            flags, rest = m.group(1), m.group(2)
            names = flags.split("/")
            message = rest if any(rest.startswith(n) or f"{n} " in rest for n in names) else f"{flags}: {rest}"
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(flag: str, *, low: float | None = None, high: float | None = None, open_low: bool = True):
    """An argparse type: a finite number in range; the error names the flag."""

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{flag} must be finite, got {text}")
        if low is not None and (x < low or (open_low and x == low)):
            raise argparse.ArgumentTypeError(f"{flag} must be {'>' if open_low else '>='} {low:g}, got {x:g}")
        if high is not None and x > high:
            raise argparse.ArgumentTypeError(f"{flag} must be <= {high:g}, got {x:g}")
        return x

    return parse


def _count(flag: str, low: int = 1):
    def parse(text: str) -> int:
        try:
            k = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer, got {text!r}") from None
        if k < low:
            raise argparse.ArgumentTypeError(f"{flag} must be >= {low}, got {k}")
        return k

    return parse


def _scenario_list() -> str:
    """The shipped scenarios, one per line (for ``run --help``)."""
    try:
        from .scenario import available_scenarios, scenario_description

        shipped = available_scenarios()
        width = max(map(len, shipped), default=0)
        rows = [f"  {name:<{width}}  {scenario_description(path)}" for name, path in shipped.items()]
    except GprojError:  # pragma: no cover - a broken installation
        rows = ["  (none found)"]
    return "shipped scenarios:\n" + "\n".join(rows)


_ROBOT_HELP = (
    "a .urdf or MJCF .xml file, a shipped robot's name (gproj-qp list), or erd:NAME (a robot of "
    "example-robot-data: erd:ur10, erd:talos)"
)


def _add_package_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--package-dir",
        dest="package_dirs",
        action="append",
        default=None,
        metavar="DIR",
        help="a folder holding the ROS packages of a URDF's package:// meshes (or a package's folder); "
        "repeatable; searched before ROS_PACKAGE_PATH, the side file's package_dirs and the folders above the URDF",
    )


def _add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """--backend, --formulation, --solver, --priority-mode: the same for run and view."""
    parser.add_argument(
        "--backend",
        choices=("analytical", "qp"),
        default=None,
        help="analytical: the paper's eq. 5 (no limits); qp: the projector in a QP with torque and joint "
        "limits (default: analytical, or qp when --formulation or --solver is given)",
    )
    parser.add_argument(
        "--formulation",
        choices=("wrench", "dynamics"),
        default=None,
        help="QP formulation: wrench (constrained eq. 5, default) or dynamics (full model, per-task accelerations)",
    )
    parser.add_argument("--solver", default=None, help="QP solver: proxqp (default), a qpsolvers name, casadi:<plugin>")
    parser.add_argument(
        "--priority-mode",
        choices=("weighted", "lexicographic"),
        default=None,
        help="how the QP keeps strict priorities when a limit binds: weighted (one QP, each level 10x the one "
        "below; default) or lexicographic (a cascade: each level optimal given the limits and the levels above)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="gproj-qp",
        description="Hierarchical whole-body torque control with the generalized projector "
        "(Liu, Hak, Padois, ICRA 2015): strict and soft priorities, continuous transitions, QPs with limits.",
    )
    p.add_argument("--version", action="version", version=f"gproj-qp {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    lst = sub.add_parser("list", help="list the shipped scenarios and robots, the backends and installed solvers")
    lst.set_defaults(func=_cmd_list)

    info = sub.add_parser("info", help="print a robot's joints, limits and frames, and which core runs the cycle")
    info.add_argument("robot", nargs="?", default=None, help=_ROBOT_HELP + "; without one, the core alone")
    _add_package_dir(info)
    info.set_defaults(func=_cmd_info)

    render = sub.add_parser("render", help="render a robot at its home posture into a PNG file")
    render.add_argument("robot", help=_ROBOT_HELP)
    _add_package_dir(render)
    render.add_argument("--out", default=None, help="output PNG path (default: <robot name>.png)")
    render.add_argument("--width", type=_count("--width", 16), default=960, help="image width [px]")
    render.add_argument("--height", type=_count("--height", 16), default=720, help="image height [px]")
    render.add_argument("--camera", default=None, help="a camera of the model (default: an overview)")
    render.set_defaults(func=_cmd_render)

    check = sub.add_parser(
        "check-robot",
        help="load a URDF or MJCF file (or a shipped robot): model agreement, limits and where they came "
        "from, frames, the largest stable gains, and an image",
    )
    check.add_argument("robot", help=_ROBOT_HELP)
    _add_package_dir(check)
    check.add_argument("--control-dt", type=_number("--control-dt", low=0.0), default=None,
                       help="control period [s] for the gain bounds (default: the plant step)")  # fmt: skip
    check.add_argument("--frame", action="append", default=None,
                       help="a frame to report the stable gain of (repeatable; default: sites, else leaf links)",
                       )  # fmt: skip
    check.add_argument("--out", default=None, help="image path (default: <robot name>.png)")
    check.add_argument("--no-render", action="store_true", help="skip the image")
    check.set_defaults(func=_cmd_check_robot)

    urdf = sub.add_parser("urdf", help="write a URDF of a robot generated from its MJCF")
    urdf.add_argument("robot", help=_ROBOT_HELP)
    _add_package_dir(urdf)
    urdf.add_argument("--out", default=None, help="output file (default: standard output)")
    urdf.set_defaults(func=_cmd_urdf)

    run = sub.add_parser(
        "run",
        help="simulate a scenario; write log, metrics, Table I and figures",
        epilog=_scenario_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_argument("scenario", help="a shipped scenario (listed below) or a TOML file")
    _add_controller_arguments(run)
    run.add_argument("--robot", default=None, help="run the scenario on this robot instead: " + _ROBOT_HELP)
    _add_package_dir(run)
    run.add_argument("--out", default=None, help="run folder (default runs/<scenario>-<backend>[-<formulation>])")
    run.add_argument(
        "--duration",
        type=_number("--duration", low=0.0),
        default=None,
        help="simulated time [s] (default: the scenario's)",
    )
    run.add_argument(
        "--max-log-gb",
        type=_number("--max-log-gb", low=0.0),
        default=2.0,
        help="refuse a run whose log would exceed this size [GB] (default: %(default)s)",
    )
    run.add_argument(
        "--torque-limit-scale",
        type=_number("--torque-limit-scale", low=0.0, high=10.0),
        default=None,
        help="multiply every torque limit, in (0, 10] (both backends report against it; the QP enforces it)",
    )
    run.add_argument(
        "--contact-transition",
        type=_number("--contact-transition", low=0.0, open_low=False),
        default=None,
        help="duration [s] of every contact release and engagement (eq. 7); 0 switches them abruptly",
    )
    run.add_argument(
        "--contact-switching",
        choices=("blend", "interpolate"),
        default=None,
        help="how a contact switch enters the whole-body QP: blend (the QP at both ends of the switch, torques "
        "blended with s; default) or interpolate (one QP at the interpolated activation)",
    )
    run.add_argument(
        "--wrench-projector",
        choices=("dynamic", "kinematic"),
        default=None,
        help="the whole-body wrench formulation's projectors: dynamic (in the contact-constrained inertia's "
        "metric; default) or kinematic (paper eq. 5's joint-space projector; falls on the shipped G1 scenarios)",
    )
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    run.add_argument("--video", action="store_true", help="render an MP4 offscreen (needs the 'video' extra)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--mass-scale",
        type=_number("--mass-scale", low=0.0),
        default=None,
        help="plant link masses and inertias x this (a model mismatch)",
    )
    run.add_argument(
        "--payload-mass",
        type=_number("--payload-mass", low=0.0, open_low=False),
        default=None,
        help="a payload [kg] at the flange that the model does not know",
    )
    run.add_argument(
        "--q-noise",
        type=_number("--q-noise", low=0.0, open_low=False),
        default=None,
        help="white noise [rad] on the measured joint positions",
    )
    run.add_argument(
        "--latency",
        type=_count("--latency", 0),
        default=None,
        help="control latency [cycles]: each torque reaches the motors this many cycles late",
    )
    run.set_defaults(func=_cmd_run)

    sweep = sub.add_parser(
        "sweep",
        help="many closed-loop runs of a scenario, parameters gridded or drawn (local processes or Ray)",
        epilog=_sweep_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sweep.add_argument("spec", help="a shipped sweep (listed below) or a sweep spec TOML file")
    sweep.add_argument("--executor", choices=("local", "ray"), default="local", help="local processes (default) or Ray")
    sweep.add_argument("--address", default=None, help="a Ray cluster's address (default: start a local Ray)")
    sweep.add_argument("--workers", type=_count("--workers"), default=2, help="runs at a time (default: %(default)s)")
    sweep.add_argument("--out", default=None, help="output folder (default sweeps/<name>); rerun it to resume")
    sweep.add_argument(
        "--samples", type=_count("--samples"), default=None, help="random draws per grid point (default: the spec's)"
    )
    sweep.add_argument(
        "--max-runs",
        type=_count("--max-runs"),
        default=None,
        help=f"refuse a sweep of more runs (default: the spec's max_runs, else {_max_runs()})",
    )
    sweep.add_argument("--retry-failed", action="store_true", help="also rerun the failed and crashed runs")
    sweep.add_argument("--no-figures", action="store_true", help="skip the figures")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_cmd_sweep)

    view = sub.add_parser(
        "view",
        help="run a scenario live in the browser (robot, targets, priority heatmap, plots), priorities changed live",
        description="Serve a page on 127.0.0.1 (the port printed) showing the scenario simulated live. Priority "
        "changes made on the page start an eq. 7 transition at the next cycle. Needs the 'viz' extra: "
        "pip install 'gproj-qp[viz]'.",
        epilog=_scenario_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    view.add_argument("scenario", nargs="?", default=None, help="a shipped scenario or a TOML file")
    view.add_argument("--replay", default=None, metavar="RUN_DIR", help="scrub a recorded run folder instead")
    _add_controller_arguments(view)
    view.add_argument("--robot", default=None, help="run the scenario on this robot instead: " + _ROBOT_HELP)
    _add_package_dir(view)
    view.add_argument("--speed", type=_number("--speed", low=0.0), default=1.0, help="x real time (default: 1)")
    view.add_argument("--duration", type=_number("--duration", low=0.0), default=None, help="simulated time [s]")
    view.add_argument("--paused", action="store_true", help="start paused (resume or step on the page)")
    view.add_argument("--out", default=None, help="run folder for the log (default runs/<scenario>/view-<backend>...)")
    view.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default: %(default)s); another than loopback needs --allow-remote",
    )
    view.add_argument(
        "--allow-remote",
        action="store_true",
        help="serve on a non-loopback --host (0.0.0.0...), guarded by a token printed at start",
    )
    view.add_argument("--port", type=_count("--port", 0), default=0, help="port (default: a free one, printed)")
    view.add_argument("--mujoco-viewer", action="store_true", help="also open MuJoCo's viewer (needs a display)")
    view.set_defaults(func=_cmd_view)

    soak = sub.add_parser(
        "soak", help="long run with random priority events and targets; invariants checked every cycle"
    )
    soak.add_argument(
        "--minutes", type=_number("--minutes", low=0.0), default=10.0, help="simulated minutes (default: %(default)s)"
    )
    soak.add_argument(
        "--seconds", type=_number("--seconds", low=0.0), default=None, help="simulated seconds (overrides --minutes)"
    )
    soak.add_argument(
        "--backend", choices=("analytical", "qp", "all"), default="all", help="backend(s) to soak (default: all)"
    )
    soak.add_argument("--formulation", choices=("wrench", "dynamics"), default=None, help="QP formulation")
    soak.add_argument("--seed", type=int, default=0, help="seed of the random schedule of events (default: 0)")
    soak.add_argument("--json", action="store_true", help="print the reports as JSON")
    soak.add_argument("--quiet", action="store_true", help="no progress bar")
    soak.set_defaults(func=_cmd_soak)

    demo = sub.add_parser("demo", help="the main job: both paper experiments with every backend, into runs/")
    demo.add_argument("--out", default="runs", help="root folder (default: %(default)s)")
    demo.add_argument(
        "--duration",
        type=_number("--duration", low=0.0),
        default=None,
        help="simulated time per run [s] (default: full)",
    )
    demo.add_argument("--video", action="store_true", help="also render videos (needs the 'video' extra)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="time the control cycle of every backend (medians, p99, vs a naive baseline)")
    bench.add_argument(
        "--cycles",
        type=_count("--cycles", 50),
        default=4000,
        help="control cycles replayed per backend (default: %(default)s)",
    )
    bench.add_argument("--solvers", default=None, help="comma-separated QP solvers (default: proxqp, daqp, quadprog)")
    bench.add_argument("--scaling", action="store_true", help="also time synthetic chains (n, nt) and fit growth")
    bench.add_argument(
        "--scaling-cycles", type=_count("--scaling-cycles"), default=200, help="cycles per scaling point"
    )
    bench.add_argument("--plot", default=None, help="write the scaling log-log plot to this PNG")
    bench.add_argument("--json", action="store_true", help="print one JSON record with every figure and the machine")
    bench.set_defaults(func=_cmd_bench)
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
    except BrokenPipeError:  # the reader went away (``gproj-qp info lwr4 | head``): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's flush at exit would fail on the closed pipe again
        return 141  # a shell's status for a process ended by SIGPIPE (128 + 13)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
