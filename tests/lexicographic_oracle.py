"""An independent lexicographic solver of the paper's static problem, kept as a test oracle.

The LWR's forward kinematics are written here symbolically in casadi from the chain's
numbers (offsets along z, joint axes; lwr4_facts.md), independently of Pinocchio and of
the MJCF parser. The hierarchy is solved level by level with IPOPT: minimise the squared
error of a level subject to every higher level keeping its optimum (a cascade of NLPs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np

OFFSETS = [0.1020, 0.2085, 0.1915, 0.2085, 0.1915, 0.1985, 0.0780]  # [m], along the parent's z
AXES = [(0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1)]


def _rot(axis, a):
    c, s = ca.cos(a), ca.sin(a)
    x, y, z = axis
    k = 1 - c
    return ca.vertcat(
        ca.horzcat(c + x * x * k, x * y * k - z * s, x * z * k + y * s),
        ca.horzcat(y * x * k + z * s, c + y * y * k, y * z * k - x * s),
        ca.horzcat(z * x * k - y * s, z * y * k + x * s, c + z * z * k),
    )


def lwr_points(q) -> dict:
    """Elbow (link4 origin) and flange (link7 origin) positions [m] in the base frame."""
    R = ca.DM.eye(3)
    p = ca.DM.zeros(3)
    out = {}
    for i in range(7):
        p = p + R @ ca.DM([0, 0, OFFSETS[i]])
        R = R @ _rot(AXES[i], q[i])
        if i == 3:
            out["elbow"] = p
    out["ee"] = p
    return out


def lexicographic_solution(
    order: Sequence[str],
    targets: Mapping[str, np.ndarray],
    q_init: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    *,
    slack: float = 1e-9,
) -> tuple[np.ndarray, dict[str, float]]:
    """Cascade of NLPs from ``q_init``; returns (q, {task: optimal error norm})."""
    q = ca.SX.sym("q", 7)
    pts = lwr_points(q)
    err = {"ee": pts["ee"] - targets["ee"], "elbow": pts["elbow"] - targets["elbow"], "posture": q - targets["posture"]}
    cons: list = []
    ubg: list[float] = []
    x0 = np.array(q_init, dtype=float)
    values: dict[str, float] = {}
    opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-12, "ipopt.max_iter": 3000}
    for name in order:
        f = ca.sumsqr(err[name])
        g = ca.vertcat(*cons) if cons else ca.SX(0, 1)
        solver = ca.nlpsol("level", "ipopt", {"x": q, "f": f, "g": g}, opts)
        res = solver(x0=x0, lbx=q_min, ubx=q_max, lbg=[-np.inf] * len(cons), ubg=ubg)
        x0 = np.array(res["x"]).ravel()
        f_star = float(res["f"])
        values[name] = float(np.sqrt(max(f_star, 0.0)))
        cons.append(f)
        ubg.append(f_star + slack)
    return x0, values
