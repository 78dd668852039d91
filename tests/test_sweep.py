"""Sweeps: specs, determinism across executors and worker counts, failures, crashes, resume."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.cli import main
from gproj_qp.scenario import scenario_from_dict
from gproj_qp.simulation import PlantMismatch
from gproj_qp.sweep import METRICS_KEYS, available_sweeps, load_sweep, read_table, run_sweep, sweep_from_dict

TINY = {
    "sweep": {
        "name": "tiny",
        "scenario": "icra2015-static",
        "backend": "qp",
        "duration": 0.3,
        "samples": 2,
        "seed": 11,
        "metrics": ["max_torque_ratio", "max_torque_rate", "fallback_cycles", "phases.0.max_error.ee"],
        "success": ["fallback_cycles == 0"],
        "options": {"solver_budget": None},  # the same work whatever the machine's load
    },
    "parameters": [
        {"path": "qp.formulation", "name": "formulation", "values": ["wrench", "dynamics"]},
        {"path": "plant.mass_scale", "name": "mass", "uniform": [0.8, 1.2]},
        {"path": "plant.q_noise_std", "name": "noise", "loguniform": [1e-5, 1e-3]},
        {"path": "plant.latency_cycles", "name": "latency", "integers": [0, 3]},
    ],
}


def _spec(**sweep):
    d = {"sweep": dict(TINY["sweep"], **sweep), "parameters": [dict(p) for p in TINY["parameters"]]}
    return d


def _content(path):
    """The table without the columns that honestly vary (wall time, attempts), numbers as
    numbers."""
    out = []
    for r in read_table(path):
        row = {}
        for k, v in r.items():
            if k in ("seconds", "attempts"):
                continue
            try:
                row[k] = float(v)
            except ValueError:
                row[k] = v
        out.append(row)
    return out


def _same(a, b):
    """Two tables agree: every text cell equal, every number to 1e-9 relative (another process
    may round a floating-point sum differently in its last bits)."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and isinstance(y[k], float):
                assert x[k] == pytest.approx(y[k], rel=1e-9, abs=1e-12), (k, x, y)
            else:
                assert x[k] == y[k], (k, x, y)


def test_shipped_sweeps_load_with_their_run_counts():
    shipped = available_sweeps()
    assert {"icra2015-montecarlo", "icra2015-transitions"} <= set(shipped)
    assert len(load_sweep("icra2015-montecarlo").runs()) == 200
    assert len(load_sweep("icra2015-transitions").runs()) == 16


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"parameters": [{"path": "plant.mass_scale"}]}, "give exactly one of"),
        ({"parameters": [{"path": "plant.mass_scale", "uniform": [1.2, 0.8]}]}, "low end"),
        ({"parameters": [{"path": "plan.mass_scale", "values": [1.0]}]}, "cannot address 'plan.mass_scale'"),
        ({"parameters": [{"path": "tasks.hand.kp", "values": [1.0]}]}, "no task 'hand'"),
        ({"parameters": [{"path": "plant.mass_scale", "values": [-1.0]}]}, r"plant\.mass_scale.*must be > 0"),
        ({"parameters": [{"path": "plant.mass_scale", "loguniform": [0.0, 1.0]}]}, "must be > 0"),
        ({"parameters": [{"path": "plant.latency_cycles", "values": [1.5]}]}, "whole number"),
        ({"sweep": {"name": "x", "scenario": "nope"}}, "nope"),
        ({"sweep": {"name": "x", "scenario": "icra2015-static", "colour": 1}}, "unknown key"),
        ({"sweep": {"name": "x", "scenario": "icra2015-static", "success": ["fallbacks ~ 0"]}}, "a condition is"),
        ({"parameters": [{"path": "plant.seed", "name": "run", "values": [1]}]}, "clash"),
        ({"sweep": {"name": "x", "scenario": "icra2015-static", "metrics": ["max_torq_ratio"]}}, "unknown metric"),
        ({"parameters": [{"path": "scenario", "values": ["icra2015-static", "nope"]}]}, "nope"),
    ],
)
def test_bad_specs_name_the_entry_and_the_fault(change, match):
    d = {"sweep": {"name": "bad", "scenario": "icra2015-static"}, "parameters": []}
    d.update(change)
    with pytest.raises(g.SweepError, match=match):
        sweep_from_dict(d)


@pytest.mark.parametrize("name", ["../escape", "/tmp/absolute", "a/b", ".."])
def test_a_sweep_name_that_would_leave_sweeps_is_refused(tmp_path, monkeypatch, name):
    with pytest.raises(g.SweepError, match=r"\[sweep.name\] the sweep name .* cannot name a folder in sweeps/"):
        sweep_from_dict(_spec(name=name))
    spec = sweep_from_dict(_spec())
    spec.name = name  # a spec changed in code
    monkeypatch.chdir(tmp_path)
    with pytest.raises(g.InputError, match=r"no path separator, no absolute path, no '\.\.'"):
        run_sweep(spec, workers=1, figures=False)
    assert list(tmp_path.iterdir()) == []


def test_a_huge_sweep_is_refused_before_any_run_is_made(tmp_path, capsys):
    huge = _spec(samples=500_000_000_000)  # 2 formulations x 5e11 draws: 1e12 runs
    t0 = time.perf_counter()
    with pytest.raises(g.SweepError, match=r"1,000,000,000,000 runs .* more than the limit of 100,000: .*max_runs"):
        sweep_from_dict(huge)
    assert time.perf_counter() - t0 < 5.0  # counted, not expanded (which took minutes and gigabytes)
    assert g.sweep.MAX_RUNS == 100_000
    with pytest.raises(g.SweepError, match=r"4 runs .* more than the limit of 3"):  # a lower limit, by the caller
        sweep_from_dict(_spec(), max_runs=3)
    assert sweep_from_dict(_spec(samples=60_000, max_runs=120_000)).count() == 120_000  # the spec raises it
    assert sweep_from_dict(_spec(samples=60_000), max_runs=120_000).max_runs == 120_000  # or the caller
    with pytest.raises(g.SweepError, match=r"\[sweep.max_runs\] must be a whole number >= 1"):
        sweep_from_dict(_spec(max_runs=0))
    spec = sweep_from_dict(_spec())
    spec.samples = 10**9  # changed after loading: refused by run_sweep before a folder is made
    with pytest.raises(g.SweepError, match=r"2,000,000,000 runs"):
        run_sweep(spec, tmp_path / "o", workers=1, figures=False)
    assert not (tmp_path / "o").exists()
    p = tmp_path / "huge.toml"
    p.write_text('[sweep]\nname = "huge"\nscenario = "icra2015-static"\nsamples = 500000000000\n')
    assert main(["sweep", str(p), "--out", str(tmp_path / "h"), "--quiet"]) == 2
    assert "500,000,000,000 runs" in capsys.readouterr().err
    assert main(["sweep", str(p), "--out", str(tmp_path / "h"), "--quiet", "--max-runs", "10"]) == 2
    assert "more than the limit of 10:" in capsys.readouterr().err and not (tmp_path / "h").exists()


def test_runs_are_deterministic_and_every_draw_in_range():
    a, b = sweep_from_dict(_spec()).runs(), sweep_from_dict(_spec()).runs()
    assert a == b and len(a) == 4
    assert [r["params"]["formulation"] for r in a] == ["wrench", "wrench", "dynamics", "dynamics"]
    for r in a:
        assert 0.8 <= r["params"]["mass"] <= 1.2 and 1e-5 <= r["params"]["noise"] <= 1e-3
        assert r["params"]["latency"] in (0, 1, 2, 3)
    assert len({r["seed"] for r in a}) == 4  # every run its own noise seed
    assert sweep_from_dict(_spec(seed=12)).runs() != a


def test_local_and_ray_workers_give_the_same_table_and_a_resume_runs_only_what_is_missing(tmp_path):
    spec = sweep_from_dict(_spec())
    one = run_sweep(spec, tmp_path / "one", workers=1, figures=False)
    assert one.counts == {"ok": 4}
    two = run_sweep(spec, tmp_path / "two", workers=2, figures=True)
    ray = run_sweep(spec, tmp_path / "ray", executor="ray", workers=2, figures=False)
    _same(_content(one.table), _content(two.table))
    _same(_content(one.table), _content(ray.table))
    rows = _content(one.table)
    assert len({r["max_torque_rate"] for r in rows}) == 4  # the draws changed the runs
    assert {f.name for f in two.figures} == {"success_rate.png", "metrics.png"}
    assert all(f.stat().st_size > 10_000 for f in two.figures)
    # per-run results and full metrics are kept
    assert (tmp_path / "one" / "runs" / "2" / "metrics.json").is_file()
    assert not list((tmp_path / "one" / "runs").glob("*/log.npz"))  # logs are not kept by default
    # resume: one result removed, one run again; the table is the same
    (tmp_path / "one" / "runs" / "1" / "result.json").unlink()
    again = run_sweep(spec, tmp_path / "one", workers=2, figures=False)
    assert again.ran == 1
    _same(_content(again.table), rows)
    assert run_sweep(spec, tmp_path / "one", workers=2, figures=False).ran == 0
    # a different sweep into the same folder is refused
    with pytest.raises(g.SweepError, match="different sweep"):
        run_sweep(sweep_from_dict(_spec(seed=99)), tmp_path / "one", figures=False)


def test_a_failing_run_is_a_row_with_its_error_and_the_sweep_goes_on(tmp_path):
    d = {
        "sweep": dict(TINY["sweep"], samples=1),
        "parameters": [{"path": "tasks.ee.kd", "name": "ee_kd", "values": [80.0, -5.0]}],
    }
    out = run_sweep(sweep_from_dict(d), tmp_path, workers=2, figures=True)
    rows = read_table(out.table)
    assert [r["status"] for r in rows] == ["ok", "failed"]
    assert "kd" in rows[1]["error"] and "ScenarioError" in rows[1]["error"]
    assert rows[0]["success"] == "true" and rows[1]["success"] == "false"
    assert out.figures  # drawn from the finished run


def _kill_first_started(folder: Path, killed: list[int]) -> None:
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and not killed:
        for marker in folder.glob("runs/*/started"):
            try:
                pid = int(marker.read_text())
            except (OSError, ValueError):
                continue
            time.sleep(0.3)  # mid-run: the scenario is built and simulating
            os.kill(pid, signal.SIGKILL)
            killed.append(int(marker.parent.name))
            return
        time.sleep(0.01)


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_killed_worker_reruns_its_run_and_leaves_the_others_intact(tmp_path, executor):
    # long enough that the kill lands mid-run (3 s of simulation took 0.3 s once the
    # compiled cycle's solver got faster, and the kill found its worker done)
    spec = sweep_from_dict(_spec(duration=8.0, samples=1))
    killed: list[int] = []
    watcher = threading.Thread(target=_kill_first_started, args=(tmp_path, killed))
    watcher.start()
    out = run_sweep(spec, tmp_path, executor=executor, workers=2, figures=False)
    watcher.join()
    assert len(killed) == 1
    rows = read_table(out.table)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    if executor == "local":  # Ray retries a dead worker's task itself and does not say so
        assert rows[killed[0]]["attempts"] == "2"
    reference = run_sweep(spec, tmp_path / "again", workers=1, figures=False)
    _same(_content(out.table), _content(reference.table))


def test_a_run_whose_worker_dies_beyond_its_retries_is_marked_crashed(tmp_path):
    # 20 s of simulation (~2 s of compute): a 3 s run could end before the kill landed, 0.3 s
    # after its start (CI saw it 'ok'); none is rerun here, so the margin costs one run
    spec = sweep_from_dict(_spec(duration=20.0, samples=1, retries=0))
    killed: list[int] = []
    watcher = threading.Thread(target=_kill_first_started, args=(tmp_path, killed))
    watcher.start()
    out = run_sweep(spec, tmp_path, workers=2, figures=False)
    watcher.join()
    rows = read_table(out.table)
    k = killed[0]
    assert rows[k]["status"] == "crashed" and "signal 9" in rows[k]["error"]
    assert rows[1 - k]["status"] == "ok"
    # a resume leaves the crashed run alone unless asked
    assert run_sweep(spec, tmp_path, workers=2, figures=False).ran == 0
    assert run_sweep(spec, tmp_path, workers=2, figures=False, retry_failed=True).counts == {"ok": 2}


def test_the_sweep_command(tmp_path, capsys):
    import tomllib  # noqa: F401 - Python >= 3.11 here

    spec = tmp_path / "tiny.toml"
    spec.write_text(
        '[sweep]\nname = "tiny"\nscenario = "icra2015-static"\nbackend = "analytical"\nduration = 0.2\n'
        '[[parameters]]\npath = "scenario.torque_limit_scale"\nvalues = [0.5, 1.0]\n'
    )
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "2", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "2 runs (2 ok)" in text and "runs/min" in text and "results.csv" in text
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert main(["sweep", str(spec), "--executor", "local", "--address", "auto"]) == 2


def test_control_latency_delays_the_torque_by_whole_cycles():
    sc = g.load_scenario("icra2015-static")
    sc.mismatch = PlantMismatch(latency_cycles=3)
    ctrl = sc.controller("qp")
    log = sc.simulation(ctrl, q0=sc.robot.q0 + 0.05).run(0.5).log  # started off target: the torque changes
    tau_cmd = np.clip(log["tau_cmd"], -ctrl.tau_limit, ctrl.tau_limit)
    assert np.abs(log["tau_applied"][3:] - tau_cmd[:-3]).max() < 1e-9
    assert np.abs(log["tau_applied"][3:] - tau_cmd[3:]).max() > 1e-6  # and not the same cycle's
    with pytest.raises(g.InputError, match="latency_cycles"):
        PlantMismatch(latency_cycles=-1)
    with pytest.raises(g.ScenarioError, match=r"plant\.latency_cycles"):
        scenario_from_dict({**_doc(), "plant": {"latency_cycles": 2.5}})


def _doc():
    import tomllib

    from gproj_qp.scenario import scenario_path

    return tomllib.loads(scenario_path("icra2015-static").read_text())


def test_schedule_variants_are_scenarios_and_metric_keys_match_a_run(tmp_path):
    d = {
        "sweep": {
            "name": "variants",
            "scenario": "icra2015-static",
            "backend": "analytical",
            "duration": 0.5,
            "metrics": ["max_torque_rate", "scenario", "phases.0.label"],
        },
        "parameters": [{"path": "scenario", "name": "schedule", "values": ["icra2015-static", "icra2015-fast-swap"]}],
    }
    out = run_sweep(sweep_from_dict(d), tmp_path, workers=2, figures=False)
    rows = read_table(out.table)
    assert [r["schedule"] for r in rows] == ["icra2015-static", "icra2015-fast-swap"]
    assert all(r["status"] == "ok" for r in rows)
    assert [r["scenario"] for r in rows] == ["icra2015-static", "icra2015-fast-swap"]  # each run's own scenario
    assert rows[0]["phases.0.label"] == "posture > ee > elbow"
    import json

    keys = set(json.loads((tmp_path / "runs" / "0" / "metrics.json").read_text()))
    assert keys == METRICS_KEYS - {"support"}  # the list the spec is checked against is the real one
