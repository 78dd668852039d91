"""What the constrained QP buys over the paper's analytical controller.

Runs each scenario with the analytical backend (paper eq. 5) and the QP backend
(``wrench``, the constrained eq. 5, and ``dynamics``), then writes per scenario:

* ``<scenario>/errors.png``  -- alphas and task errors of every backend, overlaid;
* ``<scenario>/torques.png`` -- commanded torques against the limits in force;
* ``<scenario>/joints.png``  -- joint positions against their limits;

and ``compare.md``: for every scenario and backend, the top task's steady-state error per
phase, tracking RMS, max torque ratio, joint-limit excursion, fallback cycles and the
median / p99 cycle time, plus how closely the backends agree where no limit binds.

Usage::

    python examples/compare_constrained_vs_analytical.py [--out runs/compare] [--short]
        [--scenarios icra2015-static,joint-limit] [--formulations wrench,dynamics]

``--short`` simulates a few seconds of each scenario (the tests run it that way).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from gproj_qp.experiment import run_data, run_scenario
from gproj_qp.figures import plot_joints, plot_priorities_errors, plot_torques
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario

SCENARIOS = {
    "icra2015-static": "the paper's sequence, static targets, nominal limits",
    "icra2015-lemniscate": "the paper's sequence, end-effector on a lemniscate, nominal limits",
    "icra2015-tight-limits": "0.3 s priority changes with every torque limit x0.2 (they bind)",
    "joint-limit": "a posture target 0.3 rad beyond the elbow joint's range",
    "icra2015-fast-swap": "0.3 s priority changes at nominal limits (stresses the torques)",
}


def run_one(name: str, out: Path, formulations: list[str], duration: float | None) -> dict:
    sc = load_scenario(name)
    combos = [("analytical", {})] + [("qp", {"formulation": f}) for f in formulations]
    runs = {}
    for backend, opts in combos:
        label = backend if not opts else f"qp/{opts['formulation']}"
        folder = out / name / label.replace("/", "-")
        outcome = run_scenario(sc, backend, folder, duration=duration, figures=False, controller_options=opts)
        runs[label] = {"metrics": outcome.metrics, "log": load_log(outcome.folder)}  # a new folder if one held a run
    lim = np.array(runs["analytical"]["metrics"]["torque_limits"])
    data = [run_data(sc, r["log"], label, lim) for label, r in runs.items()]
    title = f"{name}: {SCENARIOS.get(name, '')}"
    plot_priorities_errors(data, out / name / "errors.png", title=title)
    plot_torques(data, out / name / "torques.png", title=f"{name}: commanded torques (dashed: limits in force)")
    plot_joints(data, out / name / "joints.png", title=f"{name}: joint positions (dashed: position limits)")
    return runs


def agreement(runs: dict) -> dict:
    """How closely analytical and qp/wrench agree: torque and steady-state differences."""
    if "qp/wrench" not in runs:
        return {}
    a, b = runs["analytical"], runs["qp/wrench"]
    n = min(a["log"]["t"].size, b["log"]["t"].size)
    dtau = float(np.max(np.abs(a["log"]["tau_cmd"][:n] - b["log"]["tau_cmd"][:n])))
    dss = 0.0
    for pa, pb in zip(a["metrics"]["phases"], b["metrics"]["phases"]):
        for k, v in pa["steady_state_error"].items():
            if v is not None and pb["steady_state_error"].get(k) is not None:
                dss = max(dss, abs(v - pb["steady_state_error"][k]))
    frac = float(np.mean(b["log"]["unconstrained"][:n]))
    return {"max_torque_difference": dtau, "max_steady_state_difference": dss, "qp_unconstrained_fraction": frac}


def fmt(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.1e}" if abs(x) < 1e-2 else f"{x:.3g}"


def table(name: str, runs: dict) -> list[str]:
    lines = [
        f"## {name}",
        "",
        SCENARIOS.get(name, ""),
        "",
        "| backend | top task steady-state error per phase | tracking RMS of the top task (worst phase) | "
        "max torque / limit | joint-limit excursion [rad] | fallback cycles | cycle median / p99 [us] |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, r in runs.items():
        m = r["metrics"]
        tops, rms = [], []
        for ph in m["phases"]:
            for t in ph["top_tasks"]:
                v = ph["steady_state_error"].get(t)
                tops.append(f"{t} {fmt(v)}")
                if ph["tracking_rms"].get(t) is not None:
                    rms.append(ph["tracking_rms"][t])
        ct = m["control_time_us"]
        lines.append(
            f"| {label} | {'; '.join(tops)} | {fmt(max(rms) if rms else None)} | {m['max_torque_ratio']:.3f} | "
            f"{fmt(m['joint_limit_violation'])} | {m['fallback_cycles']} | {ct['median']:.0f} / {ct['p99']:.0f} |"
        )
    ag = agreement(runs)
    if ag:
        lines += [
            "",
            f"analytical vs qp/wrench: max |torque difference| {ag['max_torque_difference']:.2e} N m, "
            f"max steady-state difference {ag['max_steady_state_difference']:.2e}; the QP solved "
            f"{100 * (1 - ag['qp_unconstrained_fraction']):.1f} % of the cycles (elsewhere no constraint "
            "was active and its torque is eq. 5 exactly).",
        ]
    lines += ["", f"![errors]({name}/errors.png) ![torques]({name}/torques.png) ![joints]({name}/joints.png)", ""]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/compare", help="output folder (default: %(default)s)")
    p.add_argument("--short", action="store_true", help="a few simulated seconds per scenario")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenario names")
    p.add_argument("--formulations", default="wrench,dynamics", help="QP formulations to compare")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Constrained QP vs the paper's analytical controller",
        "",
        "Generated by `examples/compare_constrained_vs_analytical.py`" + (" (short mode)" if args.short else ""),
        "",
    ]
    summary = {}
    for name in args.scenarios.split(","):
        duration = None
        if args.short:
            duration = 2.0 if name == "joint-limit" else 6.5
        print(f"{name} ...", flush=True)
        runs = run_one(name, out, [f for f in args.formulations.split(",") if f], duration)
        lines += table(name, runs)
        summary[name] = {
            label: {k: r["metrics"][k] for k in ("max_torque_ratio", "joint_limit_violation", "fallback_cycles")}
            for label, r in runs.items()
        }
        summary[name]["agreement"] = agreement(runs)
    (out / "compare.md").write_text("\n".join(lines))
    (out / "compare.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {out / 'compare.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
