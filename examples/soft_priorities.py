"""Soft priorities: a sweep of a fixed alpha between two conflicting tasks.

The end-effector and the elbow targets of the paper's experiment conflict (both cannot
be reached). With the posture strictly below both, the priority between them is fixed at
``alpha[elbow, ee] = a`` and ``alpha[ee, elbow] = 1 - a`` for a in [0, 1]: a = 1 is
ee > elbow, a = 0 is elbow > ee, and in between the two share. The steady-state error
of each task is plotted against a.

Usage: python examples/soft_priorities.py [--out runs/soft] [--short]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import gproj_qp as g
from gproj_qp.controllers import make_controller
from gproj_qp.simulation import Simulation


def steady_errors(robot: g.Robot, a: float, duration: float) -> tuple[float, float]:
    tasks = [
        g.PostureTask("posture", robot, kp=5.0, kd=0.01),
        g.PositionTask("ee", robot, "ee", [0.6762, 0.047, 0.3781], kp=300.0, kd=80.0),
        g.PositionTask("elbow", robot, "elbow", [0.0866, 0.0, 0.701], kp=300.0, kd=80.0),
    ]
    names = [t.name for t in tasks]
    A = g.PriorityMatrix.from_spec(
        names, "ee > posture, elbow > posture", soft={("elbow", "ee"): a, ("ee", "elbow"): 1 - a}
    )
    stack = g.TaskStack(tasks, priority=A)
    log = Simulation(make_controller("analytical", robot, stack)).run(duration).log
    last = log["t"] >= duration - 0.5
    return float(log["err_norm"][last, 1].mean()), float(log["err_norm"][last, 2].mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Steady-state errors of two conflicting tasks against a soft alpha.")
    p.add_argument("--out", default="runs/soft")
    p.add_argument("--short", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = g.load_robot("lwr4")
    alphas = np.linspace(0.0, 1.0, 3 if args.short else 11)
    duration = 1.5 if args.short else 8.0
    res = [steady_errors(robot, float(a), duration) for a in alphas]
    for a, (e_ee, e_el) in zip(alphas, res):
        print(f"alpha[elbow, ee] = {a:4.2f}: ee error {e_ee:.4f} m, elbow error {e_el:.4f} m")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(alphas, [r[0] for r in res], "o-", label="ee")
    ax.plot(alphas, [r[1] for r in res], "s-", label="elbow")
    ax.set_xlabel(r"$\alpha_{elbow,ee}$ (1: ee > elbow, 0: elbow > ee; $\alpha_{ee,elbow} = 1 - \alpha_{elbow,ee}$)")
    ax.set_ylabel("steady-state error [m]")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "soft_sweep.png", dpi=120)
    print(f"wrote {out / 'soft_sweep.png'}")
    # monotone trade-off: more priority, less error
    ee = np.array([r[0] for r in res])
    return 0 if ee[-1] < ee[0] else 1


if __name__ == "__main__":
    sys.exit(main())
