"""What the viewer's page says: the priority as a chain, the end of a live run (on the page
and the terminal, with the last state shown), a live run replayed, the replay's plots from
the first frame, and run folders never overwritten."""

from __future__ import annotations

import time

import numpy as np
import pytest

from gproj_qp.priority import PriorityMatrix
from gproj_qp.scenario import load_scenario

viewer = pytest.importorskip("gproj_qp.viewer")
pytest.importorskip("viser", reason="the viewer's tests need viser (the 'viz' or 'test' extra)")

NAMES = ["posture", "ee", "elbow", "x"]


@pytest.mark.parametrize(
    ("spec", "kw", "text"),
    [
        ("ee > elbow > posture > x", {}, "ee > elbow > posture > x"),
        ("ee > elbow > posture", {"removed": ["x"]}, "ee > elbow > posture; removed: x"),
        ("ee > elbow > x, ee > posture > x", {"soft": {("elbow", "posture"): 0.3}},
         "ee > {posture, elbow} > x; alpha[elbow,posture]=0.3"),
        ("ee > elbow, posture > x", {}, "ee > elbow; posture > x"),  # a network, not a chain: its pairs
    ],
)  # fmt: skip
def test_the_priority_is_shown_as_its_chain(spec, kw, text):
    assert viewer.priority_chain(PriorityMatrix.from_spec(NAMES, spec, **kw)) == text


def test_a_live_run_says_when_it_ends_shows_its_last_state_and_can_be_replayed(tmp_path):
    sc = load_scenario("icra2015-static")
    v = viewer.LiveViewer(sc, "analytical", out=tmp_path / "run", duration=0.5, speed=4.0).start()
    lines: list[str] = []

    def say(line: str) -> None:
        lines.append(line)
        if "Ctrl-C to stop the viewer" in line:
            raise KeyboardInterrupt  # as the user would, once the end is said

    try:
        assert v.wait(timeout=60.0)
        end = time.perf_counter() + 10.0
        while "The run finished" not in v.panels.status.content:
            assert time.perf_counter() < end, v.panels.status.content
            time.sleep(0.05)
        page = v.panels.status.content
        assert f"The run finished at t = 0.500 s of 0.5 s; its log is in {tmp_path / 'run'}" in page
        assert "**t = 0.499 s** (**ended**)" in page  # the last cycle's state, not a frame before it
        assert "priority: **posture > ee > elbow**" in page  # the chain, not its three pairs
    finally:
        viewer.serve_forever(v, print_fn=say)  # stops the viewer
    assert any(line.startswith("  the run finished at t = 0.500 s") for line in lines), lines
    # the live run's log is replayed (it has no metrics.json), its plots drawn from the first frame
    rv = viewer.ReplayViewer(tmp_path / "run").start()
    try:
        assert rv.window(0.0) == (0.0, pytest.approx(0.499))
        t_plot = np.asarray(rv.panels.err_plot.data[0])
        assert t_plot.size > 100 and t_plot[0] == 0.0  # not the placeholder's single point
        assert "plots 0.00-0.50 s" in rv.panels.status.content
    finally:
        rv.stop()
    # a second live run into the same folder: a numbered one, the first kept
    again = viewer.LiveViewer(load_scenario("icra2015-static"), "analytical", out=tmp_path / "run", duration=0.1)
    assert again.out == tmp_path / "run-2"
    default = viewer.LiveViewer(load_scenario("icra2015-static"), "qp", duration=0.1)
    assert default.out.parts[-3:] == ("runs", "icra2015-static", "view-qp-wrench")
