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


def best_level_wrench(robot, ctrl, stack, q, dq, t, order, fixed):
    """The best wrench of task ``order[k]`` (``k = len(fixed)``) under the limits alone, the
    tasks above it holding the wrenches ``fixed`` (name -> w): an independent QP (quadprog
    through qpsolvers) built here from the model, in ``(w, z)`` with
    ``tau = g + sum_above P_j J_j^T w_j + P_k J_k^T w + N_k z`` (classical projectors by
    numpy's pinv: ``P_k`` onto the null space of the tasks above, ``N_k`` of those and the
    task), torque limits and the controller's joint bounds (``JointLimitBounds``) hard,
    cost ``||w - w*||`` in the acceleration metric (``(P_k J_k^T)^T M~^-1 (P_k J_k^T)`` plus
    1e-3 of its mean eigenvalue without the projector, as the wrench formulation defines
    it). Returns ``(w, w*)``, or ``(None, w*)`` if the QP has no solution."""
    import qpsolvers

    from gproj_qp import RobotState

    st = RobotState(robot)
    st.update(q, dq)
    terms = {name: stack.task(name).compute(st, t) for name in order}
    n = robot.nv
    k = len(fixed)
    name = order[k]
    J = terms[name].jacobian
    w_star = stack.task(name).wrench(terms[name])

    def null(rows):
        if not rows:
            return np.eye(n)
        A = np.vstack([terms[r].jacobian for r in rows])
        return np.eye(n) - np.linalg.pinv(A, rcond=1e-10) @ A

    tau_fixed = st.gravity.copy()
    for j, other in enumerate(order[:k]):
        tau_fixed += null(order[:j]) @ terms[other].jacobian.T @ fixed[other]
    Pk = null(order[:k])
    Nk = null(order[: k + 1])
    Mt = st.mass_matrix + ctrl.dt * np.diag(robot.damping)
    Minv = np.linalg.inv(Mt)
    G = Pk @ J.T
    T = G.T @ Minv @ G
    ref = np.trace(J @ Minv @ J.T) / J.shape[0]
    W = 0.5 * (T + T.T) + 1e-3 * ref * np.eye(J.shape[0])
    m = J.shape[0]
    B = np.hstack([G, Nk])  # tau - tau_fixed = B [w; z]
    H = np.zeros((m + n, m + n))
    H[:m, :m] = W
    H[m:, m:] = 1e-12 * np.eye(n)
    f = np.concatenate([-W @ w_star, np.zeros(n)])
    bias = st.nonlinear_effects + robot.damping * dq
    lo, hi = ctrl.joint_bounds.acceleration_bounds(q, dq)
    K = Minv @ B
    a0 = Minv @ (tau_fixed - bias)
    lim = ctrl.tau_limit
    Gi = np.vstack([B, -B, K, -K])
    h = np.concatenate([lim - tau_fixed, lim + tau_fixed, hi - a0, a0 - lo])
    x = qpsolvers.solve_qp(H, f, Gi, h, solver="quadprog")
    return (None if x is None else x[:m]), w_star
