"""The C++ library as a C++ program uses it: cpp/examples copied out of the repository, built
with CMake against the installed package (``find_package(gproj_qp)``, the prefix from
``python -m gproj_qp.cmake``), run on controllers the Python package exported.

* ``replay``: each exported controller on states recorded from a closed-loop run gives the
  Python API's torques and statuses on those states, bit for bit (the same compiled cycle),
  and allocates nothing after its first cycles (LWR free and at its torque limits, the G1
  through a foot's lift, the Go2's four feet);
* ``test_api``: the C++ API's own checks, no allocation in any mode, limits far and binding;
* ``paper_lwr``: the paper's stack built in C++, driven at 1 kHz by MuJoCo's C API through its
  eq. 7 swap, and the same from the exported file;
* ``load_controller`` on damaged files (truncated, wrong counts, NaN, a huge declared size,
  not a controller): a std::invalid_argument naming the file, the line and what was wrong.

The build needs the ``cpp`` extra (CMake, Eigen's and urdfdom's headers), part of ``test``:
without it these tests fail, they do not skip.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.resources import robots_dir

EXAMPLES = Path(__file__).resolve().parents[1] / "cpp" / "examples"

# (label, scenario, seconds, scenario overrides): the recorded runs replayed in C++
RUNS = (
    ("lwr-swap", "icra2015-fast-swap", 2.0, {}),
    ("lwr-limited", "icra2015-fast-swap", 2.0, {"torque_limit_scale": 0.15}),
    ("lwr-joint-limit", "joint-limit", 2.0, {}),
    ("g1-foot-switch", "g1-foot-switch", 3.0, {}),
    ("go2-stand-lift", "go2-stand-lift", 4.0, {}),
)


def _record(data: Path, label: str, scenario: str, seconds: float, overrides: dict) -> dict[str, int]:
    """States of a closed-loop run (the plant's measurements), then a fresh controller
    exported before its first cycle and run on them through the Python API: the torques
    and statuses the C++ replay must give. Returns the count of each status (and of the
    cycles with a contact released or switching)."""
    sc = g.load_scenario(scenario, **overrides)
    sim = sc.simulation(sc.controller("qp"))
    states: list[tuple[np.ndarray, np.ndarray]] = []
    measure = sim._measure

    def recording() -> tuple[np.ndarray, np.ndarray]:
        q, dq = measure()
        states.append((q.copy(), dq.copy()))
        return q, dq

    sim._measure = recording
    sim.run(seconds, log=False)
    fresh = sc.controller("qp")
    g.export_controller(fresh, data / f"{label}.gpc", name=label)
    dt = sim.control_dt
    s_lines, t_lines, counts = [], [], {}
    for k, (q, dq) in enumerate(states):
        t = k * dt
        res = fresh.compute(q, dq, t)
        s_lines.append(" ".join(repr(float(x)) for x in (t, *q, *dq)))
        t_lines.append(" ".join(repr(float(x)) for x in res.tau) + " | " + res.status)
        counts[res.status] = counts.get(res.status, 0) + 1
        if fresh.stack.contacts and np.any(np.asarray(fresh.stack.contact_activation(t)) < 1.0):
            counts["contact not fully on"] = counts.get("contact not fully on", 0) + 1
    (data / f"{label}.states.txt").write_text("\n".join(s_lines) + "\n")
    (data / f"{label}.torques.txt").write_text("\n".join(t_lines) + "\n")
    return counts


def _run(cmd: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("cpp_program")
    src = root / "src"
    shutil.copytree(EXAMPLES, src)  # a project of its own, outside the repository
    data = root / "data"
    data.mkdir()
    shutil.copy(robots_dir() / "lwr4" / "lwr4.xml", data / "lwr4.xml")
    counts = {label: _record(data, label, scn, sec, ov) for label, scn, sec, ov in RUNS}
    cmake = shutil.which("cmake", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    assert cmake, "CMake is missing: the 'cpp' extra (part of 'test') installs it"
    prefix = _run([sys.executable, "-m", "gproj_qp.cmake"], root).stdout.strip()
    import mujoco

    configure = _run(
        [
            cmake,
            "-S", str(src), "-B", str(root / "build"),
            f"-DCMAKE_PREFIX_PATH={prefix}",
            f"-DMUJOCO_DIR={Path(mujoco.__file__).parent}",
            f"-DGPROJ_EXAMPLE_DATA={data}",
            "-Wno-dev",
        ],
        root,
    )  # fmt: skip
    assert configure.returncode == 0, f"cmake configure failed:\n{configure.stdout}\n{configure.stderr}"
    build = _run([cmake, "--build", str(root / "build"), "-j2"], root)
    assert build.returncode == 0, f"the C++ examples did not build:\n{build.stdout[-4000:]}\n{build.stderr[-4000:]}"
    return {"root": root, "bin": root / "build", "data": data, "counts": counts, "configure": configure.stdout}


def test_found_the_installed_package(built):
    """The program found gproj_qp's CMake package in the installed Python package, and
    Pinocchio's from the same wheels."""
    cache = (built["bin"] / "CMakeCache.txt").read_text()
    found = re.search(r"^gproj_qp_DIR:PATH=(.*)$", cache, re.M)
    assert found, "gproj_qp_DIR is not in the cache"
    assert Path(found.group(1)).is_dir() and "gproj_qp" in found.group(1)
    # in the installed package's folder (the compiled module's: an editable install keeps it
    # apart from the sources), wherever the venv is (inside the checkout, as the README's)
    import importlib.util

    installed = Path(importlib.util.find_spec("gproj_qp._core").origin).resolve().parent
    assert Path(found.group(1)).resolve().is_relative_to(installed), (found.group(1), installed)
    assert not Path(found.group(1)).resolve().is_relative_to(EXAMPLES.parents[1] / "gproj_qp")


@pytest.mark.parametrize("label", [r[0] for r in RUNS])
def test_replay_gives_the_python_torques_without_allocating(built, label):
    d = built["data"]
    out = _run(
        [
            str(built["bin"] / "replay"),
            str(d / f"{label}.gpc"),
            str(d / f"{label}.states.txt"),
            "--expect",
            str(d / f"{label}.torques.txt"),
            "--no-alloc",
        ],
        built["root"],
    )
    assert out.returncode == 0, f"replay {label}:\n{out.stdout}\n{out.stderr}"
    m = re.search(
        r"replay: (\d+) cycles, largest torque difference from the Python API (\S+) N m, (\d+) statuses", out.stdout
    )
    assert m, out.stdout
    n, diff, bad = int(m.group(1)), float(m.group(2)), int(m.group(3))
    assert n == sum(v for k, v in built["counts"][label].items() if k != "contact not fully on") and n >= 1000
    assert diff == 0.0 and bad == 0  # bit for bit (replay's own check allows 1e-9 N m)
    assert "replay: 0 allocations" in out.stdout
    t = re.search(r"replay: cycle median (\S+) us, p99 (\S+) us, max (\S+) us over (\d+) cycles", out.stdout)
    assert t and 0.0 < float(t.group(1)) <= float(t.group(2)) <= float(t.group(3)) and int(t.group(4)) == n, out.stdout


def test_the_runs_reach_what_they_guard(built):
    """The replays cover binding limits and contact changes, not only the free case."""
    counts = built["counts"]
    assert counts["lwr-limited"].get("limited", 0) > 100 and counts["lwr-limited"].get("ok", 0) > 100, counts
    assert counts["lwr-joint-limit"].get("ok", 0) > 1000, counts  # the joint bounds' rows held by the QP
    assert counts["lwr-swap"].get("unconstrained", 0) > 1000, counts
    for label in ("g1-foot-switch", "go2-stand-lift"):
        assert counts[label].get("ok", 0) > 1000 and counts[label].get("contact not fully on", 0) > 100, counts


def test_api_checks_and_no_allocation_in_any_mode(built):
    out = _run([str(built["bin"] / "test_api"), str(built["data"] / "lwr4.xml")], built["root"])
    assert out.returncode == 0, out.stdout + out.stderr
    assert "FAILED" not in out.stdout and "every check holds" in out.stdout
    assert len(re.findall(r"0 allocations, 0 failed", out.stdout)) == 6  # 3 modes x 2 limit scales
    assert len(re.findall(r"failed cycles \(codes -1, -2\) flagged, 0 allocations", out.stdout)) == 6
    assert len(re.findall(r"a non-finite time fails the cycle \(code -1\), the next one runs", out.stdout)) == 6
    assert len(re.findall(r"ok +mode \d: a limited cycle \(code 2\), 0 allocations", out.stdout)) == 2


@pytest.mark.parametrize("from_file", [False, True])
def test_paper_stack_at_1khz_in_mujoco(built, from_file):
    cmd = [str(built["bin"] / "paper_lwr"), str(built["data"] / "lwr4.xml"), "--seconds", "9"]
    if from_file:
        cmd += ["--controller", str(built["data"] / "lwr-swap.gpc")]
    out = _run(cmd, built["root"])
    assert out.returncode == 0, out.stdout + out.stderr
    m = re.search(r"median (\S+) us, p99 (\S+) us, max (\S+) us", out.stdout)
    assert m, out.stdout
    med, p99, mx = map(float, m.groups())
    assert 0.0 < med <= p99 <= mx
    assert re.search(r"9000 cycles", out.stdout), out.stdout


def test_paper_lwr_reports_any_lwr_controller(built):
    """A controller file with other tasks than the paper's: its own tasks' errors, by name."""
    cmd = [str(built["bin"] / "paper_lwr"), str(built["data"] / "lwr4.xml"), "--seconds", "0.5",
           "--controller", str(built["data"] / "lwr-joint-limit.gpc")]  # fmt: skip
    out = _run(cmd, built["root"])
    assert out.returncode == 0, out.stdout + out.stderr
    errors = re.search(r"the tasks' errors \(task units\): (.*); status", out.stdout)
    assert errors and [w for w in errors.group(1).split()[::2]] == ["posture", "ee"], out.stdout


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--seconds"], "missing the value of --seconds"),
        (["--seconds", "abc"], "--seconds takes a duration"),
        (["--seconds", "-1"], "--seconds takes a duration"),
        (["--bogus", "1"], "unknown option --bogus"),
        (["--controller", "FLOATING"], "holds a floating-base controller"),
    ],
)
def test_paper_lwr_refuses_bad_arguments(built, args, says):
    args = [str(built["data"] / "g1-foot-switch.gpc") if a == "FLOATING" else a for a in args]
    out = _run([str(built["bin"] / "paper_lwr"), str(built["data"] / "lwr4.xml"), *args], built["root"], timeout=60)
    assert out.returncode == 2 and says in out.stderr, out.stdout + out.stderr


def test_replay_refuses_states_of_another_robot(built):
    """The G1's states given to the LWR's controller: refused at their first line, not read
    as the LWR's first 15 numbers."""
    d = built["data"]
    out = _run(
        [str(built["bin"] / "replay"), str(d / "lwr-swap.gpc"), str(d / "g1-foot-switch.states.txt")], built["root"]
    )
    assert out.returncode == 2 and "states line 1: expected t, q (7), v (7): 15 numbers" in out.stderr, out.stderr


def test_ctest_runs_the_same(built):
    """The CMake project's own tests (ctest), as a user runs them."""
    ctest = shutil.which("ctest", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    assert ctest
    out = _run([ctest, "--output-on-failure"], built["bin"])
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "100% tests passed" in out.stdout
    assert len(re.findall(r"Test +#\d+: replay_", out.stdout)) == len(RUNS)


def _lines_with(text: str, key: str) -> list[int]:
    return [k for k, line in enumerate(text.split("\n")) if line.startswith(key)]


def _replace_line(text: str, key: str, new) -> str:
    """``text`` with its first line that starts with ``key`` replaced by ``new(line)``."""
    lines = text.split("\n")
    k = _lines_with(text, key)[0]
    lines[k] = new(lines[k])
    return "\n".join(lines)


def _drop_from(text: str, key: str) -> str:
    lines = text.split("\n")
    return "\n".join(lines[: _lines_with(text, key)[0]]) + "\n"


# (label, the damage done to the exported lwr-swap.gpc, what the refusal says)
DAMAGED = (
    ("empty", lambda s: "", "the file is empty"),
    ("not-a-controller", lambda s: "a text file\nthat is not a controller\n", "not a gproj_qp controller file"),
    (
        "newer-version",
        lambda s: s.replace("gproj-controller 1", "gproj-controller 2", 1),
        "this library reads version 1",
    ),
    ("truncated-in-the-model", lambda s: s[:3000], "the model's text is truncated"),
    ("truncated-in-a-line", lambda s: s[: s.index("\ngains 1 ") + 40], "the line ends before its"),
    ("truncated-at-a-line", lambda s: _drop_from(s, "prime"), "no 'end' line: the file is truncated"),
    (
        "huge-model-size",
        lambda s: re.sub(r"^model \d+", "model 1000000000", s, flags=re.M),
        "1000000000 bytes declared",
    ),
    (
        "model-size-off",
        lambda s: re.sub(r"^model (\d+)", lambda m: f"model {int(m.group(1)) - 7}", s, flags=re.M),
        "does not end where its byte count",
    ),
    (
        "count-too-small",
        lambda s: _replace_line(s, "option tau_limit 7 ", lambda x: x.replace(" 7 ", " 6 ", 1)),
        "a count does not match its values",
    ),
    (
        "count-too-large",
        lambda s: _replace_line(s, "option tau_limit 7 ", lambda x: x.replace(" 7 ", " 8 ", 1)),
        "the line ends before its option tau_limit",
    ),
    (
        "nan-gain",
        lambda s: _replace_line(s, "gains 1 ", lambda x: x.replace(" 300.0 ", " nan ", 1)),
        "'nan' is not a decimal number",
    ),
    (
        "nan-option",
        lambda s: _replace_line(s, "option control_dt", lambda x: "option control_dt nan"),
        "'nan' is not a decimal number",
    ),
    (
        "inf-damping",
        lambda s: _replace_line(s, "option damping 7 ", lambda x: x.replace(" 7 ", " 7 inf ", 1).rsplit(" ", 1)[0]),
        "option damping must be finite",
    ),
    (
        "unknown-mode",
        lambda s: _replace_line(s, "option mode", lambda x: "option mode 7"),
        "option mode: expected a whole number in [0, 2]",
    ),
    (
        "huge-constraint",
        lambda s: s.replace("\nbuild\n", "\noption constraint c 0 65536 65536\nbuild\n"),
        "constraint's row count",
    ),
    ("option-after-build", lambda s: s.replace("\nbuild\n", "\nbuild\noption mode 1\n"), "'option' after 'build'"),
    ("frame-out-of-range", lambda s: re.sub(r"^task ee (\d+) \d+", r"task ee \1 999", s, flags=re.M), "task's frame"),
    (
        "q-bounds-crossed",
        lambda s: _replace_line(
            s, "option q_min 7 ", lambda x: x.replace(" 7 ", " 7 5.0 ", 1).replace(" -2.9670597", "", 1)
        ),
        "option q_min must be <= option q_max",
    ),
)


@pytest.mark.parametrize(("label", "damage", "says"), DAMAGED, ids=[d[0] for d in DAMAGED])
def test_load_controller_refuses_a_damaged_file(built, label, damage, says):
    """Each damage is refused where it is, with a message naming the file (and the line),
    what was wrong and what was expected: a std::invalid_argument (replay prints it, exit 2),
    never a crash, an allocation of the declared size or a controller built from it."""
    d = built["data"]
    bad = built["root"] / "damaged" / f"{label}.gpc"
    bad.parent.mkdir(exist_ok=True)
    text = damage((d / "lwr-swap.gpc").read_text())
    assert text != (d / "lwr-swap.gpc").read_text()
    bad.write_text(text)
    out = _run([str(built["bin"] / "replay"), str(bad), str(d / "lwr-swap.states.txt")], built["root"], timeout=60)
    assert out.returncode == 2, f"{label}: exit {out.returncode}\n{out.stdout[-500:]}\n{out.stderr[-2000:]}"
    assert f"replay: controller file '{bad}'" in out.stderr and says in out.stderr, out.stderr
    if label not in ("empty",):
        assert re.search(r"', line \d+", out.stderr), out.stderr


def test_load_controller_refusals_stay_short(built):
    """A directory, and a file of binary garbage or one long line: said in a line, the file's
    words cut to 40 printable characters."""
    d = built["data"]
    garbage = built["root"] / "garbage.gpc"
    garbage.write_bytes(bytes(range(256)) * 400 + b"x" * 100000)
    for path, says in ((built["root"], "is a directory"), (garbage, "not a gproj_qp controller file")):
        out = _run([str(built["bin"] / "replay"), str(path), str(d / "lwr-swap.states.txt")], built["root"], timeout=60)
        assert out.returncode == 2 and says in out.stderr and len(out.stderr) < 400, out.stderr[:1000]
    long_line = built["root"] / "long-line.gpc"
    long_line.write_text((d / "lwr-swap.gpc").read_text().replace("\nbuild\n", "\n" + "x" * 100000 + "\nbuild\n"))
    out = _run([str(built["bin"] / "replay"), str(long_line), str(d / "lwr-swap.states.txt")], built["root"])
    assert out.returncode == 2 and "unknown keyword 'xxxxxxxx" in out.stderr and len(out.stderr) < 400, out.stderr[
        :1000
    ]


def test_load_controller_reads_every_double(built):
    """A subnormal number (as repr writes it) is read, not refused as out of range."""
    d = built["data"]
    text = _replace_line((d / "lwr-swap.gpc").read_text(), "target 2 3 ", lambda x: x.replace(" 0.0 ", " 5e-324 ", 1))
    assert "5e-324" in text
    path = built["root"] / "subnormal.gpc"
    path.write_text(text)
    replay = [str(built["bin"] / "replay"), str(path), str(d / "lwr-swap.states.txt")]
    out = _run([*replay, "--out", str(built["root"] / "t.txt")], built["root"])
    assert out.returncode == 0, out.stderr
