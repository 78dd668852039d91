"""What a run writes and says: its folder (never overwritten, the same layout for run and
demo), the video (a clear error without its plugin; as bright as the render), a short
run's contact switches, the wall-clock overruns' wording."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.cli import main
from gproj_qp.experiment import VIDEO_COLOUR, run_scenario
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario
from gproj_qp.simulation import budget_overrun_sentence


def test_video_without_the_ffmpeg_plugin_is_a_clear_error_before_the_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the plugin not installed
    sc = load_scenario("icra2015-static")
    with pytest.raises(g.GprojError, match=r"pip install 'gproj-qp\[video\]' \(imageio and its ffmpeg plugin"):
        run_scenario(sc, "analytical", tmp_path / "run", duration=0.05, figures=False, video=True)
    assert not (tmp_path / "run").exists()  # refused before any simulation
    code = main(["run", "icra2015-static", "--duration", "0.05", "--video", "--quiet", "--out", str(tmp_path / "cli")])
    err = capsys.readouterr().err
    assert code == 2 and "gproj-qp: error: a video (--video) needs the 'video' extra" in err
    assert "Traceback" not in err


def _decode_first_frame(path, width, height):
    """The MP4's first frame, converted to RGB with exact rounding (as a browser's decoder)."""
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    raw = subprocess.run(
        [exe, "-v", "error", "-i", str(path), "-sws_flags", "accurate_rnd+full_chroma_int", "-frames:v", "1",
         "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
        capture_output=True, check=True,
    ).stdout  # fmt: skip
    probe = subprocess.run([exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True).stderr
    return np.frombuffer(raw, np.uint8).reshape(height, width, 3), probe


def test_the_video_is_as_bright_as_the_render_and_says_its_colours(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as imageio

    from gproj_qp.render import render_image

    sc = load_scenario("icra2015-static")
    out = run_scenario(sc, "analytical", tmp_path / "run", duration=0.1, figures=False, video=True)
    frame, probe = _decode_first_frame(out.folder / "video.mp4", 640, 480)
    q0 = load_log(out.folder)["q"][0]
    still = imageio.imread(render_image(sc.robot, tmp_path / "still.png", q0, width=640, height=480))[..., :3]
    diff = still.astype(float) - frame.astype(float)
    same_scene = np.all(np.abs(diff) < 40.0, axis=2)  # the video's target markers aside
    assert same_scene.mean() > 0.99
    # mean brightness per channel, in 0-255 levels: ffmpeg's default conversion lost 0.5-1.4
    bias = diff[same_scene].mean(axis=0)
    assert np.all(np.abs(bias) < 0.3), bias
    assert "yuv420p(tv, smpte170m/bt709/iec61966-2-1" in probe, probe  # tagged: no player has to guess
    assert "accurate_rnd+full_chroma_int" in VIDEO_COLOUR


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


def test_runs_never_overwrite_each_other_and_run_and_demo_share_one_layout(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    sc = load_scenario("icra2015-static")
    first = run_scenario(sc, "qp", duration=0.05, figures=False)
    assert first.folder == Path("runs", "icra2015-static", "qp-wrench")  # was runs/icra2015-static-qp-wrench
    assert first.earlier is None
    kept = (first.folder / "metrics.json").read_bytes()
    second = run_scenario(load_scenario("icra2015-static"), "qp", duration=0.1, figures=False)
    assert second.folder.name == "qp-wrench-2" and second.earlier == first.folder
    assert (first.folder / "metrics.json").read_bytes() == kept  # the earlier run untouched
    third = run_scenario(load_scenario("icra2015-static"), "qp", first.folder, duration=0.05, figures=False)
    assert third.folder.name == "qp-wrench-3"  # an explicit folder holding a run: numbered too
    again = run_scenario(load_scenario("icra2015-static"), "qp", first.folder, duration=0.05, figures=False,
                         overwrite=True)  # fmt: skip
    assert again.folder == first.folder and again.earlier is None
    # the demo lays its runs out as run does: runs/<scenario>/<backend>[-<formulation>]
    assert main(["demo", "--duration", "0.02", "--quiet"]) == 0
    text = capsys.readouterr().out
    for scenario in ("icra2015-static", "icra2015-lemniscate"):
        for tag in ("analytical", "qp-wrench", "qp-dynamics"):
            folder = tmp_path / "runs" / scenario / tag
            if scenario == "icra2015-static" and tag == "qp-wrench":
                folder = folder.with_name("qp-wrench-4")  # three runs were there: a fourth folder
            assert (folder / "metrics.json").is_file(), (folder, sorted(p.name for p in folder.parent.iterdir()))
            assert f"{folder.relative_to(tmp_path)}/" in text
    dynamics = run_scenario(load_scenario("icra2015-lemniscate"), "qp", duration=0.02, figures=False,
                            controller_options={"formulation": "dynamics"})  # fmt: skip
    assert dynamics.folder.parent.name == "icra2015-lemniscate" and dynamics.folder.name == "qp-dynamics-2"


def test_wall_clock_overruns_are_said_not_to_change_the_simulated_results():
    m = {"budget_overruns": 3, "cycles": 1000, "dt": 0.001, "control_time_us": {"max": 2500.0}}
    text = budget_overrun_sentence(m)
    assert text is not None
    assert text.startswith("3 cycles of 1000 (0.3 %) took longer than the 1 ms control period in wall-clock time")
    assert "the longest 2.5 ms" in text and "changes no simulated result" in text and "load" in text
    assert budget_overrun_sentence(dict(m, budget_overruns=0)) is None


def test_figures_label_a_floating_base_s_panels_and_keep_the_legend_off_the_path(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from gproj_qp import figures
    from gproj_qp.experiment import run_data

    assert figures._angular_label(["posture"]) == "joint-space error [rad]"
    assert figures._angular_label(["orientation", "pose", "posture"]) == (
        "orientation, pose, joint error\n[rad; pose: m, rad]"
    )  # the G1's torso, swing and posture: not a joint-space error
    sc = load_scenario("icra2015-lemniscate")
    out = run_scenario(sc, "analytical", tmp_path / "lem", duration=9.0, figures=False)
    data = run_data(sc, load_log(out.folder), "analytical", sc.robot.tau_max)
    assert list(data.task_kinds) == ["posture", "position", "position"]
    kept = {}
    monkeypatch.setattr(figures, "_save", lambda fig, path: kept.setdefault("fig", fig) and Path(path))
    figures.plot_task_path([data], tmp_path / "ee_path.png", "ee", [(8.0, 9.0)])
    fig = kept["fig"]
    fig.canvas.draw()
    ax = fig.axes[0]
    legend = ax.get_legend().get_window_extent()
    assert legend.y1 <= ax.get_window_extent().y0  # below the path's axes, covering none of it
    plt.close(fig)
