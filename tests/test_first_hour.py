"""What a new user meets in the first hour: no silent jumps, no wrong acceptance, clear
errors for options that do not apply, and a CLI that says what it has."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.scenario import available_scenarios, load_scenario


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("gproj-qp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "gproj_qp.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def _paper_stack(robot):
    return g.TaskStack(
        [
            g.PostureTask("posture", robot, kp=5.0, kd=0.01),
            g.PositionTask("ee", robot, "ee", [0.6762, 0.047, 0.3781], kp=300.0, kd=80.0),
            g.PositionTask("elbow", robot, "elbow", [0.0866, 0.0, 0.701], kp=300.0, kd=80.0),
        ],
        priority="posture > ee > elbow",
    )


# 1 ----------------------------------------------------------------------- past transitions
def test_a_transition_that_starts_in_the_past_is_refused(robot):
    """It used to be accepted: after 2 s, a swap dated 0.5 s made the torque jump by 10 N m."""
    stack = _paper_stack(robot)
    sim = g.Simulation(g.make_controller("analytical", robot, stack))
    sim.run(2.0)
    with pytest.raises(g.ScheduleError, match=r"start = 0\.5 s, but the last control cycle was computed at t = 1\.999"):
        stack.swap("ee", "posture", start=0.5, duration=1.0)
    assert not stack.schedule.transitions  # nothing was scheduled
    # start="now": the transition begins at the last cycle, so its first effect is tiny
    stack.swap("ee", "posture", start="now", duration=1.0)
    tr = stack.schedule.transitions[0]
    assert tr.t1 == pytest.approx(1.999) and tr.t2 == pytest.approx(2.999)
    log = sim.run(1.5).log
    step = np.abs(np.diff(log["tau_cmd"], axis=0)).max()
    assert step < 0.5, step  # N m per cycle (the past start gave 10.3 N m)
    with pytest.raises(g.ScheduleError, match="start must be a time"):
        stack.remove("elbow", start="later", duration=1.0)


def test_a_new_run_from_zero_rewinds_the_stack_clock(robot):
    stack = _paper_stack(robot)
    sim = g.Simulation(g.make_controller("analytical", robot, stack))
    sim.run(1.0)
    sim.reset()
    stack.swap("ee", "posture", start=0.5, duration=1.0)  # in the future of the new run
    assert stack.clock is None


# 2 ----------------------------------------------------------------------- priorities name every task
def test_a_priority_that_leaves_a_task_out_is_an_error(robot):
    posture = g.PostureTask("posture", robot, kp=5.0, kd=0.01)
    ee = g.PositionTask("ee", robot, "ee", [0.6, 0.0, 0.4], kp=300.0, kd=80.0)
    with pytest.raises(g.PriorityError, match=r"does not mention task\(s\) \['ee'\].*'posture, ee'"):
        g.TaskStack([posture, ee], priority="posture")
    free = g.TaskStack([posture, ee], priority="posture, ee")  # named alone: explicitly free
    assert free.priority_at(0.0).relation("posture", "ee") == "free"
    stack = g.TaskStack([posture, ee], priority="posture > ee")
    with pytest.raises(g.PriorityError, match=r"does not mention task\(s\) \['posture'\]"):
        stack.transition_to("ee", start=1.0, duration=1.0)


# 3 ----------------------------------------------------------------------- gains checked at construction
def test_the_dynamics_formulation_without_acceleration_gains_fails_at_construction(robot):
    stack = _paper_stack(robot)  # torque-level gains only
    with pytest.raises(g.GainError, match=r"acceleration gains.*\['posture', 'ee', 'elbow'\]"):
        g.make_controller("qp", robot, stack, formulation="dynamics")
    g.make_controller("qp", robot, stack)  # the wrench formulation needs none


# 4 ----------------------------------------------------------------------- options of another backend
def test_an_option_of_another_backend_is_a_clear_error(robot):
    stack = _paper_stack(robot)
    with pytest.raises(g.InputError, match=r"\['formulation'\] do not apply to the 'analytical' backend.*'qp' backend"):
        g.make_controller("analytical", robot, stack, formulation="dynamics")
    with pytest.raises(g.InputError, match=r"\['solver_speed'\] do not apply to the 'qp' backend; its options are"):
        g.make_controller("qp", robot, stack, solver_speed=2)
    sc = load_scenario("icra2015-static")
    with pytest.raises(g.InputError, match="'formulation'"):
        sc.controller("analytical", formulation="dynamics")


def test_qp_options_on_the_cli_select_the_qp_backend_or_are_refused(tmp_path):
    out = _cli("run", "icra2015-static", "--formulation", "dynamics", "--duration", "0.05", "--no-figures",
               "--quiet", "--out", str(tmp_path / "r"))  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "--formulation selects the QP backend" in out.stderr
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["backend"] == "qp" and m["formulation"] == "dynamics"
    out = _cli("run", "icra2015-static", "--backend", "analytical", "--solver", "daqp")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "--solver applies to the QP backend" in lines[0]


# 5 ----------------------------------------------------------------------- flags named, sizes checked
def test_bad_flag_values_name_the_flag_and_huge_runs_are_refused():
    out = _cli("run", "icra2015-static", "--torque-limit-scale", "-1")
    assert out.returncode == 2 and "--torque-limit-scale must be > 0, got -1" in out.stderr
    assert ".toml" not in out.stderr  # the shipped file is not blamed
    out = _cli("run", "icra2015-static", "--duration", "1e9")
    assert out.returncode == 2
    assert "would write about" in out.stderr and "GB of log" in out.stderr and "--max-log-gb" in out.stderr
    out = _cli("run", "icra2015-static", "--duration", "nan")
    assert out.returncode == 2 and "--duration must be finite" in out.stderr


# 6 ----------------------------------------------------------------------- discoverability
def test_list_names_every_shipped_scenario_and_robot_and_run_help_too():
    out = _cli("list")
    assert out.returncode == 0, out.stderr
    for name in available_scenarios():
        assert name in out.stdout
    for name in g.available_robots():
        assert name in out.stdout
    assert "proxqp" in out.stdout and "wrench, dynamics" in out.stdout and "control cycle:" in out.stdout
    help_ = _cli("run", "--help").stdout
    for name in available_scenarios():
        assert name in help_
    for option in ("--backend", "--formulation", "--solver", "--duration", "--max-log-gb"):
        block = help_.split(option, 2)[-1][:200]
        assert len(block.strip()) > 20, option  # every option has a help text
    soak_help = _cli("soak", "--help").stdout
    assert "seed of the random schedule" in soak_help and "print the reports as JSON" in soak_help


def test_render_writes_the_robot_name_by_default(tmp_path):
    out = _cli("render", "lwr4", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "lwr4.png").is_file()


# 7 ----------------------------------------------------------------------- API consistency, exact time
def test_stack_queries_are_properties_and_builders_are_methods(robot):
    stack = _paper_stack(robot)
    stack.swap("ee", "elbow", start=1.0, duration=1.0)
    assert isinstance(stack.final_priority, g.PriorityMatrix)
    assert stack.final_priority.relation("elbow", "ee") == "elbow > ee"
    A = stack.build_matrix("elbow > ee > posture")
    assert A.relation("posture", "elbow") == "elbow > posture"


def test_simulated_time_is_counted_in_cycles(robot):
    sim = g.Simulation(g.make_controller("analytical", robot, _paper_stack(robot)))
    res = sim.run(2.0)
    assert res.duration == 2.0 and res.cycles == 2000
    assert res.log["t"][-1] == 1.999
    res = sim.run(1.0)  # continues
    assert res.duration == 3.0 and res.log["t"][0] == 2.0


# 8 ----------------------------------------------------------------------- progress in a captured log
def test_progress_in_a_log_file_is_one_line_at_a_time(robot, capfd):
    sim = g.Simulation(g.make_controller("analytical", robot, _paper_stack(robot)))
    from gproj_qp import simulation

    bar = simulation._Progress(10.0, True, period=0.0)
    assert not bar.tty  # pytest captures stderr: not a terminal
    for t in (1.0, 2.0, 3.0):
        bar.update(t)
    bar.close()
    err = capfd.readouterr().err
    assert "\r" not in err and err.count("\n") == 3 and "s simulated" in err
    sim.run(0.01, progress=True)  # below 3 s: no bar
    assert capfd.readouterr().err == ""
