"""The command line for a newcomer (issue 37): a floating-base scenario on the QP backend
by default."""

from __future__ import annotations

import json

from gproj_qp.cli import main


def test_a_floating_base_scenario_runs_on_the_qp_backend_by_default(tmp_path, capsys):
    out = tmp_path / "go2"
    assert main(["run", "go2-stand-lift", "--duration", "0.02", "--quiet", "--no-figures", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "go2 has a floating base: the QP backend (--backend qp" in err
    assert json.loads((out / "metrics.json").read_text())["backend"] == "qp"
    # asked for explicitly, the analytical backend is still refused with its reason
    assert main(["run", "go2-stand-lift", "--backend", "analytical", "--duration", "0.02", "--quiet"]) == 2
    assert "needs a fixed base" in capsys.readouterr().err
