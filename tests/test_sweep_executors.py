"""Sweeps under both executors: the same table, Ray's workers at the driver's priority,
SIGTERM, and resumes on another executor."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gproj_qp.sweep import load_sweep, read_table, run_sweep, sweep_from_dict

pytest.importorskip("ray")

#: columns that honestly differ between two executions: wall and control times, attempts
TIMING = ("seconds", "attempts", "control_time_us.p99")


def _metrics(path: Path) -> list[dict]:
    out = []
    for r in read_table(path):
        row = {}
        for k, v in r.items():
            if k in TIMING:
                continue
            try:
                row[k] = float(v)
            except ValueError:
                row[k] = v
        out.append(row)
    return out


def _same(a: list[dict], b: list[dict]) -> None:
    """Two tables agree: every text cell equal, every number to 1e-9 relative."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and isinstance(y[k], float):
                assert x[k] == pytest.approx(y[k], rel=1e-9, abs=1e-12, nan_ok=True), (k, x, y)
            else:
                assert x[k] == y[k], (k, x, y)


def _nice_of(pid: int) -> int:
    """A process's nice value, read from /proc/<pid>/stat (field 19)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[16])


def _watch_niceness(folder: Path, seen: dict[int, int], stop: threading.Event) -> None:
    """Read the nice value of every worker that marks a run as started in ``folder``."""
    while not stop.is_set():
        for marker in folder.glob("runs/*/started"):
            try:
                pid = int(marker.read_text())
                if pid not in seen:
                    seen[pid] = _nice_of(pid)
            except (OSError, ValueError, IndexError):
                continue  # the run ended meanwhile
        time.sleep(0.005)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads niceness from /proc")
def test_the_shipped_montecarlo_table_is_the_same_under_ray_whose_workers_run_at_normal_priority(tmp_path):
    spec = load_sweep("icra2015-montecarlo")  # its options as shipped (the 0.5 ms solver budget)
    spec.samples = 1  # one run per formulation
    spec.duration = 20.0  # the first hold with a Cartesian top task (ee) ends at 20 s
    local = run_sweep(spec, tmp_path / "local", workers=2, figures=False)
    seen: dict[int, int] = {}
    stop = threading.Event()
    watcher = threading.Thread(target=_watch_niceness, args=(tmp_path / "ray", seen, stop))
    watcher.start()
    try:
        ray = run_sweep(spec, tmp_path / "ray", executor="ray", workers=2, figures=False)
    finally:
        stop.set()
        watcher.join()
    assert local.counts == ray.counts == {"ok": 2}
    a, b = _metrics(local.table), _metrics(ray.table)
    assert len(a) == 2
    _same(a, b)
    # Ray's workers at the driver's priority (Ray's default: 15 above it), seen from outside
    # and recorded by each run
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    assert seen, "no Ray worker was seen running"
    assert set(seen.values()) == {mine}, seen
    for k in (0, 1):
        worker = json.loads((tmp_path / "ray" / "runs" / str(k) / "result.json").read_text())["worker"]
        assert worker["executor"] == "ray" and worker["nice"] == mine
        assert json.loads((tmp_path / "local" / "runs" / str(k) / "result.json").read_text())["worker"]["executor"] == (
            "local"
        )


TINY = {
    "sweep": {
        "name": "tiny",
        "scenario": "icra2015-static",
        "backend": "qp",
        "duration": 0.3,
        "samples": 2,
        "seed": 11,
        "metrics": ["max_torque_ratio", "max_torque_rate", "fallback_cycles"],
        "options": {"solver_budget": None},
    },
    "parameters": [
        {"path": "qp.formulation", "name": "formulation", "values": ["wrench", "dynamics"]},
        {"path": "plant.mass_scale", "name": "mass", "uniform": [0.8, 1.2]},
    ],
}


def test_a_resume_on_another_executor_is_recorded_as_such(tmp_path):
    spec = sweep_from_dict(TINY)
    first = run_sweep(spec, tmp_path, workers=2, figures=False)
    before = _metrics(first.table)
    (tmp_path / "runs" / "1" / "result.json").unlink()
    again = run_sweep(spec, tmp_path, executor="ray", workers=1, figures=False)
    assert again.ran == 1
    _same(_metrics(again.table), before)
    summary = json.loads((tmp_path / "summary.json").read_text())
    sessions = [(s["executor"], s["ran"], s["resumed"], s["interrupted"]) for s in summary["sessions"]]
    assert sessions == [("local", 4, False, False), ("ray", 1, True, False)]
    assert summary["executor"] == "ray" and summary["executors"] == {"local": 3, "ray": 1}
    resumed = json.loads((tmp_path / "runs" / "1" / "result.json").read_text())
    assert resumed["worker"]["executor"] == "ray"
    # nothing to do: a session that ran nothing, recorded too
    run_sweep(spec, tmp_path, workers=1, figures=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [(s["executor"], s["ran"]) for s in summary["sessions"]][-1] == ("local", 0)
    assert summary["executors"] == {"local": 3, "ray": 1}


def test_sigterm_stops_a_ray_sweep_cleanly_keeping_the_table_and_the_run_folders(tmp_path):
    spec = tmp_path / "slow.toml"
    spec.write_text(
        '[sweep]\nname = "slow"\nscenario = "icra2015-static"\nbackend = "qp"\nduration = 6.0\nsamples = 8\n'
        'seed = 3\n[[parameters]]\npath = "plant.mass_scale"\nuniform = [0.9, 1.1]\n'
    )
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gproj_qp.cli", "sweep", str(spec), "--executor", "ray", "--workers", "2",
         "--out", str(out), "--quiet", "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and not list(out.glob("runs/*/result.json")):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        assert list(out.glob("runs/*/result.json")), "no run finished in time"
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, (proc.returncode, stdout, stderr)
    assert "SIGTERM received" not in stderr and "logging.cc" not in stderr, stderr
    assert "sweep interrupted" in stderr
    rows = read_table(out / "results.csv")
    assert 1 <= len(rows) < 8
    for r in rows:  # every finished run is in the table, its folder kept
        assert (out / "runs" / r["run"] / "result.json").is_file()
        assert (out / "runs" / r["run"] / "metrics.json").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sessions"][-1]["interrupted"] is True and summary["sessions"][-1]["executor"] == "ray"
