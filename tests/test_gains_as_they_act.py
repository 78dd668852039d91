"""Gains checked as they act (issue 32): a gain, a weight or a priority changed after a
controller is built is checked before the next cycle uses it, and the stack's tasks are
checked together (their stiffness and damping summed on the joints they share), not one at
a time. Each audit finding is reproduced unchecked (the closed loop diverges) and refused
checked; the largest stable value a refusal names is checked against the simulated plant."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.changes import CHANGES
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


def _wrist(robot, kd=0.1):
    return g.TaskStack([g.PostureTask("wrist", robot, joints=["j7"], kp=1.0, kd=kd)], priority="wrist")


def _shared_scale(robot, dt):
    """The factor that puts kp = 1, kd = 0.1 on SHARED at 0.45 of the stable bound (the audit's case)."""
    probe = g.PostureTask("probe", robot, joints=SHARED, kp=1.0, kd=0.1)
    return 0.45 / gain_margins(robot, [probe], dt)[0].margin


def _three(robot, c, priority, **kw):
    tasks = [g.PostureTask(f"p{i}", robot, joints=SHARED, kp=1.0 * c, kd=0.1 * c, **kw) for i in range(3)]
    return g.TaskStack(tasks, priority=priority)


# ---------------------------------------------------------------- (a) a gain changed after construction
def test_a_kd_raised_on_the_light_wrist_after_construction_diverges_unchecked(lwr):
    ctrl = g.make_controller("analytical", lwr, _wrist(lwr), control_dt=WRIST_DT, check_gains="off")
    ctrl.stack["wrist"].kd = 5.0  # the audit's change: taken without a word
    assert _peak_speed(ctrl, 0.3) > 20.0  # 37.7 rad/s measured


def test_a_kd_raised_on_the_light_wrist_after_construction_is_refused(lwr):
    stack = _wrist(lwr)
    ctrl = g.make_controller("analytical", lwr, stack, control_dt=WRIST_DT)
    assert ctrl.compiled_cycle
    task = stack["wrist"]
    q, dq = lwr.q0 + 0.02, np.full(7, 0.03)
    tau = ctrl.compute(q, dq, 0.01).tau.copy()
    kd, rev, changes = task.kd, task._rev, CHANGES[0]
    with pytest.raises(g.GainError) as err:
        task.kd = 5.0
    msg = str(err.value)
    assert "task 'wrist': kd = 5 refused (controller 'analytical', control period 2 ms)" in msg
    assert "unstable" in msg and "growing on joint j7" in msg and "the old value stays in force" in msg
    # exactly as before: the same gain, no revision, no change counted: the core never saw it
    assert task.kd is kd and task._rev == rev and CHANGES[0] == changes
    assert np.array_equal(ctrl.compute(q, dq, 0.012).tau, tau)
    assert ctrl.stack_margins[0].stable and ctrl.stack_margins[0].margin == pytest.approx(0.1, rel=0.01)
    # the largest stable value it names is the plant's: 0.9 of it settles, 1.2 of it grows
    kd_max = _number(r"the largest stable kd = ([0-9.e+-]+)", msg)
    assert 0.9 < kd_max < 1.2  # 2 m / T + d = 1.07 N m s/rad on the LWR's wrist
    for factor, bounded in ((0.9, True), (1.2, False)):
        free = g.make_controller("analytical", lwr, _wrist(lwr, factor * kd_max), control_dt=WRIST_DT,
                                 check_gains="off")  # fmt: skip
        assert (_peak_speed(free, 0.6, late=0.1) < 0.05) == bounded, factor
    task.kd = 0.9 * kd_max  # a stable change is made, and the compiled cycle takes it
    assert task.kd.value == pytest.approx(0.9 * kd_max) and task._rev == rev + 1
    assert not np.array_equal(ctrl.compute(q, dq, 0.014).tau, tau)


def test_every_controller_using_the_task_checks_it_and_warn_logs_instead(lwr, caplog):
    stack = _wrist(lwr)
    fast = g.make_controller("analytical", lwr, stack)  # 1 ms: stable up to 1.14 N m s/rad (2 ms: 1.01)
    warn = g.make_controller("qp", lwr, stack, control_dt=WRIST_DT, check_gains="warn")
    with caplog.at_level(logging.WARNING, logger="gproj_qp.gains"):
        stack["wrist"].kd = 1.07
    assert stack["wrist"].kd.value == 1.07
    assert "kd = 1.07 made although unstable (controller 'qp', control period 2 ms)" in caplog.text
    assert "check_gains='warn'" in caplog.text
    strict = g.make_controller("analytical", lwr, _wrist(lwr), control_dt=WRIST_DT)
    with pytest.raises(g.GainError, match="control period 2 ms"):
        strict.stack["wrist"].kd = 1.07
    warn.check_gains_mode = "off"  # read at the change: nothing checked, nothing logged
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="gproj_qp.gains"):
        stack["wrist"].kd = 1.08
    assert stack["wrist"].kd.value == 1.08 and caplog.text == ""
    with pytest.raises(g.GainError, match="controller 'analytical', control period 1 ms"):
        stack["wrist"].kd = 5.0  # beyond the 1 ms bound too
    del fast  # dropped: it checks nothing any more
    stack["wrist"].kd = 5.0


def test_gains_set_together_are_checked_as_one_change(lwr):
    stack = _wrist(lwr)
    ctrl = g.make_controller("analytical", lwr, stack, control_dt=WRIST_DT)
    task = stack["wrist"]
    kp, kd, rev = task.kp, task.kd, task._rev
    with pytest.raises(g.GainError, match=r"kp = 2, kd = 5 refused.*the largest stable kp = [0-9.]+ and kd = "):
        task.set_gains(kp=2.0, kd=5.0)
    assert task.kp is kp and task.kd is kd and task._rev == rev
    task.set_gains(kp=2.0, kd=0.5)
    assert (task.kp.value, task.kd.value, task._rev) == (2.0, 0.5, rev + 1)
    task.set_auto_gains(lwr, bandwidth=2.0)  # four gains at once on a watched task
    assert ctrl.compute(lwr.q0, np.zeros(7), 0.0).ok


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


# ---------------------------------------------------------------- a priority change, an insertion
def test_a_priority_change_that_frees_the_tasks_diverges_unchecked(lwr):
    c = _shared_scale(lwr, WRIST_DT)
    stack = _three(lwr, c, "p0 > p1 > p2")
    ctrl = g.make_controller("analytical", lwr, stack, control_dt=WRIST_DT, check_gains="off")
    stack.transition_to("p0, p1, p2", start=0.1, duration=0.1)
    dq0 = np.zeros(7)
    dq0[4:] = 0.01
    log = g.Simulation(ctrl, dq0=dq0).run(0.5, log=True).log
    assert np.abs(log["dq"][log["t"] < 0.1]).max() <= 0.0100001  # strict: settled
    assert np.abs(log["dq"][log["t"] > 0.3]).max() > 20.0  # free after 0.2 s: 37.7 rad/s


def test_a_priority_change_or_an_insertion_that_makes_the_sum_unstable_is_refused(lwr):
    c = _shared_scale(lwr, WRIST_DT)
    stack = _three(lwr, c, "p0 > p1 > p2")
    ctrl = g.make_controller("analytical", lwr, stack, control_dt=WRIST_DT)
    sch, rev = stack.schedule, stack.schedule._rev
    q, dq = lwr.q0 + 0.01, np.zeros(7)
    tau = ctrl.compute(q, dq, 0.05).tau.copy()
    with pytest.raises(g.GainError) as err:
        stack.transition_to("p0, p1, p2", start=0.1, duration=0.1)
    msg = str(err.value)
    assert "the priority change 'p0, p1, p2' refused (controller 'analytical', control period 2 ms)" in msg
    assert "at the end of 'p0, p1, p2' (t = 0.2 s)" in msg and "growing on joint j7" in msg
    assert _number(r"the largest stable factor on every task's gains under it is ([0-9.]+)", msg) == pytest.approx(
        1.0 / 1.35, rel=0.01
    )
    assert stack.schedule is sch and sch._rev == rev and sch.transitions == []  # as it was
    assert np.array_equal(ctrl.compute(q, dq, 0.06).tau, tau)
    stack.swap("p1", "p2", start=0.07, duration=0.02)  # p0 > p2 > p1: p0 alone acts still, made
    stack.transition_to("p0 > p1, p2", start=0.1, duration=0.1)  # two free: 0.9 of the bound, made
    assert len(sch.transitions) == 2
    # a removed task inserted free of the others: the three act together
    tasks = [g.PostureTask(f"p{i}", lwr, joints=SHARED, kp=1.0 * c, kd=0.1 * c) for i in range(3)]
    stack = g.TaskStack(tasks[:2])
    stack.add(tasks[2], active=False)
    stack.set_priority("p0, p1")
    ctrl = g.make_controller("analytical", lwr, stack, control_dt=WRIST_DT)  # (kept: a dropped one checks nothing)
    with pytest.raises(g.GainError, match=r"the priority change 'p2 inserted' refused"):
        stack.insert("p2", start=0.1, duration=0.1)
    # under p0 on its joints it adds nothing once inserted, but halfway (existence 0.5, yielding
    # 0.5 to p0) it adds half its gains: 1.125 times the bound, refused as well
    with pytest.raises(g.GainError, match=r"unstable .* at q0, priority at the middle of 'p2 inserted'"):
        stack.insert("p2", start=0.1, duration=0.1, below=["p0"])
    stack.remove("p1", start=0.1, duration=0.1)
    stack.insert("p2", start=0.2, duration=0.1, below=["p0"])  # p1 gone first: made
    assert [tr.label for tr in stack.schedule.transitions] == ["p1 removed", "p2 inserted"]


# ---------------------------------------------------------------- a weight change
# The weights enter the unconstrained loop where the QP's map of a task's command depends on
# them: the dynamics formulation with task damping (lambda^2 = 1 here), whose posture task
# gets w / (w + lambda^2) of its acceleration gains (see gproj_qp.gains).
DAMPED = dict(formulation="dynamics", task_damping=1.0, torque_limits=False, position_limits=False,
              velocity_limits=False)  # fmt: skip


def _weighted(robot, accel_kd, weights):
    tasks = [
        g.PostureTask(f"p{i}", robot, joints=SHARED, kp=1.0, kd=0.01, accel_kp=1.0, accel_kd=accel_kd, weight=w)
        for i, w in enumerate(weights)
    ]
    return g.TaskStack(tasks, priority="p0, p1, p2")


def test_a_weight_change_that_makes_the_sum_unstable_diverges_unchecked(lwr):
    light = g.make_controller("qp", lwr, _weighted(lwr, 1200.0, (10.0, 0.1, 0.1)), check_gains="off", **DAMPED)
    assert _peak_speed(light, 0.3, late=0.05) < 1e-4
    heavy = g.make_controller("qp", lwr, _weighted(lwr, 1200.0, (10.0, 10.0, 0.1)), check_gains="off", **DAMPED)
    assert _peak_speed(heavy, 0.3) > 20.0  # 33 rad/s measured


def test_a_weight_change_that_makes_the_sum_unstable_is_refused(lwr):
    stack = _weighted(lwr, 300.0, (0.1, 0.1, 0.1))  # stable even with the full J^+ map
    ctrl = g.make_controller("qp", lwr, stack, **DAMPED)
    assert not ctrl.compiled_cycle  # task damping: the Python path, which takes a new weight
    for t in stack.tasks:  # 0.6 of the bound each, but weighted 0.1 / 1.1 by the task damping
        t.accel_kd = 1200.0
    stack["p0"].weight = 10.0  # 0.6 x (10/11 + 2 x 1/11) of the bound: made
    task = stack["p1"]
    w, rev = task.weight, task._rev
    with pytest.raises(g.GainError) as err:
        task.weight = 10.0
    msg = str(err.value)
    assert "task 'p1': weight = 10 refused (controller 'qp', control period 1 ms)" in msg
    assert "accel_kp, accel_kd summed over its tasks" in msg and "growing on joint j7" in msg
    assert task.weight is w and task._rev == rev
    w_max = _number(r"the largest stable weight = ([0-9.e+-]+)", msg)
    assert w_max == pytest.approx(2.0, rel=0.02)  # 0.6 x (10/11 + x/(x+1) + 1/11) = 1
    for factor, bounded in ((0.8, True), (1.25, False)):
        free = g.make_controller("qp", lwr, _weighted(lwr, 1200.0, (10.0, factor * w_max, 0.1)),
                                 check_gains="off", **DAMPED)  # fmt: skip
        assert (_peak_speed(free, 0.5, late=0.05) < 0.01) == bounded, factor
    task.weight = 0.8 * w_max
    assert task.weight.value == pytest.approx(0.8 * w_max)


def test_a_weight_change_reaches_the_compiled_cycle(lwr):
    """A new scalar weight reaches the core (its set_weight): where the limits bind, the
    compiled cycle's torque moves with it and equals the reference's under the same weight.
    A matrix weight, which the core does not take, is refused there."""
    sc = g.load_scenario("icra2015-tight-limits")
    fast = sc.controller("qp", solver_budget=None, skip_solve_when_feasible=False)
    ref = sc.controller("qp", solver_budget=None, skip_solve_when_feasible=False, compiled_cycle=False)
    assert fast.compiled_cycle and not ref.compiled_cycle
    rng = np.random.default_rng(4)
    states = [(sc.robot.q0 + rng.normal(0.0, 0.3, 7), rng.normal(0.0, 0.5, 7)) for _ in range(6)]
    before = [fast.compute(q, dq, 12.0).tau for q, dq in states]
    task = sc.stack["elbow"]
    task.weight = 7.0 * task.weight.value
    moved = 0.0
    for (q, dq), tau0 in zip(states, before):
        a, b = fast.compute(q, dq, 12.0), ref.compute(q, dq, 12.0)
        np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-8)
        moved = max(moved, float(np.abs(a.tau - tau0).max()))
    assert moved > 1e-3  # [N m]: the weight acts where the limits bind
    w = task.weight
    with pytest.raises(g.GainError, match="compiled cycle takes scalar weights"):
        task.weight = np.diag([1.0, 2.0, 3.0])
    assert task.weight is w


def test_a_weight_is_validated_as_at_construction(lwr):
    python = _wrist(lwr)
    ref = g.make_controller("qp", lwr, python, compiled_cycle=False)
    assert not ref.compiled_cycle
    python["wrist"].weight = 2.0
    assert python["wrist"].weight.value == 2.0
    with pytest.raises(g.GainError, match="weight must be"):
        python["wrist"].weight = -1.0  # validated, as at construction (a float used to replace the Gain)
