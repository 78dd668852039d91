"""Smooth insertion and deletion of a task, against abrupt ones.

The LWR holds its end-effector (ee > posture); the elbow task is inserted on top at
t = 2 s and removed at t = 6 s, once through the paper's eq. 7 over 1 s (``alpha_ii``
ramps) and once abruptly (over one 1 ms cycle, what a stack without the generalized
projector does). The torques before, during and after are plotted; the largest torque
step per cycle is printed for both.

Usage: python examples/insertion_deletion.py [--out runs/insertion] [--short]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import gproj_qp as g
from gproj_qp.controllers import make_controller
from gproj_qp.figures import RunData, plot_torque_window
from gproj_qp.simulation import Simulation


def run(robot: g.Robot, ramp: float, duration: float) -> dict:
    stack = g.TaskStack()
    stack.add(g.PostureTask("posture", robot, kp=5.0, kd=0.01))
    stack.add(g.PositionTask("ee", robot, "ee", [0.6762, 0.047, 0.3781], kp=300.0, kd=80.0))
    stack.add(g.PositionTask("elbow", robot, "elbow", [0.0866, 0.0, 0.701], kp=300.0, kd=80.0), active=False)
    stack.set_priority("ee > posture")
    stack.insert("elbow", start=2.0, duration=ramp, above=["ee", "posture"])
    stack.remove("elbow", start=6.0, duration=ramp)
    ctrl = make_controller("analytical", robot, stack)
    log = Simulation(ctrl).run(duration).log
    return {"stack": stack, "log": log}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Smooth vs abrupt insertion and deletion of a task.")
    p.add_argument("--out", default="runs/insertion")
    p.add_argument("--short", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = g.load_robot("lwr4")
    duration = 3.5 if args.short else 9.0
    rows = []
    for label, ramp in (("smooth (eq. 7, 1 s)", 1.0), ("abrupt (1 ms)", 0.001)):
        r = run(robot, ramp, duration)
        log, stack = r["log"], r["stack"]
        step = float(np.max(np.abs(np.diff(log["tau_cmd"], axis=0))))
        rows.append((label, step))
        data = RunData(
            label,
            log,
            stack.names,
            [t.units for t in stack.tasks],
            stack.block_sizes,
            robot.joint_names,
            robot.tau_max,
            robot.q_min,
            robot.q_max,
            [(tr.t1, tr.t2) for tr in stack.schedule.transitions],
        )
        name = "smooth" if ramp > 0.01 else "abrupt"
        plot_torque_window(
            [data],
            out / f"torques_{name}.png",
            1.0,
            min(duration, 8.0),
            title=f"elbow task inserted at 2 s and removed at 6 s: {label}",
        )
    for label, step in rows:
        print(f"{label:<22} largest torque step per 1 ms cycle: {step:.3f} N m")
    print(f"wrote {out}/torques_smooth.png and {out}/torques_abrupt.png")
    return 0 if rows[0][1] < rows[1][1] else 1


if __name__ == "__main__":
    sys.exit(main())
