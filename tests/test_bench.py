"""The benchmark command works and reports every figure it promises.

Timing is never asserted here (the machines are shared and noisy): these tests check
that the benchmark runs, measures what it says, and reports it in a usable form.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import require_core

from gproj_qp import bench, core
from gproj_qp.scenario import load_scenario


@pytest.fixture(scope="module")
def record():
    return bench.run_benchmark(120, solvers=["gi"], naive_cycles=10, humanoid=True)


def test_every_backend_and_the_baseline_are_timed(record):
    names = {r["name"] for r in record["rows"]}
    for expected in (
        "projectors (numpy)",
        "projectors (naive baseline)",
        "one projector P_i (generalized_projector)",
        "one projector P_i (naive baseline)",
        "analytical",
        "qp/wrench (gi)",
        "qp/wrench (gi, always solve)",
        "qp/dynamics (gi)",
        "qp/dynamics (gi, always solve)",
        "naive baseline: literal Alg. 1-2 + plain eq. 5",
        "analytical [strict phases only]",
        "analytical [soft phases only]",
    ):
        assert expected in names, expected
    for r in record["rows"]:
        assert 0.0 < r["median_us"] <= r["p99_us"], r
        assert math.isfinite(r["speedup_vs_naive"]) and r["speedup_vs_naive"] > 0.0
    for name in ("naive baseline: literal Alg. 1-2 + plain eq. 5", "one projector P_i (naive baseline)"):
        baseline = next(r for r in record["rows"] if r["name"] == name)
        assert baseline["speedup_vs_naive"] == pytest.approx(1.0)
    # the replayed states cover both kinds of phase
    assert any(r["name"].endswith("[soft phases only]") and r["cycles"] > 0 for r in record["rows"])


def test_the_core_rows_compare_both_paths_on_the_same_states(record):
    """Each row of the issue's targets: the compiled path (replayed REPLAYS times) and the
    reference on the same states, their ratio, and the states' own p99 (each state's fastest
    replay), which no pause of the machine can raise above the p99 of every cycle."""
    require_core()
    rows = {(r["case"], r["controller"]): r for r in record["core"]}
    assert set(rows) == set(bench.TARGETS)
    for r in rows.values():
        c, ref = r["compiled"], r["reference"]
        assert r["compiled_in_use"] and not r["reference_in_use"]
        assert 0.0 < c["median_us"] <= c["p99_us"] and 0.0 < ref["median_us"] <= ref["p99_us"]
        assert 0.0 < c["state_p99_us"] <= c["p99_us"]
        one = c["one_state"]  # one state's replays: the machine's own spread
        assert 0.0 < one["median_us"] <= one["p99_us"]
        assert r["ratio"] == pytest.approx(ref["median_us"] / c["median_us"])
        assert r["meets_target"] == (c["median_us"] <= r["target_us"])
        assert r["p99_target_us"] == bench.P99_TARGET_US
        assert r["meets_p99_target"] == (c["p99_us"] <= r["p99_target_us"])
    solved = rows[("limits binding, QP solved every cycle", "qp/wrench")]
    assert solved["compiled_solved_fraction"] == pytest.approx(1.0)
    table = bench.format_table(record)
    assert "states p99" in table and f"{bench.REPLAYS} replays" in table and "one state p99" in table


def test_the_machines_own_pauses_are_measured_and_reported(record):
    """The clock-reading loop's gaps: counted, per millisecond of the loop's own duration,
    the longer ones a subset of the shorter, and printed under the core rows."""
    mp = record["machine_pauses"]
    assert 0.1 < mp["seconds"] < 30.0  # 1.5 million clock reads: tenths of a second
    assert 0.0 <= mp["per_ms_over_10us"] <= mp["per_ms_over_5us"]
    assert mp["longest_us"] > 0.0
    for m in (mp, bench.machine_pauses(0.002)):  # a gap counted over 5 (10) us: the longest is longer
        assert m["seconds"] > 0.0
        assert m["per_ms_over_5us"] == 0.0 or m["longest_us"] > 5.0
        assert m["per_ms_over_10us"] == 0.0 or m["longest_us"] > 10.0
    table = bench.format_table(record)
    assert f"{mp['per_ms_over_5us']:.2f} per ms longer than 5 us" in table


def test_the_always_solve_rows_really_solve(record):
    rows = {r["name"]: r for r in record["rows"]}
    # the paper stack at nominal limits: the unconstrained optimum is feasible
    assert rows["qp/wrench (gi)"]["solved_fraction"] == pytest.approx(0.0)
    assert rows["qp/wrench (gi, always solve)"]["solved_fraction"] == pytest.approx(1.0)


def test_machine_record_names_cpu_versions_and_threads(record):
    m = record["machine"]
    assert m["cores"] >= 1 and m["cpu"]
    for mod in ("numpy", "pinocchio", "mujoco", "proxsuite"):
        assert m["versions"][mod] not in ("", "n/a")
    assert set(m["blas_threads"]) == {"OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"}


def test_breakdown_stages_account_for_the_cycle(record):
    for backend, stages in record["breakdown"].items():
        by = {s["stage"]: s["median_us"] for s in stages}
        assert set(by) >= {"model update (Pinocchio)", "task terms", "projectors", "command", "full cycle"}
        assert all(v >= 0.0 for v in by.values()), backend
        assert by["full cycle"] > 0.0
    table = bench.format_table(record)
    assert "where the time goes" in table and "model update (Pinocchio)" in table


def test_breakdown_drives_the_real_command():
    """The staged cycle gives the controller's own torque (it times the real work)."""
    sc = load_scenario("icra2015-static")
    ctrl = sc.controller("analytical")
    q, dq = sc.robot.q0 + 0.05, np.full(7, 0.1)
    tau = ctrl.compute(q, dq, 6.0).tau.copy()
    stages = bench.stage_breakdown(ctrl, [(q, dq, 6.0)])
    assert len(stages) == 7
    assert np.allclose(ctrl.compute(q, dq, 6.0).tau, tau, atol=1e-12)


def test_scaling_fits_exponents_and_plots(tmp_path):
    res = bench.scaling_benchmark(ns=(7, 14), nts=(3,), cycles=6, naive_cycles=2)
    assert [(r["n"], r["nt"]) for r in res["rows"]] == [(7, 3), (14, 3)]
    for r in res["rows"]:
        assert r["qp_wrench"] > 0.0 and r["qp_dynamics"] > 0.0 and r["projectors_numpy"] > 0.0
        assert r["projectors_naive"] > 0.0
    assert {"qp_wrench@nt=3", "projectors_naive@nt=3"} <= set(res["exponents_in_n"])
    assert all(math.isfinite(v) for v in res["exponents_in_n"].values())
    path = bench.plot_scaling(res, tmp_path / "scaling.png")
    assert path.stat().st_size > 1000


def test_cli_json_record():
    out = subprocess.run(
        [sys.executable, "-m", "gproj_qp.cli", "bench", "--cycles", "60", "--solvers", "gi", "--json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    rec = json.loads(out.stdout)
    assert rec["cycles"] > 0 and rec["rows"] and rec["breakdown"]


def test_naive_projector_is_the_literal_algorithm():
    """The baseline computes what it claims (the classical projector for binary weights)."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3, 7))
    P = np.array(bench.naive_projector(J.tolist(), [1.0, 1.0, 1.0]))
    assert np.allclose(P, np.eye(7) - np.linalg.pinv(J) @ J, atol=1e-9)


def test_compiled_breakdown_times_the_real_kernel(record):
    """The compiled cycle's parts: the kernel it times writes the controller's own torque."""
    require_core()
    sc = load_scenario("icra2015-static")
    ctrl = sc.controller("analytical")
    assert ctrl.compiled_cycle, ctrl.compiled_cycle_reason
    q, dq = sc.robot.q0 + 0.05, np.full(7, 0.1)
    res = ctrl.compute(q, dq, 2.0)
    stages = bench.compiled_breakdown(ctrl, [(q, dq, 2.0)] * 9)
    by = {s["stage"]: s["median_us"] for s in stages}
    core_stages = [f"C++ core: {n}" for n in bench.CORE_STAGES]
    assert set(by) == {
        "Python: targets, gains, schedules",
        *core_stages,
        "the call into the core (arguments)",
        "Python: checks, result",
        "full cycle",
    }
    cyc = ctrl._cycle
    np.testing.assert_array_equal(cyc.out[cyc.layout.tau], res.tau)  # what the timed kernel computed
    # the core's own timers: every stage the analytical cycle runs took time, it solves no QP
    assert all(by[n] > 0.0 for n in core_stages[:4]) and by["C++ core: QP solve"] == 0.0
    # the core times its stages inside the call: on every call they add up to no more than the
    # call's own wall time (the same interval, so a pause of the machine cannot break this;
    # medians of separate runs can, and did: one paused stage against another run's full cycle)
    clock = time.perf_counter
    for _ in range(20):
        cyc.prepare(2.0)
        t0 = clock()
        cyc.kernel(q, dq, 2.0, float(getattr(ctrl, "_activation_lag", 0.0)))
        wall = clock() - t0
        inside = cyc.c.stage_times
        assert inside.shape == (len(bench.CORE_STAGES),) and np.all(inside >= 0.0)
        assert 0.0 < float(inside.sum()) <= wall, (inside, wall)
    assert set(record["compiled_breakdown"]) <= {"analytical", "qp/wrench (gi)", "qp/dynamics (gi)"}
    assert "compiled cycle, where the time goes" in bench.format_table(record)


def test_the_humanoid_cycle_is_timed_with_its_solve(record):
    rows = record["humanoid"]
    expected = [("qp/dynamics", False), ("qp/wrench", False)]
    if core.load() is not None:  # the compiled floating-base cycle, side by side with its reference
        expected.insert(0, ("qp/dynamics", True))
        assert rows[1]["ratio_to_compiled"] > 1.0
    assert [(r["controller"].split()[0], r["compiled"]) for r in rows] == expected
    for r in rows:
        assert r["cycles"] >= 100 and r["failed_cycles"] == 0 and r["qp_variables"] > 50
        assert 0.0 < r["solve"]["median_us"] < r["cycle"]["median_us"] <= r["cycle"]["p99_us"]
        if r["compiled"]:  # where the compiled cycle's time goes, by the core's own timers
            st = r["stages_us"]
            assert list(st)[: len(bench.CORE_STAGES)] == list(bench.CORE_STAGES) and all(v > 0.0 for v in st.values())
            assert sum(st.values()) <= 1.5 * r["cycle"]["median_us"]  # medians of parts: not additive exactly
    assert "humanoid's whole-body cycle" in bench.format_table(record)


def test_the_priority_modes_are_timed_on_binding_states(record):
    rows = record["lexicographic"]
    assert {(r["formulation"], r["mode"]) for r in rows} == {
        (f, m)
        for f in ("wrench", "dynamics")
        for m in ("weighted (compiled)", "weighted (Python)", "lexicographic (Python)")
    }
    for r in rows:
        assert r["cycles"] > 0 and 0.0 < r["median_us"] <= r["p99_us"]
        # binding states: every mode solves; a cascade solves one QP per strict level (3 here)
        assert r["solves_per_cycle"] > (1.5 if r["mode"].startswith("lexicographic") else 0.0), r
    assert "priority modes on the states where a limit binds" in bench.format_table(record)
