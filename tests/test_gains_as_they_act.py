"""Gains checked as they act (issue 32): the stack's tasks are checked together (their
stiffness and damping summed on the joints they share), not one at a time. The audit's
finding is reproduced unchecked (the closed loop diverges) and refused checked; the largest
stable value a refusal names is checked against the simulated plant."""

from __future__ import annotations

import re

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.gains import gain_margins

WRIST_DT = 2e-3  # the audit's control period
SHARED = ["j5", "j6", "j7"]  # the light distal joints the three posture tasks share


@pytest.fixture(scope="module")
def lwr():
    return g.load_robot("lwr4")


def _peak_speed(ctrl, duration, joints=slice(4, 7), *, late=None):
    """Largest |dq| [rad/s] of the simulated plant (over the last ``late`` s if given), from
    a small kick of the distal joints."""
    dq0 = np.zeros(7)
    dq0[4:] = 0.01
    log = g.Simulation(ctrl, dq0=dq0).run(duration, log=True).log
    dq = np.abs(log["dq"][:, joints])
    if late is not None:
        dq = dq[log["t"] > log["t"][-1] - late]
    return float(dq.max())


def _number(pattern, text):
    return float(re.search(pattern, text).group(1))


def _shared_scale(robot, dt):
    """The factor that puts kp = 1, kd = 0.1 on SHARED at 0.45 of the stable bound (the audit's case)."""
    probe = g.PostureTask("probe", robot, joints=SHARED, kp=1.0, kd=0.1)
    return 0.45 / gain_margins(robot, [probe], dt)[0].margin


def _three(robot, c, priority, **kw):
    tasks = [g.PostureTask(f"p{i}", robot, joints=SHARED, kp=1.0 * c, kd=0.1 * c, **kw) for i in range(3)]
    return g.TaskStack(tasks, priority=priority)


# ---------------------------------------------------------------- (b) tasks checked together
def test_three_posture_tasks_each_stable_alone_diverge_together_unchecked(lwr):
    c = _shared_scale(lwr, WRIST_DT)
    ctrl = g.make_controller("analytical", lwr, _three(lwr, c, "p0, p1, p2"), control_dt=WRIST_DT, check_gains="off")
    assert [round(m.margin, 3) for m in ctrl.check_gains("warn")] == [0.45, 0.45, 0.45]  # each alone: stable
    assert _peak_speed(ctrl, 0.5) > 20.0  # 37.7 rad/s measured (the audit: 28.8)


def test_three_posture_tasks_each_stable_alone_are_refused_together(lwr):
    c = _shared_scale(lwr, WRIST_DT)
    with pytest.raises(g.GainError) as err:
        g.make_controller("analytical", lwr, _three(lwr, c, "p0, p1, p2"), control_dt=WRIST_DT)
    msg = str(err.value)
    assert "the stack's kp, kd summed over its tasks at a control period of 2 ms are unstable" in msg
    assert "growing on joint j7" in msg and "each task alone: margin 'p0' 0.45, 'p1' 0.45, 'p2' 0.45" in msg
    scale = _number(r"every task's kp, kd scaled by ([0-9.]+) at most", msg)
    assert scale == pytest.approx(1.0 / 1.35, rel=0.01)  # 3 x 0.45 of the bound
    for factor, bounded in ((0.9, True), (1.1, False)):  # the named factor is the plant's
        free = g.make_controller("analytical", lwr, _three(lwr, factor * scale * c, "p0, p1, p2"),
                                 control_dt=WRIST_DT, check_gains="off")  # fmt: skip
        assert (_peak_speed(free, 1.0, late=0.1) < 0.05) == bounded, factor
    # strictly ordered on the same joints, only the top one acts: stable
    ctrl = g.make_controller("analytical", lwr, _three(lwr, c, "p0 > p1 > p2"), control_dt=WRIST_DT)
    assert ctrl.stack_margins[0].margin == pytest.approx(0.45, rel=0.01)
