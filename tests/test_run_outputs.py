"""What a run writes and says: a short run's contact switches."""

from __future__ import annotations

import json

from gproj_qp.cli import main


def test_a_short_run_reports_only_the_contact_switches_it_reached(tmp_path, capsys):
    out = tmp_path / "g1"
    code = main(["run", "g1-foot-switch", "--backend", "qp", "--duration", "1.0", "--quiet", "--no-figures",
                 "--out", str(out)])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 0
    assert "nan" not in text, text  # the switches at 2.5 s and 6 s were printed with nan
    support = json.loads((out / "metrics.json").read_text())["support"]
    assert support["switches"] == []
    assert [(s["contact"], s["kind"], s["t_start"]) for s in support["switches_after_end"]] == [
        ("right_foot", "release", 2.5),
        ("right_foot", "engage", 6.0),
    ]
