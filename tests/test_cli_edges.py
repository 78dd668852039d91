"""The command line for a newcomer (issue 37): short argument errors, info without a
robot, list's columns, a floating-base scenario on the QP backend by default."""

from __future__ import annotations

import json
import re

import pytest

import gproj_qp as g
from gproj_qp.cli import main


def test_a_bad_flag_is_one_line_naming_the_flag_once(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["run", "icra2015-static", "--duration", "-1"])
    err = capsys.readouterr().err
    assert ex.value.code == 2
    assert err == "gproj-qp run: error: --duration must be > 0, got -1 (see gproj-qp run --help)\n"
    with pytest.raises(SystemExit):
        main(["run", "icra2015-static", "--backend", "mpc"])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "usage:" not in err
    assert err.startswith("gproj-qp run: error: --backend: invalid choice: 'mpc'")
    with pytest.raises(SystemExit):
        main(["frob"])
    assert capsys.readouterr().err.startswith("gproj-qp: error: COMMAND: invalid choice: 'frob'")


def test_info_without_a_robot_reports_the_core(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"gproj-qp {g.__version__}\ncontrol cycle: ")
    assert "gproj-qp info ROBOT describes a robot" in out


def test_list_aligns_its_columns_however_long_the_names(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    block = out.split("scenarios (gproj-qp run NAME):\n")[1].split("robots (")[0].splitlines()
    starts = {len(re.match(r"  \S+\s+", line).group(0)) for line in block}
    assert len(block) >= 14 and len(starts) == 1  # every description starts in the same column
    assert "icra2015-tight-limits-lexicographic  The tight-limits run" in out


def test_a_floating_base_scenario_runs_on_the_qp_backend_by_default(tmp_path, capsys):
    out = tmp_path / "go2"
    assert main(["run", "go2-stand-lift", "--duration", "0.02", "--quiet", "--no-figures", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "go2 has a floating base: the QP backend (--backend qp" in err
    assert json.loads((out / "metrics.json").read_text())["backend"] == "qp"
    # asked for explicitly, the analytical backend is still refused with its reason
    assert main(["run", "go2-stand-lift", "--backend", "analytical", "--duration", "0.02", "--quiet"]) == 2
    assert "needs a fixed base" in capsys.readouterr().err
