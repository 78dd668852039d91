"""The generalized projector: every property of SPEC section 2."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_configurations, require_core
from hypothesis import given, settings
from hypothesis import strategies as st
from literal_projector import literal_projector

import gproj_qp as g
from gproj_qp.projector import StackProjector, band_factor

ATOL = 1e-10


def classical_nullspace(JH: np.ndarray) -> np.ndarray:
    """I - pinv(J_H) J_H, computed independently of the package."""
    return np.eye(JH.shape[1]) - np.linalg.pinv(JH, rcond=1e-10) @ JH


def random_stack(seed: int, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, n)), rng.random(m)


sizes = st.tuples(st.integers(1, 9), st.integers(1, 9)).map(lambda mn: (min(mn), max(mn)))  # m <= n: full row rank
seeds = st.integers(0, 2**31 - 1)


@settings(max_examples=150, deadline=None)
@given(seeds, sizes)
def test_symmetric_with_eigenvalues_in_unit_interval(seed, mn):
    m, n = mn
    J, w = random_stack(seed, m + 3, n)  # also rank-deficient stacks (m + 3 may exceed n)
    P = g.generalized_projector(J, w)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    eig = np.linalg.eigvalsh(P)
    assert eig.min() >= -1e-12
    assert eig.max() <= 1.0 + 1e-12


@settings(max_examples=50, deadline=None)
@given(seeds, sizes)
def test_all_weights_zero_gives_identity(seed, mn):
    J, _ = random_stack(seed, *mn)
    np.testing.assert_array_equal(g.generalized_projector(J, np.zeros(J.shape[0])), np.eye(J.shape[1]))


@settings(max_examples=150, deadline=None)
@given(seeds, st.integers(1, 12), st.integers(2, 9))
def test_binary_weights_recover_the_classical_nullspace_projector(seed, m, n):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n))
    w = (rng.random(m) < 0.5).astype(float)
    P = g.generalized_projector(J, w)
    JH = J[w == 1.0]
    expected = np.eye(n) if JH.shape[0] == 0 else classical_nullspace(JH)
    np.testing.assert_allclose(P, expected, atol=ATOL)
    if JH.shape[0]:
        np.testing.assert_allclose(JH @ P, 0.0, atol=ATOL)


@settings(max_examples=200, deadline=None)
@given(seeds, sizes, st.booleans())
def test_equals_literal_algorithms_1_2_on_generic_full_rank_input(seed, mn, with_ties):
    m, n = mn
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n))
    w = rng.random(m)
    if with_ties and m > 1:
        w[rng.integers(0, m, size=m // 2)] = w[0]  # equal weights: ties are harmless
    np.testing.assert_allclose(g.generalized_projector(J, w), literal_projector(J, w), atol=1e-10)


@settings(max_examples=150, deadline=None)
@given(seeds, st.integers(1, 10), st.integers(2, 8))
def test_invariant_to_the_scaling_of_any_row(seed, m, n):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n))
    w = rng.random(m)
    scales = 10.0 ** rng.uniform(-3, 3, size=m) * rng.choice([-1.0, 1.0], size=m)
    np.testing.assert_allclose(
        g.generalized_projector(J * scales[:, None], w), g.generalized_projector(J, w), atol=1e-10
    )


@settings(max_examples=150, deadline=None)
@given(seeds, sizes)
def test_continuous_in_the_weights(seed, mn):
    m, n = mn
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n))
    w = rng.random(m)
    d = rng.normal(size=m)
    for h in (1e-3, 1e-6):
        w2 = np.clip(w + h * d, 0.0, 1.0)
        dP = np.linalg.norm(g.generalized_projector(J, w2) - g.generalized_projector(J, w), 2)
        # P = I - sum_l (a_l - a_{l+1}) Pi(S_l): Lipschitz in the weights (constant <= 2 m)
        assert dP <= 2 * m * np.max(np.abs(w2 - w)) + 1e-12


def test_continuous_where_two_weights_cross(rng):
    J = rng.normal(size=(4, 6))
    base = np.array([0.9, 0.5, 0.5, 0.2])
    at_tie = g.generalized_projector(J, base)
    for eps in (1e-3, 1e-6, 1e-9):
        for sign in (-1.0, 1.0):
            w = base.copy()
            w[1] += sign * eps
            w[2] -= sign * eps
            assert np.abs(g.generalized_projector(J, w) - at_tie).max() < 5 * eps
    # and the order of tied rows does not matter at all
    perm = [0, 2, 1, 3]
    np.testing.assert_allclose(g.generalized_projector(J[perm], base[perm]), at_tie, atol=1e-13)


def test_lwr_elbow_stack_is_rank_deficient_and_handled(robot, rng):
    ee, elbow = robot.frame_id("ee"), robot.frame_id("elbow")
    for q in random_configurations(robot, rng, 10, margin=0.2):
        s = robot.state(q)
        Jee = s.frame_jacobian(ee)[:3]
        Jel = s.frame_jacobian(elbow)[:3]
        assert np.linalg.matrix_rank(Jel, tol=1e-9) == 2
        J = np.vstack([np.eye(7), Jee, Jel])
        # posture below ee and elbow: P = I - pinv([Jee; Jel]) [Jee; Jel] (rank 5)
        w = np.r_[np.zeros(7), np.ones(3), np.ones(3)]
        P = g.generalized_projector(J, w)
        np.testing.assert_allclose(P, classical_nullspace(np.vstack([Jee, Jel])), atol=ATOL)
        assert np.isfinite(P).all()
        assert round(float(np.trace(P))) == 2


def test_stretched_arm_singularity_is_handled(robot):
    q = robot.q0.copy()
    q[3] = 0.0  # elbow straight: the ee position Jacobian drops rank
    q[5] = 0.0
    s = robot.state(q)
    Jee = s.frame_jacobian(robot.frame_id("ee"))[:3]
    J = np.vstack([Jee, np.eye(7)])
    P = g.generalized_projector(J, np.r_[np.ones(3), np.zeros(7)])
    np.testing.assert_allclose(P, classical_nullspace(Jee), atol=1e-9)
    np.testing.assert_allclose(Jee @ P, 0.0, atol=1e-9)


def test_duplicated_rows_change_nothing(rng):
    J = rng.normal(size=(3, 6))
    w = np.array([1.0, 0.6, 0.3])
    P = g.generalized_projector(J, w)
    Jd = np.vstack([J, 2.0 * J[1], J[0]])
    wd = np.r_[w, 0.6, 1.0]
    np.testing.assert_allclose(g.generalized_projector(Jd, wd), P, atol=1e-12)


def test_zero_rows_are_ignored(rng):
    J = rng.normal(size=(3, 5))
    w = np.array([1.0, 0.5, 0.7])
    Jz = np.vstack([J, np.zeros((2, 5)), 1e-20 * J[:1]])
    np.testing.assert_allclose(
        g.generalized_projector(Jz, np.r_[w, 1.0, 1.0, 1.0]), g.generalized_projector(J, w), atol=1e-12
    )


def test_removal_cancels_the_task_itself(robot, rng):
    s = robot.state(random_configurations(robot, rng, 1, margin=0.3)[0])
    Js = [np.eye(7), s.frame_jacobian(robot.frame_id("ee"))[:3], s.frame_jacobian(robot.frame_id("elbow"))[:3]]
    A = g.PriorityMatrix.from_order("ee > elbow > posture", names=["posture", "ee", "elbow"])
    for name in ("posture", "ee", "elbow"):
        Ar = A.removed(name)
        P = g.task_projectors(Js, Ar.values)
        k = Ar.index(name)
        np.testing.assert_allclose(P[k] @ Js[k].T, 0.0, atol=1e-10)


@settings(max_examples=100, deadline=None)
@given(seeds, st.integers(1, 5), st.integers(3, 9))
def test_stack_projectors_equal_the_row_level_function(seed, nt, n):
    rng = np.random.default_rng(seed)
    dims = rng.integers(1, 4, size=nt)
    Js = [rng.normal(size=(d, n)) for d in dims]
    alpha = rng.random((nt, nt))
    alpha[rng.random((nt, nt)) < 0.3] = 0.0
    alpha[rng.random((nt, nt)) < 0.2] = 1.0
    alpha[0, 1 % nt] = alpha[1 % nt, 0] if nt > 1 else alpha[0, 0]  # some ties across tasks
    P = g.task_projectors(Js, alpha)
    J = np.vstack(Js)
    for i in range(nt):
        np.testing.assert_allclose(P[i], g.generalized_projector(J, np.repeat(alpha[i], dims)), atol=1e-12)


def test_stack_projector_reuses_shared_sets():
    sp = StackProjector([7, 3, 3], 7)
    A = g.PriorityMatrix.from_order("ee > elbow > posture", names=["posture", "ee", "elbow"]).values
    sp.compute(np.random.default_rng(0).normal(size=(13, 7)), A)
    # posture needs {ee, elbow}, elbow needs {ee}, ee needs nothing
    assert sorted(sp.sets) == [(1,), (1, 2)]


def test_paper_network_example_pair_by_pair(rng):
    names = ["1", "2", "3", "4", "5", "6"]
    A = g.PriorityMatrix.from_spec(names, [["1", "2", "3"], ["4", "5", "6"], ["2", "5"]])
    strict = set(A.strict_pairs())
    assert strict == {("1", "2"), ("1", "3"), ("2", "3"), ("4", "5"), ("4", "6"), ("5", "6"), ("2", "5")}
    n = 12
    Js = [rng.normal(size=(2, n)) for _ in names]
    P = g.task_projectors(Js, A.values)
    for hi in names:
        for lo in names:
            if hi == lo:
                continue
            i, j = A.index(hi), A.index(lo)
            if (hi, lo) in strict:
                # lo is strictly below hi: its torque never acts in hi's row space
                np.testing.assert_allclose(Js[i] @ P[j], 0.0, atol=1e-10, err_msg=f"{hi} > {lo}")
            elif (lo, hi) not in strict:
                # free pair: removing hi from the stack changes nothing for lo
                keep = [k for k in range(6) if k != i]
                P_without = g.task_projectors([Js[k] for k in keep], A.values[np.ix_(keep, keep)])
                np.testing.assert_allclose(P[j], P_without[keep.index(j)], atol=1e-12, err_msg=f"{hi}, {lo} free")
    # not transitive across ladders: 1 and 5 are free although 1 > 2 > 5
    assert A.relation("1", "5") == "free"


def test_singular_band_makes_the_projector_continuous_through_a_singularity():
    def J_of(theta):  # two unit rows that become parallel at theta = 0
        return np.array([[1.0, 0.0, 0.0], [np.cos(theta), np.sin(theta), 0.0]])

    w = np.array([1.0, 1.0])
    hard = [g.generalized_projector(J_of(t), w) for t in (1e-7, 0.0)]
    assert np.abs(hard[0] - hard[1]).max() > 0.9  # the paper's rank decision jumps
    band = 1e-3
    prev = None
    for t in np.linspace(-3e-3, 3e-3, 601):
        P = g.generalized_projector(J_of(t), w, singular_band=band)
        assert np.linalg.eigvalsh(P).min() >= -1e-12
        if prev is not None:
            assert np.abs(P - prev).max() < 0.05  # steps of 1e-5 rad: no jump
        prev = P
    # outside the band the projector is the classical one
    P = g.generalized_projector(J_of(0.2), w, singular_band=band)
    np.testing.assert_allclose(P, classical_nullspace(J_of(0.2)), atol=1e-12)


def test_singular_band_bounds_the_strictness_leak(rng):
    band = 1e-3
    for theta in (5e-4, 2e-4, 1e-5):
        JH = np.array([[1.0, 0.0, 0.0, 0.0], [np.cos(theta), np.sin(theta), 0.0, 0.0]])
        P = g.generalized_projector(np.vstack([JH, rng.normal(size=(2, 4))]), [1, 1, 0, 0], singular_band=band)
        assert np.linalg.norm(JH @ P, 2) <= band * np.linalg.norm(JH, 2)


def test_band_factor_profile():
    s = np.array([0.0, 1e-8, 5e-4, 1e-3, 1.0])
    f = band_factor(s, 1e-8, 1e-3)
    assert f[0] == 0.0
    assert f[1] == 0.0
    assert f[3] == 1.0
    assert f[4] == 1.0
    assert 0.4 < f[2] < 0.6
    np.testing.assert_array_equal(band_factor(s, 1e-8, 0.0), [0.0, 0.0, 1.0, 1.0, 1.0])


def test_bad_input_gets_clear_errors():
    J = np.eye(3)
    with pytest.raises(g.RangeError, match=r"weights must lie in \[0, 1\]"):
        g.generalized_projector(J, [0.5, 1.5, 0.0])
    with pytest.raises(g.ShapeError, match=r"weights must have shape \(3,\), got shape \(2,\)"):
        g.generalized_projector(J, [0.5, 0.5])
    with pytest.raises(g.NonFiniteError, match="J must be finite"):
        g.generalized_projector(np.array([[np.nan, 0, 0]]), [1.0])
    with pytest.raises(g.ShapeError, match="J must have shape"):
        g.generalized_projector(np.ones(3), [1.0])
    with pytest.raises(g.RangeError, match="rtol must be in"):
        g.generalized_projector(J, [1, 1, 1], rtol=0.0)
    with pytest.raises(g.ShapeError, match=r"jacobians\[1\] has shape \(2, 4\)"):
        g.task_projectors([np.ones((1, 3)), np.ones((2, 4))], np.zeros((2, 2)))
    with pytest.raises(g.ShapeError, match=r"alpha must have shape \(2, 2\)"):
        g.task_projectors([np.ones((1, 3)), np.ones((2, 3))], np.zeros((3, 3)))
    with pytest.raises(g.RangeError, match=r"alpha entries must lie in \[0, 1\]"):
        g.task_projectors([np.ones((1, 3)), np.ones((2, 3))], [[0, -0.1], [0, 0]])


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    m=st.integers(1, 16),
    n=st.integers(1, 9),
    band=st.sampled_from([0.0, 1e-3, 1e-2]),
)
def test_compiled_single_projector_equals_the_numpy_path(seed, m, n, band):
    """generalized_projector's compiled path (the rows as one normalisation block) gives the
    numpy path's P, also with zero, tiny, duplicated rows and tied weights."""
    from gproj_qp import projector as pj

    require_core()
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n)) * rng.choice([1e-14, 1e-3, 1.0, 50.0], size=(m, 1))
    if m > 1:
        J[-1] = 2.0 * J[0]
    w = rng.choice([0.0, 0.25, 0.5, 1.0], size=m)
    P = g.generalized_projector(J, w, singular_band=band)
    ref = pj._generalized_projector_numpy(J, w, pj.DEFAULT_RTOL, pj.DEFAULT_ZERO_TOL, band)
    np.testing.assert_allclose(P, ref, atol=1e-12)


@settings(max_examples=120, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 9),
    nt=st.integers(1, 5),
    band=st.sampled_from([0.0, 1e-3, 1e-2]),
)
def test_compiled_stack_projectors_equal_the_numpy_path(seed, n, nt, band):
    """StackProjector's kernel (row sets reduced by Householder QR when they have more
    rows than columns, then Jacobi) gives the numpy path's projectors for random blocks,
    soft and tied priorities, zero and dependent rows."""
    rng = np.random.default_rng(seed)
    sizes = [int(s) for s in rng.integers(1, 7, size=nt)]
    require_core()
    fast = StackProjector(sizes, n, singular_band=band)
    assert fast.backend == "native"
    slow = StackProjector(sizes, n, singular_band=band, backend="numpy")
    J = rng.normal(size=(sum(sizes), n)) * rng.choice([1e-14, 1e-3, 1.0, 50.0], size=(sum(sizes), 1))
    if sum(sizes) > 1:
        J[-1] = -3.0 * J[0]  # an exactly dependent row across blocks
    A = rng.choice([0.0, 0.3, 0.5, 1.0], size=(nt, nt))
    np.fill_diagonal(A, 0.0)
    np.testing.assert_allclose(fast.compute(J, A), slow.compute(J, A), atol=1e-12)


@pytest.mark.parametrize("sigma", [0.0, 1e-13, 5e-4, 9.99e-4, 1.001e-3, 0.5])
def test_compiled_nested_sets_share_one_factorisation_and_match_numpy(sigma):
    """A strict hierarchy's row sets are nested (4 tasks: 3, 2, 2 and 1 rows on 11
    columns): the kernel factorises their chain once, its pivots within each task's rows,
    and proves each set apart. The second task's last row lies at sigma from the first's
    span (exactly in it, at rounding, inside, at and past the band): the sets from there on
    go to the per-set path or keep the rows that count; every projector is numpy's."""
    rng = np.random.default_rng(11)
    n = 11
    top = rng.normal(size=(3, n))
    extra = rng.normal(size=(1, n))
    extra -= extra @ np.linalg.pinv(top) @ top  # orthogonal to the first task's rows
    extra /= np.linalg.norm(extra)
    second = np.vstack([rng.normal(size=(1, n)), rng.normal(size=(1, 3)) @ top + sigma * extra])
    J = np.vstack([top, second, rng.normal(size=(3, n))])
    sizes = [3, 2, 2, 1]
    alpha = np.tril(np.ones((4, 4)), -1)  # 0 > 1 > 2 > 3
    require_core()
    for band in (0.0, 1e-3):
        fast = StackProjector(sizes, n, singular_band=band)
        assert fast.backend == "native"
        slow = StackProjector(sizes, n, singular_band=band, backend="numpy")
        np.testing.assert_allclose(fast.compute(J, alpha), slow.compute(J, alpha), atol=1e-12)


@pytest.mark.parametrize("sigma", [1e-13, 5e-4, 9.99e-4, 2e-3, 0.5])
def test_compiled_sets_with_a_dropped_row_and_one_in_the_band_match_numpy(sigma):
    """The paper's sequence once the elbow is below the end effector: the elbow's 3 position
    rows have rank 2 (one row lies in the others' span, exactly), and one of its directions
    comes within sigma of the end effector's span (the two tasks conflict). The kernel drops
    the dependent row from the span, but it still counts in the singular values of the set
    (a unit row): the spectral projector of {ee, elbow} must be numpy's, in a chain
    (posture below both, elbow below ee) and alone."""
    from gproj_qp import projector as pj

    rng = np.random.default_rng(5)
    n = 7
    ee = rng.normal(size=(3, n))
    out = rng.normal(size=(1, n))
    out -= out @ np.linalg.pinv(ee) @ ee
    out /= np.linalg.norm(out)
    e1 = rng.normal(size=(1, n))
    e2 = rng.normal(size=(1, 3)) @ ee + sigma * out  # within sigma of the end effector's span
    elbow = np.vstack([e1, e2, 0.3 * e1 - 1.7 * e2])  # rank 2
    J = np.vstack([np.eye(n), ee, elbow])
    alpha = np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # ee > elbow > posture
    require_core()
    fast = StackProjector([n, 3, 3], n, singular_band=1e-3)
    assert fast.backend == "native"
    slow = StackProjector([n, 3, 3], n, singular_band=1e-3, backend="numpy")
    P = fast.compute(J, alpha)
    np.testing.assert_allclose(P, slow.compute(J, alpha), atol=1e-12)
    rows = np.vstack([ee, elbow])
    for band in (0.0, 1e-3):
        single = g.generalized_projector(rows, np.ones(6), singular_band=band)
        ref = pj._generalized_projector_numpy(rows, np.ones(6), pj.DEFAULT_RTOL, pj.DEFAULT_ZERO_TOL, band)
        np.testing.assert_allclose(single, ref, atol=1e-12)


@pytest.mark.parametrize(
    ("s_a", "s_b"),
    [(5e-4, 0.5), (9.99e-4, 0.3), (1e-9, 0.5), (5e-4, 8e-4), (5e-4, 1.2e-3), (5e-4, 1.6e-3), (2e-3, 0.5)],
)
def test_compiled_sets_with_one_or_two_directions_in_the_band_match_numpy(s_a, s_b):
    """Two of the elbow's rows within s_a and s_b of the end effector's span (no row
    dependent): one direction in the band, the others far past it (the kernel's Frobenius
    bound proves them and it finds the one by power iteration on the factor's inverse, no
    sweeps), or two in or near the band (not proven: the sweeps), or none. Every projector is
    numpy's, in a chain and alone."""
    from gproj_qp import projector as pj

    rng = np.random.default_rng(17)
    n = 7
    ee = rng.normal(size=(3, n))
    outs = rng.normal(size=(2, n))
    outs -= outs @ np.linalg.pinv(ee) @ ee
    outs = np.linalg.qr(outs.T)[0].T  # orthonormal, orthogonal to the end effector's rows
    e1 = rng.normal(size=(1, n))
    e2 = rng.normal(size=(1, 3)) @ ee + s_a * outs[0]
    e3 = rng.normal(size=(1, 3)) @ ee + s_b * outs[1]
    elbow = np.vstack([e1, e2, e3])
    J = np.vstack([np.eye(n), ee, elbow])
    alpha = np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # ee > elbow > posture
    require_core()
    for band in (1e-3, 2e-3):
        fast = StackProjector([n, 3, 3], n, singular_band=band)
        assert fast.backend == "native"
        slow = StackProjector([n, 3, 3], n, singular_band=band, backend="numpy")
        np.testing.assert_allclose(fast.compute(J, alpha), slow.compute(J, alpha), atol=1e-12)
        rows = np.vstack([ee, elbow])
        single = g.generalized_projector(rows, np.ones(6), singular_band=band)
        ref = pj._generalized_projector_numpy(rows, np.ones(6), pj.DEFAULT_RTOL, pj.DEFAULT_ZERO_TOL, band)
        np.testing.assert_allclose(single, ref, atol=1e-12)


@pytest.mark.parametrize("sigma", [5e-4, 9.99e-4, 1.001e-3, 2e-3, 0.5])
def test_compiled_tall_sets_match_numpy_around_the_singular_band(sigma):
    """A tall row set (the 10 rows of two blocks, 7 columns) whose smallest singular value
    sits below, at or above the singular band: the kernel's QR shortcut (Pi = I once every
    singular value is provably above the band) and its Jacobi path give the numpy numbers."""
    from gproj_qp import projector as pj

    rng = np.random.default_rng(7)
    U, _ = np.linalg.qr(rng.normal(size=(10, 7)))
    V, _ = np.linalg.qr(rng.normal(size=(7, 7)))
    J10 = (U * np.array([1.0, 0.9, 0.8, 0.7, 0.6, 0.4, sigma])) @ V.T
    J = np.vstack([J10, rng.normal(size=(1, 7))])  # a third task, below the other two
    sizes = [4, 6, 1]
    require_core()
    fast = StackProjector(sizes, 7, singular_band=1e-3)
    assert fast.backend == "native"
    slow = StackProjector(sizes, 7, singular_band=1e-3, backend="numpy")
    alpha = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    P = fast.compute(J, alpha)
    np.testing.assert_allclose(P, slow.compute(J, alpha), atol=1e-12)
    # P_3 = I - Pi_f(span of the 10 rows): the band's smoothstep of the smallest direction
    ref = pj._generalized_projector_numpy(J10, np.ones(10), pj.DEFAULT_RTOL, pj.DEFAULT_ZERO_TOL, 1e-3)
    np.testing.assert_allclose(P[2], ref, atol=1e-12)
    if sigma == 0.5:  # well conditioned: the 10 rows span R^7, nothing is left to task 3
        assert np.abs(P[2]).max() < 1e-12
    if sigma == 5e-4:  # inside the band (after row normalisation too): a direction partly kept
        assert np.abs(P[2]).max() > 1e-3


@pytest.mark.parametrize("kernels", ["native", "numpy"])
def test_torque_is_continuous_at_the_stretched_posture_itself(robot, kernels):
    """At q = 0 with q2 = q4 = q6 = d the ee Jacobian's vertical row vanishes with d. It used
    to count fully until its norm fell under zero_tol and then drop at once (a 3 N m jump
    between d = 1e-12 and 1e-11). With the band applied to rows relative to their block,
    the torque is continuous in d down to d = 0 (the review's test was 0.035 rad away)."""
    if kernels == "native":
        require_core()
    sc = g.load_scenario("icra2015-static")
    ctrl = sc.controller("analytical", kernels=kernels)
    ds = np.concatenate([[0.0], np.logspace(-16, -1, 151)])
    taus = []
    for d in ds:
        q = np.zeros(7)
        q[[1, 3, 5]] = d
        taus.append(ctrl.compute(q, np.zeros(7), 30.0).tau)  # ee on top, elbow, posture below
    taus = np.array(taus)
    steps = np.abs(np.diff(taus, axis=0)).max(axis=1)
    slopes = np.where(steps > 1e-9, steps / np.diff(ds), 0.0)  # rounding aside
    # a continuous torque: a bounded slope [N m/rad] all the way down to d = 0, the fade of
    # the vanishing row spread over its relative length 0..1e-3 (the jump was ~3 N m over
    # 1e-11 rad, a slope of 3e11)
    assert slopes.max() < 1e4, (ds[np.argmax(slopes) + 1], slopes.max())
    np.testing.assert_allclose(taus[1], taus[0], atol=1e-9)  # d = 1e-16 is d = 0


def test_stack_projector_checks_its_inputs():
    """A wrong shape read out of bounds, alpha = 1.5 gave an eigenvalue of -0.5: both are
    errors now, which name what was expected."""
    sp = g.StackProjector([3, 3, 7], 7)
    J = np.ones((13, 7))
    with pytest.raises(g.ShapeError, match=r"J .*must have shape \(13, 7\), got shape \(2, 7\)"):
        sp.compute(np.ones((2, 7)), np.zeros((3, 3)))
    with pytest.raises(g.ShapeError, match=r"alpha must have shape \(3, 3\), got shape \(2, 2\)"):
        sp.compute(J, np.zeros((2, 2)))
    with pytest.raises(g.RangeError, match=r"alpha entries must lie in \[0, 1\].*max 1.5"):
        sp.compute(J, np.full((3, 3), 1.5))
    with pytest.raises(g.NonFiniteError, match="must be finite"):
        sp.compute(np.full((13, 7), np.nan), np.zeros((3, 3)))
    with pytest.raises(g.ShapeError, match="out must be"):
        sp.compute(J, np.zeros((3, 3)), out=np.empty((3, 7, 6)))
    with pytest.raises(g.InputError, match="positive integer"):
        g.StackProjector([3, 3], 0)
    P = sp.compute(J.tolist(), np.zeros((3, 3)).tolist())  # lists are arrays too
    np.testing.assert_allclose(P, np.broadcast_to(np.eye(7), (3, 7, 7)))
