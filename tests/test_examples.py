"""Every example runs headless in its short mode and writes what it says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(name: str, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--short", "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_every_example_is_covered():
    scripts = {p.name for p in EXAMPLES.glob("*.py")}
    assert scripts == {
        "compare_constrained_vs_analytical.py",
        "priority_network.py",
        "insertion_deletion.py",
        "soft_priorities.py",
        "contact_switching.py",
    }


def test_compare_constrained_vs_analytical(tmp_path):
    out = _run("compare_constrained_vs_analytical.py", tmp_path, "--scenarios", "icra2015-static,joint-limit")
    assert out.returncode == 0, out.stderr
    md = (tmp_path / "compare.md").read_text()
    assert "## icra2015-static" in md and "## joint-limit" in md
    for name in ("errors.png", "torques.png", "joints.png"):
        assert (tmp_path / "icra2015-static" / name).exists()
    summary = json.loads((tmp_path / "compare.json").read_text())
    # nominal limits: the constrained eq. 5 is the analytical torque
    assert summary["icra2015-static"]["agreement"]["max_torque_difference"] < 1e-9
    # a joint target beyond the range: only the QP keeps the joint inside
    assert summary["joint-limit"]["qp/wrench"]["joint_limit_violation"] < 1e-8
    assert summary["joint-limit"]["analytical"]["joint_limit_violation"] > 1e-3


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("priority_network.py", ["network_errors.png"]),
        ("insertion_deletion.py", ["torques_smooth.png", "torques_abrupt.png"]),
        ("soft_priorities.py", ["soft_sweep.png"]),
    ],
)
def test_small_examples(tmp_path, name, expected):
    out = _run(name, tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    for f in expected:
        assert (tmp_path / f).exists(), f


def test_contact_switching(tmp_path):
    """The G1's release, blended, interpolated and abrupt: the table and the figure."""
    out = _run("contact_switching.py", tmp_path)
    assert out.returncode == 0, out.stderr
    md = (tmp_path / "contact_switching.md").read_text()
    rows = [r for r in md.splitlines() if r.startswith("| right_foot release")]
    assert len(rows) == 3, md  # the short mode: the release only
    steps = {r.split("|")[2].strip(): float(r.split("|")[4]) for r in rows}  # variant -> own step [N m]
    blend = next(v for k, v in steps.items() if k.startswith("blend"))
    abrupt = next(v for k, v in steps.items() if k.startswith("abrupt"))
    assert abrupt > 10.0 * blend, steps
    assert (tmp_path / "contact_switching.png").stat().st_size > 20_000
