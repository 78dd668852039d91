"""The live viewer: a priority change through its API starts an eq. 7 transition at the
next cycle (found in the run log, no torque step), the page shows the robot and the
priority heatmap in a real headless browser (Chromium), a recorded run is replayed, and
wrong uses get clear errors."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest

from gproj_qp.cli import main
from gproj_qp.errors import ScheduleError
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario

viewer = pytest.importorskip("gproj_qp.viewer")
pytest.importorskip("viser", reason="the viewer's tests need viser (the 'viz' or 'test' extra)")


def _wait_for(pred, timeout: float = 30.0) -> None:
    end = time.perf_counter() + timeout
    while not pred():
        if time.perf_counter() > end:
            raise AssertionError("timed out")
        time.sleep(0.02)


def test_the_heatmap_draws_each_entry():
    A = np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    img = viewer.priority_heatmap(A, ["posture", "ee", "elbow"], size=300)
    assert img.shape == (300, 300, 3) and img.dtype == np.uint8
    dark = np.all(img < (40, 90, 150), axis=2) & (img[:, :, 2] > 80)  # the colour of alpha = 1
    assert dark.sum() > 3 * 400  # three cells at 1
    B = A.copy()
    B[0, 1] = 0.0
    dark_b = np.all(viewer.priority_heatmap(B, ["posture", "ee", "elbow"], size=300) < (40, 90, 150), axis=2)
    assert dark_b.sum() < dark.sum()  # one cell fewer


def test_a_priority_change_from_the_viewer_starts_at_the_next_cycle_without_a_step(tmp_path):
    sc = load_scenario("icra2015-static")
    v = viewer.LiveViewer(sc, "analytical", out=tmp_path / "run", duration=4.0, speed=4.0).start()
    try:
        _wait_for(lambda: v.t > 1.0)
        req = v.swap("ee", "posture", 0.5).wait()
        assert req.t_applied is not None and req.t_applied >= 1.0
        # the same entries again while they move: refused, said why, the run goes on
        with pytest.raises(ScheduleError, match="overlaps"):
            v.swap("ee", "posture", 0.5).wait()
        assert any("cancelled" in m for m in v.messages)  # the scenario's scripted changes
        assert v.wait(timeout=30.0)
    finally:
        v.stop()
    log = load_log(tmp_path / "run")
    t, dt = log["t"], 1e-3
    assert t[-1] == pytest.approx(4.0 - dt)
    alpha = log["alpha"].reshape(-1, 3, 3)
    k = int(np.flatnonzero(np.any(alpha != alpha[0], axis=(1, 2)))[0])
    assert t[k] == pytest.approx(req.t_applied + dt)  # the next cycle, not before
    names = sc.stack.names
    i, j = names.index("ee"), names.index("posture")
    assert alpha[0, i, j] == 1.0 and alpha[-1, i, j] == 0.0 and alpha[-1, j, i] == 1.0  # ee now above posture
    step = np.abs(np.diff(log["tau_cmd"], axis=0)).max(axis=1)
    # a swap started 0.5 s in the past jumps by ~10 N m (the first-hour issue); this one is smooth
    assert step[k - 5 : k + 600].max() < 0.1


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.parametrize("remote", [False, True])
def test_the_page_shows_the_robot_and_the_heatmap_in_a_real_browser(tmp_path, remote):
    """On loopback (the default), and served to other machines behind its token (the page
    and its websocket go through the token gate: the scene arrives)."""
    browser = _chromium()
    if browser is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("no Chromium on a CI machine (.ci/run installs Debian's chromium)")
        pytest.skip("no Chromium here: apt-get install chromium to run the browser test")
    sc = load_scenario("icra2015-static")
    where = {"host": "0.0.0.0", "allow_remote": True} if remote else {}
    v = viewer.LiveViewer(sc, "analytical", out=tmp_path / "run", duration=30.0, **where).start()
    token = getattr(v, "token", None)
    url = f"http://127.0.0.1:{v.port}/{token}/" if remote else v.url
    assert (token is not None) is remote  # loopback: no token, the page as before
    shot = tmp_path / "page.png"
    import matplotlib.image as mpimg

    def page_pixels() -> tuple[int, int]:
        img = (mpimg.imread(shot)[:, :, :3] * 255).astype(int)
        h, w, _ = img.shape
        # the 3-D view without the page's corners (a toast with an orange bar at the top
        # left, the axes triad at the bottom left) and without the panel on the right
        scene, panel = img[int(0.16 * h) : int(0.9 * h), int(0.1 * w) : int(0.7 * w)], img[:, int(0.72 * w) :]
        r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
        # the LWR's orange links, by hue, not by saturation: viser fades a new scene in, and
        # a screenshot taken during the fade shows them pale orange (245, 200, 160)
        orange = (r - b > 50) & (r > g + 15)
        pr, pg, pb = panel[..., 0], panel[..., 1], panel[..., 2]
        dark_blue = (pr < 40) & (pg < 90) & (pb > 80) & (pb < 150)  # the heatmap's alpha = 1 cells
        return int(orange.sum()), int(dark_blue.sum())

    try:
        _wait_for(lambda: v.t > 0.5)
        # headless Chromium's virtual time may run out before the page's websocket has
        # delivered the scene (a race with the machine's load: the screenshot then shows the
        # scene fading in, the panel empty): a few more page loads, each a new screenshot
        for budget in (8000, 12000, 16000, 24000, 32000):
            cmd = [browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                   "--window-size=1400,1000", f"--virtual-time-budget={budget}", f"--screenshot={shot}",
                   url]  # fmt: skip
            subprocess.run(cmd, check=True, capture_output=True, timeout=120)
            orange, dark_blue = page_pixels()
            print(f"screenshot with {budget} ms of virtual time: {orange} orange pixels, {dark_blue} heatmap pixels")
            if orange > 3000 and dark_blue > 500:
                break
    finally:
        v.stop()
    # the robot alone is ~5000-6000 such pixels; without it ~300 remain (the red target's sphere)
    assert orange > 3000, f"the robot is not in the 3-D view ({orange} orange pixels)"
    assert dark_blue > 500, f"the priority heatmap is not on the page ({dark_blue} pixels)"


def test_a_recorded_run_is_replayed(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "icra2015-static", "--duration", "0.3", "--out", str(out), "--no-figures"]) == 0
    rv = viewer.ReplayViewer(out).start()
    try:
        assert rv.url.startswith("http://127.0.0.1:")
        rv.show(0.2)
        assert "t = 0.200 s" in rv.panels.status.content
        assert rv.slider.max == pytest.approx(0.299)
    finally:
        rv.stop()


def test_wrong_uses_get_clear_errors(tmp_path, capsys, monkeypatch):
    assert main(["view", "--replay", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["view"]) == 2
    assert "needs a scenario" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", "icra2015-static", "--mujoco-viewer"]) == 2
    assert "needs a display" in capsys.readouterr().err
    monkeypatch.setitem(__import__("sys").modules, "viser", None)  # as if the extra were not installed
    with pytest.raises(viewer.ViewerError, match=r"pip install 'gproj-qp\[viz\]'"):
        viewer.require_viser()


def test_a_host_other_than_loopback_needs_allow_remote(tmp_path, capsys):
    """--host 0.0.0.0 served every interface without a word and without authentication;
    now it is refused, saying why and what to do, unless --allow-remote is given."""
    from gproj_qp.viewer_access import check_host, is_loopback

    sc = load_scenario("icra2015-static")
    for host in ("0.0.0.0", "::", ""):
        with pytest.raises(viewer.ViewerError, match=rf"host '{host}' would serve the viewer to other machines"):
            viewer.LiveViewer(sc, "analytical", out=tmp_path / "run", host=host)
    with pytest.raises(viewer.ViewerError, match="or pass --allow-remote"):
        viewer.ReplayViewer(tmp_path, host="0.0.0.0")
    assert main(["view", "icra2015-static", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert "would serve the viewer to other machines" in err and "--allow-remote" in err
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.0.2", "::1", "localhost"))
    assert not check_host("127.0.0.1", False) and not check_host("localhost", True)  # no token on loopback
    assert check_host("0.0.0.0", True)


def _raw(port: int, path: str, *, upgrade: bool = False) -> bytes:
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        head = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n"
        if upgrade:
            head = (
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: viser-v{__import__('viser').__version__}\r\n"
            )
        s.sendall((head + "\r\n").encode())
        return s.recv(4096).split(b"\r\n")[0]


def test_a_remote_viewer_answers_only_requests_with_its_token(tmp_path, monkeypatch):
    sc = load_scenario("icra2015-static")
    v = viewer.LiveViewer(sc, "analytical", out=tmp_path / "run", duration=30.0, host="0.0.0.0", allow_remote=True)
    v.pause()
    v.start()
    try:
        token, port = v.token, v.port
        assert token and len(token) >= 32 and v.url.endswith(f":{port}/{token}/")
        for path in ("/", "/index.html", f"/{token[:-1]}/", f"/x{token}/", f"/{token}x/", f"/../{token}/"):
            assert _raw(port, path) == b"HTTP/1.1 403 Forbidden", path
            assert _raw(port, path, upgrade=True) == b"HTTP/1.1 403 Forbidden", path  # the websocket too
        assert _raw(port, f"/{token}/") == b"HTTP/1.1 200 OK"
        assert _raw(port, f"/{token}", upgrade=True) == b"HTTP/1.1 101 Switching Protocols"
        assert v.gate.refused == 12
        printed = []

        real_sleep, main = viewer.time.sleep, threading.main_thread()

        def interrupt(seconds):  # Ctrl-C in serve_forever's wait; the viewer's own threads sleep on
            if threading.current_thread() is main:
                raise KeyboardInterrupt
            real_sleep(seconds)

        monkeypatch.setattr(viewer.time, "sleep", interrupt)
        assert viewer.serve_forever(v, print_fn=printed.append) == 0  # stops the viewer
        assert printed[0].startswith(f"viewer on {v.url}") and f"needs its token {token}" in printed[1]
    finally:
        v.stop()
