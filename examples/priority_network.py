"""A priority network, not a ladder: the paper's example 1 > 2 > 3, 4 > 5 > 6 and 2 > 5.

Six 2-D position tasks (x and z of six points) on a 14-joint planar-ish chain, in two
ladders linked by one relation; every other pair is free. The script checks the
network's meaning on the projectors at the initial state (a strictly lower task never
acts in a higher task's row space; a free pair does not constrain each other), runs the
stack with the analytical controller and plots every task's error.

Usage: python examples/priority_network.py [--out runs/network] [--short]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import gproj_qp as g
from gproj_qp.bench import chain_mjcf
from gproj_qp.controllers import make_controller
from gproj_qp.simulation import Simulation

SITES = {"1": "s13", "2": "s10", "3": "s7", "4": "s11", "5": "s8", "6": "s5"}


def build(robot: g.Robot) -> g.TaskStack:
    # reachable targets: where the points are at another configuration of the chain
    q_goal = np.linspace(0.5, -0.3, robot.nv) * np.tile([1.0, 1.0, 0.2], 5)[: robot.nv]
    st = robot.state(q_goal)
    targets = {k: st.frame_position(robot.frame_id(s)).copy() for k, s in SITES.items()}
    tasks = [g.PositionTask(k, robot, SITES[k], targets[k], axes="xz", kp=200.0, kd=20.0) for k in "123456"]
    tasks.append(g.PostureTask("posture", robot, kp=1.0, kd=0.1))
    A = g.PriorityMatrix.from_spec([*"123456", "posture"], "1 > 2 > 3, 4 > 5 > 6, 2 > 5, 3 > posture, 6 > posture")
    return g.TaskStack(tasks, priority=A)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="The paper's priority network on a 14-joint chain.")
    p.add_argument("--out", default="runs/network")
    p.add_argument("--short", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "chain14.xml"
        path.write_text(chain_mjcf(14))
        robot = g.Robot.from_mjcf(path)
        robot_q0 = np.linspace(0.2, -0.2, 14) * np.tile([1, 1, 0], 5)[:14]
        stack = build(robot)
        A = stack.priority_at(0.0)
        print("strict relations:", ", ".join(f"{h} > {lo}" for h, lo in A.strict_pairs()))
        print("1 and 5:", A.relation("1", "5"), "(not transitive across ladders)")
        # the network's meaning, on the projectors at the initial state
        st = robot.state(robot_q0)
        Js = [t.compute(st, 0.0).jacobian for t in stack.tasks]
        P = g.task_projectors(Js, A.values)
        worst = max(np.abs(Js[A.index(h)] @ P[A.index(lo)]).max() for h, lo in A.strict_pairs())
        print(f"max |J_h P_l| over the strict pairs: {worst:.1e} (0: lower tasks never act on higher ones)")
        ctrl = make_controller("analytical", robot, stack)
        log = Simulation(ctrl, q0=robot_q0).run(1.0 if args.short else 6.0).log
        final = dict(zip(stack.names, log["err_norm"][-1]))
        print("final errors [m]:", ", ".join(f"{k} {v:.3f}" for k, v in final.items() if k != "posture"))
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4))
        for k, name in enumerate(stack.names[:-1]):
            ax.plot(log["t"], log["err_norm"][:, k], label=f"task {name}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position error [m]")
        ax.set_title("1 > 2 > 3, 4 > 5 > 6, 2 > 5 (other pairs free) on a 14-joint chain", fontsize=9)
        ax.legend(ncol=3, fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "network_errors.png", dpi=120)
        print(f"wrote {out / 'network_errors.png'}")
        if worst > 1e-9:
            print("error: a strictly lower task acts on a higher one", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
