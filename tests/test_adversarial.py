"""The audit's adversarial states (gproj_qp.adversarial), each family answered by the
compiled cycle: solved (the closest feasible torque, "limited" with the reason where the
limits cannot all hold), never a fallback for want of time, and the torque within its
limits. Their cycle times are the bench's (``gproj-qp bench``, the "Adversarial states"
table); here only bounds three orders of magnitude wide, and the dual active-set solver's
own clock."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import require_core

from gproj_qp import core
from gproj_qp.adversarial import FAMILIES, family, format_rows, run_family
from gproj_qp.errors import UnknownNameError


@pytest.mark.parametrize("formulation", ["wrench", "dynamics"])
@pytest.mark.parametrize("name", ["past-stop", "weak", "contradiction"])
def test_every_lwr_family_is_solved_and_every_flagged_cycle_says_why(name, formulation):
    require_core()
    ctrl, states = family(name, 150, seed=1, formulation=formulation)
    assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
    # the answers, not the speed (the bench's): a budget no cycle of these needs, so that a
    # pause of this shared machine does not fail one
    ctrl.solver_budget = 0.05
    row = run_family(ctrl, states)
    assert set(row["statuses"]) <= {"ok", "limited", "unconstrained"}, row["first_messages"]
    assert row["flagged"] == row["flagged_with_reason"]
    assert row["torque_over_limit"] == 0
    assert row["cycle_us"]["median"] < 1e4  # [us]: the audit's cycles took 0.5-30 ms; these take ~30 us
    msg = row["first_messages"].get("limited", "")
    if name == "past-stop":  # some joint past its stop cannot be braked: its bound is relaxed
        assert row["statuses"].get("limited", 0) > 0
        assert "rad/s^2 missed by" in msg and "closest feasible torque" in msg
    if name == "weak":  # gravity beyond the limits everywhere: every cycle limited, and why
        assert row["statuses"] == {"limited": 150}
        assert msg.startswith("gravity alone needs")
    if name == "contradiction":
        assert row["statuses"] == {"limited": 150}
        cert = msg[msg.index("(") : msg.index(")")]  # the rows the infeasibility certificate names
        assert "contradiction[0]" in cert  # with the torque limits or the joint bounds it drives past
        assert "contradiction[0] >= 352 N m missed by 176" in msg


def test_the_humanoid_with_weak_limits_is_answered_without_a_fallback():
    require_core()
    ctrl, states = family("g1-weak", 30, seed=1)
    assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
    ctrl.solver_budget = 0.05  # (as above)
    row = run_family(ctrl, states)
    assert row["statuses"].get("ok", 0) + row["statuses"].get("limited", 0) == 30, row["first_messages"]
    assert row["torque_over_limit"] == 0


def test_an_unknown_family_is_refused_with_the_known_ones():
    with pytest.raises(UnknownNameError, match="past-stop"):
        family("upside-down", 3)
    assert FAMILIES == ("past-stop", "weak", "contradiction", "g1-weak")


def test_the_table_says_which_targets_are_met():
    row = {
        "family": "weak", "formulation": "wrench", "budget_us": 500.0,
        "cycle_us": {"median": 20.0, "p99": 40.0, "max": 900.0},
        "own_cycle_us": {"median": 20.0, "p99": 40.0, "max": 80.0},
        "paused": 1, "over_budget": 0, "flagged": 3, "flagged_with_reason": 3,
        "flagged_cycle_us": {"median": 20.0, "p99": 30.0, "max": 35.0}, "statuses": {"limited": 3},
        "meets_budget": True, "meets_p99": True, "meets_answer": True,
    }  # fmt: skip
    text = format_rows([row])
    assert "met: budget yes, p99 yes, answer yes" in text and "weak" in text
    text = format_rows([dict(row, meets_p99=False)])
    assert "p99 NO" in text


def test_the_solver_reads_the_clock_inside_a_solve():
    """A QP that takes the dual method many steps (300 variables, 600 rows, most of them
    active): with no budget it solves; with a budget of 1 ms it stops out of time, having
    taken fewer steps, within a bound far below the unbudgeted solve (the time a step takes,
    here tens of microseconds, is the margin; the old solver checked between calls of
    hundreds of iterations)."""
    require_core()
    mod = core.require()
    rng = np.random.default_rng(0)
    nx, ni = 300, 600
    H = np.eye(nx)
    g = rng.normal(size=nx) * 10.0
    C = rng.normal(size=(ni, nx))
    l = np.full(ni, -1.0)
    u = np.full(ni, 1.0)
    qp = mod.DenseQP(nx, 0, ni, [(0, nx)])
    t0 = time.perf_counter()
    assert qp.solve(H, g, np.zeros((0, nx)), np.zeros(0), C, l, u, -1.0) == 0
    full = time.perf_counter() - t0
    full_steps = qp.iterations
    assert full_steps > 100  # many steps: the problem is hard enough to be stopped
    assert np.all(C @ qp.x >= l - 1e-7) and np.all(C @ qp.x <= u + 1e-7)
    budget = min(1e-3, full / 20)
    t0 = time.perf_counter()
    code = qp.solve(H, g, np.zeros((0, nx)), np.zeros(0), C, l, u, budget)
    took = time.perf_counter() - t0
    assert code == 1 and 0 < qp.iterations < full_steps  # out of time, partway
    assert took < budget + 0.5 * full  # a generous bound: a machine pause may add to it


def test_a_humanoid_joint_past_its_stop_is_relaxed_alike_on_both_paths():
    """The G1 standing with one joint 0.1 mrad past its upper stop moving outward at twice its
    velocity limit: the joint bounds are held exactly first; where they cannot all hold
    (certified) each gets a slack and the cycle is "limited", the bounds it missed named, on
    the compiled path and on the reference alike (the same certificate, the torques to the
    soft problem's conditioning, 1e-5 N m). Where even the other rows cannot hold (the
    Coriolis forces of a joint at twice its speed beyond what the friction cones and the
    torque limits can balance), the cycle fails, flagged, with the certificate."""
    require_core()
    from gproj_qp import load_scenario

    sc = load_scenario("g1-foot-switch")
    rb = sc.robot
    fast = sc.controller("qp", solver_budget=None)  # answers compared, not speeds
    ref = sc.controller("qp", compiled_cycle=False, solver_budget=None)
    assert fast.compiled_cycle and not ref.compiled_cycle
    rng = np.random.default_rng(0)
    limited = 0
    for _ in range(12):
        q = rb.q0.copy()
        q[7:] += rng.uniform(-0.05, 0.05, rb.nq - 7)
        dq = rng.uniform(-0.05, 0.05, rb.nv)
        j = int(rng.integers(rb.nv - 6))
        q[7 + j] = rb.q_max[j] + 1e-4
        dq[6 + j] = 2 * rb.v_max[j]
        a, b = fast.compute(q, dq, 1.0), ref.compute(q, dq, 1.0)
        assert a.status == b.status, (a.message, b.message)
        assert a.status in ("limited", "QP infeasible"), a.message
        if a.status == "limited":
            limited += 1
            assert a.message == b.message and f"ddq[{rb.joint_names[j]}]" in a.message
            assert "missed by" in a.message and not a.fallback
            np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-5)
            assert np.all(np.abs(a.tau) <= fast.tau_limit + 1e-9)
        else:
            assert a.fallback and "cannot all hold" in a.message
    assert limited >= 4
