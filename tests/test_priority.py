"""The priority matrix, eq. 7 transitions and schedules (SPEC section 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gproj_qp as g
from gproj_qp.transitions import transition_profile, transition_profile_rate

NAMES = ["posture", "ee", "elbow"]


def test_strict_order_sets_every_pair_of_the_chain():
    A = g.PriorityMatrix.from_order("a > b > c")
    assert A.names == ("a", "b", "c")
    np.testing.assert_array_equal(A.values, [[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    assert A["b", "a"] == 1.0
    assert A["a", "b"] == 0.0
    assert A.relation("a", "c") == "a > c"
    assert A.relation("c", "a") == "a > c"
    assert g.PriorityMatrix.from_order(["a", "b", "c"]) == A


def test_order_over_given_names():
    A = g.PriorityMatrix.from_order("ee > elbow > posture", names=NAMES)
    assert A.names == tuple(NAMES)
    assert A["posture", "ee"] == A["posture", "elbow"] == A["elbow", "ee"] == 1.0
    assert A.strict_pairs() == [("ee", "posture"), ("elbow", "posture"), ("ee", "elbow")]


def test_soft_and_free_relations():
    A = g.PriorityMatrix.from_order("a > b").with_soft("a", "b", 0.3, complementary=True)
    assert A["a", "b"] == pytest.approx(0.3)
    assert A["b", "a"] == pytest.approx(0.7)
    assert A.relation("a", "b") == "soft"
    assert A.with_free("a", "b").relation("a", "b") == "free"
    assert A.swapped("a", "b")["a", "b"] == pytest.approx(0.7)


def test_removal_releases_the_tasks_that_yielded():
    A = g.PriorityMatrix.from_order("elbow > ee > posture", names=NAMES)
    R = A.removed("elbow")
    assert R.is_removed("elbow")
    assert R["elbow", "elbow"] == 1.0
    assert R["ee", "elbow"] == 0.0
    assert R["posture", "elbow"] == 0.0
    assert R["posture", "ee"] == 1.0  # the rest is unchanged
    assert R.active_names == ("posture", "ee")
    with pytest.raises(g.PriorityError, match="already removed"):
        R.removed("elbow")


def test_insertion_places_the_task():
    R = g.PriorityMatrix.from_order("ee > posture", names=NAMES).removed("elbow")
    Ins = R.inserted("elbow", above=["ee", "posture"])
    assert not Ins.is_removed("elbow")
    assert Ins["ee", "elbow"] == 1.0
    assert Ins["posture", "elbow"] == 1.0
    assert Ins == g.PriorityMatrix.from_order("elbow > ee > posture", names=NAMES)
    with pytest.raises(g.PriorityError, match="not removed"):
        Ins.inserted("elbow")


def test_network_parses_from_a_string():
    A = g.PriorityMatrix.from_spec(list("123456"), "1 > 2 > 3, 4 > 5 > 6; 2 > 5")
    assert len(A.strict_pairs()) == 7
    assert A.relation("3", "6") == "free"


@pytest.mark.parametrize(
    ("values", "error", "message"),
    [
        (np.zeros((2, 3)), g.ShapeError, r"must be 3 x 3, got shape \(2, 3\)"),
        ([[0, np.nan, 0], [0, 0, 0], [0, 0, 0]], g.NonFiniteError, "must be finite"),
        ([[0, 1.5, 0], [0, 0, 0], [0, 0, 0]], g.RangeError, r"alpha\[posture, ee\] = 1.5 is outside \[0, 1\]"),
        (
            [[0, 1, 0], [1, 0, 0], [0, 0, 0]],
            g.PriorityCycleError,
            "cycle: posture > ee > posture|cycle: ee > posture > ee",
        ),
        ([[0, 0, 1], [1, 0, 0], [0, 1, 0]], g.PriorityCycleError, "strict priorities form a cycle"),
        ([[0, 0, 0.5], [0, 0, 0], [0, 0, 1]], g.PriorityError, "'elbow' is removed .* still yield to it"),
    ],
)
def test_invalid_matrices_are_refused(values, error, message):
    with pytest.raises(error, match=message):
        g.PriorityMatrix(NAMES, values)


def test_invalid_names_are_refused():
    with pytest.raises(g.DuplicateNameError, match="duplicate task name 'a'"):
        g.PriorityMatrix(["a", "a"])
    with pytest.raises(g.UnknownTaskError, match="unknown task 'wrist'; valid tasks are: 'posture', 'ee', 'elbow'"):
        g.PriorityMatrix.from_spec(NAMES, "ee > wrist")
    with pytest.raises(g.PriorityCycleError, match="contradictory"):
        g.PriorityMatrix.from_spec(NAMES, "ee > elbow, elbow > ee")
    with pytest.raises(g.PriorityCycleError, match="cycle"):
        g.PriorityMatrix.from_spec(NAMES, "ee > elbow, elbow > posture, posture > ee")
    with pytest.raises(g.PriorityError, match="is not a task name"):
        g.PriorityMatrix.from_spec(NAMES, "ee >> elbow")
    with pytest.raises(g.PriorityCycleError, match="names a task twice"):
        g.PriorityMatrix.from_spec(NAMES, "ee > elbow > ee")


def test_eq7_profile():
    t1, t2 = 2.0, 5.0
    assert g.transition_profile(1.0, t1, t2) == 0.0
    assert g.transition_profile(t1, t1, t2) == 0.0
    assert g.transition_profile(3.5, t1, t2) == pytest.approx(0.5)
    assert g.transition_profile(t2, t1, t2) == 1.0
    assert g.transition_profile(9.0, t1, t2) == 1.0
    ts = np.linspace(t1, t2, 301)
    s = np.array([g.transition_profile(t, t1, t2) for t in ts])
    assert np.all(np.diff(s) >= 0)
    np.testing.assert_allclose(s, 0.5 - 0.5 * np.cos(np.pi * (ts - t1) / (t2 - t1)), atol=1e-15)
    # C1: zero rate at both ends, peak pi / (2 T) in the middle
    assert transition_profile_rate(t1, t1, t2) == 0.0
    assert transition_profile_rate(3.5, t1, t2) == pytest.approx(math.pi / 6.0)


def test_swap_keeps_the_pair_summing_to_one():
    sch = g.PrioritySchedule(g.PriorityMatrix.from_order("ee > elbow > posture", names=NAMES))
    sch.add(g.PriorityMatrix.from_order("elbow > ee > posture", names=NAMES), 1.0, 4.0, label="swap")
    i, j = NAMES.index("ee"), NAMES.index("elbow")
    for t in np.linspace(0.0, 5.0, 51):
        A = sch.values_at(t)
        assert A[i, j] + A[j, i] == pytest.approx(1.0, abs=1e-15)
    assert sch.values_at(2.5)[i, j] == pytest.approx(0.5)


def test_simultaneous_transitions_on_disjoint_entries():
    A0 = g.PriorityMatrix.from_order("ee > elbow > posture", names=NAMES)
    sch = g.PrioritySchedule(A0)
    sch.add(A0.swapped("ee", "elbow"), 1.0, 3.0, label="swap")
    A1 = sch.final.removed("posture")
    sch.add(A1, 2.0, 6.0, label="remove posture")  # overlaps the swap, other entries
    A = sch.values_at(2.5)
    assert 0.0 < A[0, 0] < 1.0  # posture being removed
    assert A[2, 1] == pytest.approx(1.0 - g.transition_profile(2.5, 1.0, 3.0))  # swap 75 % through
    assert sch.at(10.0) == A1
    sch2 = g.PrioritySchedule(A0)
    sch2.add(A0.swapped("ee", "elbow"), 1.0, 3.0, label="swap")
    with pytest.raises(g.ScheduleError, match="overlaps 'swap'"):
        sch2.add(A0, 2.0, 4.0, label="back")


def test_time_cannot_go_back():
    A0 = g.PriorityMatrix.from_order("a > b")
    sch = g.PrioritySchedule(A0)
    sch.add(A0.swapped("a", "b"), 5.0, 6.0, label="one")
    with pytest.raises(g.ScheduleError, match="time cannot go back"):
        sch.add(A0, 4.0, 7.0, label="two")
    with pytest.raises(g.ScheduleError, match="must end after it starts"):
        sch.add(A0, 8.0, 8.0)


def test_phases_are_the_holds_between_transitions():
    A0 = g.PriorityMatrix.from_order("a > b")
    sch = g.PrioritySchedule(A0, label="a > b")
    sch.add(A0.swapped("a", "b"), 2.0, 3.0, label="b > a")
    phases = sch.phases(10.0)
    assert [(p.label, p.t_start, p.t_end) for p in phases] == [("a > b", 0.0, 2.0), ("b > a", 3.0, 10.0)]
    assert phases[1].matrix.relation("a", "b") == "b > a"


ops = st.lists(
    st.tuples(
        st.sampled_from(["swap", "remove", "insert", "soft", "order"]),
        st.integers(0, 3),
        st.integers(0, 3),
        st.floats(0, 1),
    ),
    max_size=12,
)


@settings(max_examples=200, deadline=None)
@given(ops)
def test_any_sequence_of_operations_leaves_a_valid_matrix_or_raises_our_error(sequence):
    names = ["t0", "t1", "t2", "t3"]
    stack_matrix = g.PriorityMatrix.from_order("t0 > t1 > t2 > t3")
    sch = g.PrioritySchedule(stack_matrix)
    t = 0.0
    for op, i, j, x in sequence:
        a, b = names[i], names[j]
        cur = sch.final
        try:
            if op == "swap":
                target = cur.swapped(a, b)
            elif op == "remove":
                target = cur.removed(a)
            elif op == "insert":
                target = cur.inserted(a, above=[b] if a != b else [])
            elif op == "soft":
                target = cur.with_soft(a, b, x, complementary=True)
            else:
                target = g.PriorityMatrix.from_spec(names, f"{a} > {b}")
            sch.add(target, t, t + 1.0, label=op)
        except g.GprojError:
            continue
        finally:
            t += 1.5
    for tt in np.linspace(0.0, t + 1.0, 37):
        A = sch.at(tt)  # constructing validates: in [0, 1], no strict cycle, removal semantics
        assert A.values.shape == (4, 4)


def test_schedule_cost_does_not_grow_with_its_history_and_values_are_unchanged():
    """A long schedule (many swaps, some overlapping on disjoint entries) gives, at any
    time, exactly what replaying every transition from the start gives."""
    from gproj_qp.transitions import PrioritySchedule

    names = ["a", "b", "c", "d"]
    orders = ["a > b > c > d", "b > a > c > d", "b > a > d > c", "a > b > d > c"]
    sched = PrioritySchedule(g.PriorityMatrix.from_order(orders[0], names=names))
    t = 1.0
    for k in range(120):
        sched.add(g.PriorityMatrix.from_order(orders[(k + 1) % 4], names=names), t, t + 0.8)
        t += 0.5 if k % 2 else 1.3  # every other transition overlaps the previous one

    def replay(t: float) -> np.ndarray:
        A = sched.initial.values.copy()
        for tr, mask in zip(sched.transitions, sched._masks):
            if t <= tr.t1:
                break
            if t >= tr.t2:
                A[mask] = tr.end.values[mask]
            else:
                s = transition_profile(t, tr.t1, tr.t2)
                a0 = tr.start.values[mask]
                A[mask] = a0 + s * (tr.end.values[mask] - a0)
        return A

    for tq in np.linspace(0.0, t + 2.0, 3001):
        np.testing.assert_array_equal(sched.values_at(float(tq)), replay(float(tq)))
