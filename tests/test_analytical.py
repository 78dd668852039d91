"""The analytical eq. 5 backend, the simulation runner and the run command."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import random_configurations

import gproj_qp as g
from gproj_qp.controllers import AnalyticalController, make_controller
from gproj_qp.errors import InputError
from gproj_qp.experiment import run_scenario
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario
from gproj_qp.simulation import Simulation


def test_command_is_eq5(robot, rng):
    sc = load_scenario("icra2015-static")
    ctrl = AnalyticalController(robot, sc.stack, singular_band=0.0)
    for q in random_configurations(robot, rng, 5, margin=0.3):
        dq = rng.normal(0.0, 0.3, robot.nv)
        for t in (0.0, 6.5, 21.0, 40.0, 51.5):  # strict and soft phases, removed task, insertion
            res = ctrl.compute(q, dq, t)
            # independent: Pinocchio terms, task_projectors, the paper's sum
            s = robot.state(q, dq)
            terms = [task.compute(s, t) for task in sc.stack.tasks]
            P = g.task_projectors([tt.jacobian for tt in terms], sc.stack.alpha_at(t))
            tau = s.gravity + sum(
                P[i] @ tt.jacobian.T @ task.wrench(tt) for i, (task, tt) in enumerate(zip(sc.stack.tasks, terms))
            )
            np.testing.assert_allclose(res.tau, tau, atol=1e-10)
            assert res.status == "ok" and not res.fallback


def test_run_folder_holds_log_metrics_table_and_figures(tmp_path):
    sc = load_scenario("icra2015-static")
    out = run_scenario(sc, "analytical", tmp_path / "run", duration=9.0)
    names = {p.name for p in (tmp_path / "run").iterdir()}
    assert {"log.npz", "metrics.json", "table1.md", "priorities_errors.png", "torques.png", "joints.png"} <= names
    assert "log.bin" not in names
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    for key in (
        "scenario",
        "backend",
        "dt",
        "duration",
        "phases",
        "max_torque_ratio",
        "max_torque_rate",
        "joint_limit_violation",
        "control_time_us",
        "fallback_cycles",
    ):
        assert key in m, key
    assert m["partial"] is False
    assert m["dt"] == 1e-3 and m["duration"] == pytest.approx(9.0)
    first = m["phases"][0]
    assert first["top_tasks"] == ["posture"]
    assert first["steady_state_error"]["posture"] < 1e-9
    assert first["steady_state_error"]["ee"] == pytest.approx(0.100, abs=1e-3)
    assert first["steady_state_error"]["elbow"] == pytest.approx(0.190, abs=1e-3)
    assert m["phases"][1]["complete"] is False  # only 1 s of the second hold was simulated
    log = load_log(tmp_path / "run")
    assert log["t"].shape == (9000,)
    assert np.all(np.isfinite(log["tau_cmd"]))
    assert out.metrics["fallback_cycles"] == 0
    table = (tmp_path / "run" / "table1.md").read_text()
    assert "| posture > ee > elbow | **" in table and "paper posture" in table


def test_interrupted_run_keeps_a_readable_log_and_partial_metrics(tmp_path):
    sc = load_scenario("icra2015-static")
    ctrl = make_controller("analytical", sc.robot, sc.stack)
    sim = Simulation(ctrl)

    def stop(t, res):
        if t >= 0.5:
            raise KeyboardInterrupt

    res = sim.run(5.0, out=tmp_path / "a", catch_interrupt=True, on_cycle=stop)
    assert res.interrupted
    log = load_log(tmp_path / "a")
    assert 500 <= log["t"].size <= 502
    with pytest.raises(KeyboardInterrupt):
        Simulation(ctrl).run(5.0, out=tmp_path / "b", on_cycle=stop)
    assert load_log(tmp_path / "b")["t"].size >= 500


def test_a_cycle_cut_short_leaves_no_half_written_row(tmp_path):
    """Ctrl-C lands anywhere in a cycle: between the row's first column and its last (the
    plant's applied torque, after mj_step) it must not leave a row of NaN in the log."""
    sc = load_scenario("icra2015-static")
    sim = Simulation(make_controller("analytical", sc.robot, sc.stack))
    make_limits = sim._new_limits

    def interrupting_limits():  # the limits check runs after the row's first columns, before its last
        lim = make_limits()
        check = lim.check

        def cut(t, tau, dq):
            if t >= 0.25:
                raise KeyboardInterrupt
            check(t, tau, dq)

        lim.check = cut
        return lim

    sim._new_limits = interrupting_limits
    res = sim.run(1.0, out=tmp_path / "r", catch_interrupt=True)
    assert res.interrupted and res.cycles == 250
    log = load_log(tmp_path / "r")
    assert log["t"].shape == (250,)
    for name in ("q", "dq", "tau_cmd", "tau_applied"):
        assert np.all(np.isfinite(log[name])), name


def test_the_log_writer_keeps_committed_rows_only(tmp_path):
    from gproj_qp.runlog import RunLogWriter

    w = RunLogWriter(tmp_path, {"t": (1, "s"), "q": (2, "rad")}, chunk_rows=4)
    for k in range(6):
        r = w.row()
        w.set(r, "t", k)
        if k == 5:  # flushed while a row is being filled: the row stays the caller's
            w.flush()
        w.set(r, "q", [k, -k])
        w.commit()
    r = w.row()
    w.set(r, "t", 99.0)  # never committed
    assert w.row() is not None and np.all(np.isnan(w.row()))  # handed out again, cleared
    with pytest.raises(InputError, match="commit"):
        RunLogWriter(tmp_path / "b", {"t": (1, "s")}).commit()
    w.close()
    log = load_log(tmp_path)
    np.testing.assert_array_equal(log["t"], np.arange(6.0))
    np.testing.assert_array_equal(log["q"][:, 1], -np.arange(6.0))


def test_a_killed_run_leaves_the_raw_log_readable(tmp_path):
    from gproj_qp.runlog import RunLogWriter

    w = RunLogWriter(tmp_path, {"t": (1, "s"), "q": (2, "rad")}, chunk_rows=10)
    for k in range(25):
        r = w.row()
        w.set(r, "t", k * 1e-3)
        w.set(r, "q", [k, -k])
        w.commit()
    w.flush()  # a process killed now never calls close(): the chunks on disk must be readable
    log = load_log(tmp_path)
    assert log["t"].shape == (25,)
    np.testing.assert_array_equal(log["q"][24], [24, -24])


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def test_cli_version_info_and_errors():
    out = _cli("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"gproj-qp {g.__version__}"
    out = _cli("info", "lwr4")
    assert out.returncode == 0
    assert "j7" in out.stdout and "176.0" in out.stdout and "ee" in out.stdout
    out = _cli("run", "no-such-scenario")
    assert out.returncode == 2
    assert "unknown scenario 'no-such-scenario'; valid scenarios are: " in out.stderr
    assert "'icra2015-lemniscate'" in out.stderr
    assert "'icra2015-static'" in out.stderr
    out = _cli("run", "icra2015-static", "--backend", "qp", "--solver", "gurobi", "--duration", "0.01")
    assert out.returncode == 2 and "unknown solver 'gurobi'" in out.stderr and "'proxqp'" in out.stderr


@pytest.mark.skipif(os.name != "posix", reason="POSIX pipes")
def test_cli_output_into_a_closed_pipe_is_not_a_traceback():
    """``gproj-qp info lwr4 | head -1``: the reader leaves; the command ends quietly (141, as a
    process ended by SIGPIPE), without a BrokenPipeError traceback."""
    exe = Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli"]
    r, w = os.pipe()
    os.close(r)  # the reader is gone before the first line
    try:
        out = subprocess.run([*cmd, "info", "lwr4"], stdout=w, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w)
    assert out.returncode == 141, out.stderr
    assert "Traceback" not in out.stderr and "BrokenPipeError" not in out.stderr


def test_cli_run_short_scenario_end_to_end(tmp_path):
    out = _cli("run", "icra2015-lemniscate", "--duration", "6.5", "--out", str(tmp_path / "r"), "--quiet")
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["scenario"] == "icra2015-lemniscate" and m["backend"] == "analytical"
    assert (tmp_path / "r" / "ee_path.png").exists()  # the moving target's path (paper Fig. 4)
    assert "written to" in out.stdout


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_sigint_keeps_a_readable_log_and_marks_metrics_partial(tmp_path):
    exe = Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli"]
    proc = subprocess.Popen(
        [*cmd, "run", "icra2015-static", "--out", str(tmp_path / "r"), "--no-figures", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while not (tmp_path / "r" / "log.bin").exists() or (tmp_path / "r" / "log.bin").stat().st_size < 100_000:
        assert time.time() < deadline and proc.poll() is None, "the run did not start"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["partial"] is True
    log = load_log(tmp_path / "r")
    assert 100 < log["t"].size < 65000
    assert np.all(np.isfinite(log["q"]))
    assert "PARTIAL" in stdout


@pytest.mark.slow
def test_paper_experiment_meets_table_1_criteria(tmp_path):
    """gproj-qp run icra2015-static: the top task of every phase settles below 1e-4; the
    lower of ee/elbow stays well off its target where they conflict; row 1 as Table I."""
    sc = load_scenario("icra2015-static")
    m = run_scenario(sc, "analytical", tmp_path, figures=False).metrics
    phases = m["phases"]
    assert [p["top_tasks"] for p in phases] == [["posture"], ["ee"], ["elbow"], ["ee"], ["elbow"]]
    for p in phases:
        for top in p["top_tasks"]:
            assert p["steady_state_error"][top] < 1e-4, p
    assert phases[1]["steady_state_error"]["elbow"] > 0.05
    assert phases[2]["steady_state_error"]["ee"] > 0.05
    assert phases[4]["steady_state_error"]["ee"] > 0.05
    assert phases[0]["steady_state_error"]["ee"] == pytest.approx(0.10, abs=2e-3)
    assert phases[0]["steady_state_error"]["elbow"] == pytest.approx(0.19, abs=2e-3)
    # transitions, removal and insertion are smooth: no torque step above 0.1 N m per ms
    assert m["max_torque_rate"] < 100.0
    assert m["fallback_cycles"] == 0
