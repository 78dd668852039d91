"""Fault campaign: every fault found by the review, and the older ones, driven through
closed-loop runs. Each run must keep every cycle bounded (iteration caps, the solver's
wall-clock budget), send a flagged safe torque for each failed cycle with its reason, and
write a complete log and metrics."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import require_core

import gproj_qp as g
from gproj_qp.controllers.qp_controller import LinearConstraint
from gproj_qp.controllers.qp_problem import QPSolution
from gproj_qp.controllers.solvers import ProxQPSolver
from gproj_qp.experiment import run_scenario
from gproj_qp.runlog import load_log
from gproj_qp.scenario import load_scenario
from gproj_qp.simulation import Simulation

#: iterations a failing ProxQP solve may take at most: warm (50 outer) and cold (200 outer)
#: solves, each outer iteration capped at max_iter_in = 20 inner ones
ITERATION_CAP = (50 + 200) * 20


def _check_run(folder: Path, duration: float, dt: float = 1e-3) -> tuple[dict, dict]:
    m = json.loads((folder / "metrics.json").read_text())
    log = load_log(folder)
    assert not m["partial"]
    assert log["t"].size == round(duration / dt)  # every cycle logged
    assert np.all(np.isfinite(log["tau_cmd"]))  # never a NaN to the plant
    assert m["faults"]["fallback_cycles"] == m["fallback_cycles"] == int(np.sum(log["fallback"]))
    for key in ("median", "p99", "max"):
        assert np.isfinite(m["control_time_us"][key])
    assert "budget_overruns" in m
    return m, log


@pytest.mark.parametrize("compiled", [True, False])
def test_limits_that_cannot_hold_the_arm_are_answered_with_the_closest_torque_and_why(tmp_path, compiled):
    """Torque limits x0.1: gravity on j2 needs ~30 N m against 17.6, the arm falls onto its
    limit, and there no torque within the limits can brake it. Every cycle is still solved
    (the joint bounds are soft, above the tasks; the torque limits hard): the QP's torque is
    sent, flagged "limited" with the bounds it missed and gravity named. The bugs were a
    stall (1.4 s cycles, 300 000 iterations) and then, for each of these cycles, the whole
    budget spent and a generic safe torque sent as "budget exceeded"."""
    if compiled:
        require_core()
    sc = load_scenario("icra2015-static", torque_limit_scale=0.1)
    out = run_scenario(sc, "qp", tmp_path, duration=2.0, figures=False, controller_options={"compiled_cycle": compiled})
    m, log = _check_run(tmp_path, 2.0)
    assert m["fallback_cycles"] == 0 and out.metrics["fallback_cycles"] == 0
    limited = m["faults"]["limited"]
    assert m["faults"]["limited_cycles"] == limited["cycles"] > 1000  # gravity beyond j2's limit: all of them
    assert limited["first_t"] == 0.0
    assert "gravity alone needs" in limited["first_message"] and "closest feasible torque" in limited["first_message"]
    # where the arm falls onto j2's limit, no torque within the limits can brake it: its
    # bound is relaxed, and said so (the run log keeps each cycle's status code)
    ctrl = sc.controller("qp", compiled_cycle=compiled)
    q = log["q"][-1].copy()
    j2 = 1
    q[j2] = sc.robot.q_min[j2] + 1e-4
    dq = np.zeros(7)
    dq[j2] = -sc.robot.v_max[j2]
    res = ctrl.compute(q, dq, 1.0)
    assert res.status == "limited" and "ddq[j2] >=" in res.message and "missed by" in res.message
    # the torque sent stays within the limits (the hard rows)
    assert np.all(np.abs(log["tau_cmd"]) <= sc.robot.tau_max * 0.1 + 1e-9)
    # bounded: a generous bound that the stall broke by three orders of magnitude; a pause of
    # the machine itself can hold a cycle for longer (one of 103 ms once, with the machine's
    # two cores oversubscribed): a few such cycles are the OS, not the controller
    slow = np.flatnonzero(log["compute_us"] >= 50_000.0)
    assert slow.size <= 3, (slow, log["compute_us"][slow])
    j2 = m["faults"]["gravity_exceeds_limit"]["j2"]
    assert j2["limit"] == pytest.approx(17.6) and j2["max_needed"] > 25.0


class _GlitchySensor(Simulation):
    """A plant whose joint encoders return NaN for a few cycles (a sensor glitch)."""

    bad_cycles = range(200, 203)

    def _measure(self):
        q, dq = super()._measure()
        k = round(float(self.data.time) / self.control_dt)
        if k in self.bad_cycles:
            q[1] = np.nan
        return q, dq


@pytest.mark.parametrize(("backend", "opts"), [("analytical", {}), ("qp", {}), ("qp", {"formulation": "dynamics"})])
def test_a_sensor_glitch_is_flagged_and_holds_the_last_torque(backend, opts):
    sc = load_scenario("icra2015-static")
    ctrl = sc.controller(backend, **opts)
    sim = _GlitchySensor(ctrl, q0=sc.initial_q)
    res = sim.run(0.5)
    log = res.log
    assert res.fallback_cycles == 3
    assert set(np.flatnonzero(log["fallback"])) == set(_GlitchySensor.bad_cycles)
    assert res.faults["by_status"]["non-finite state"]["cycles"] == 3
    tau = log["tau_cmd"]
    # the three failed cycles repeat the last valid torque: no step at the glitch
    for k in _GlitchySensor.bad_cycles:
        np.testing.assert_array_equal(tau[k], tau[199])
    assert np.abs(np.diff(tau[195:210], axis=0)).max() < 2.0  # N m per cycle, as around it


class _FlakySolver(ProxQPSolver):
    """ProxQP that fails every fifth solve (a solver error, as a user's solver may)."""

    name = "flaky"

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def solve(self, problem, x0=None, *, deadline=None):
        self.calls += 1
        if self.calls % 5 == 0:
            out = QPSolution(None, False, "error", 0.0, 0)
            out.failure, out.reason = "error", "flaky raised an internal error"
            return out
        return super().solve(problem, x0, deadline=deadline)


def test_a_failing_solver_is_flagged_with_its_reason():
    sc = load_scenario("joint-limit")  # the joint bounds bind within a second
    solver = _FlakySolver()
    # every constrained cycle calls the solver (not the previous cycle's active set)
    ctrl = sc.controller("qp", solver=solver, solver_budget=None, warm_active_set=False)
    assert not ctrl.compiled_cycle  # a subclass of the compiled ProxQP: the Python path runs it
    solver.calls = 0  # the set-up's warm-up solve
    sim = sc.simulation(ctrl)
    res = sim.run(2.0)
    assert solver.calls > 50  # the limits bound: the QP was solved
    assert res.fallback_cycles == solver.calls // 5
    entry = res.faults["by_status"]["qp failed (error)"]
    assert "flaky raised an internal error" in entry["first_message"]
    assert np.all(np.isfinite(res.log["tau_cmd"]))
    assert np.all(np.abs(res.log["tau_cmd"]) <= ctrl.tau_limit + 1e-9)  # held torques were valid ones


@pytest.mark.parametrize("compiled", [True, False])
def test_a_constraint_that_cannot_hold_is_relaxed_and_named_in_every_cycle(robot, compiled):
    """A user constraint that contradicts the torque limits (tau_1 >= twice its limit): the
    torque limits are hard, the constraint soft (its slack above the tasks), so every cycle
    is solved, sends the torque closest to it (j1 at its limit) and says which constraint it
    missed by how much; the run summary names the conflicting pair. (It failed every cycle,
    and took up to 35 ms a cycle, before.)"""
    if compiled:
        require_core()
    sc = load_scenario("icra2015-static")
    impossible = LinearConstraint.make("impossible", "tau", np.eye(1, 7), 2 * robot.tau_max[0], np.inf, 7)
    ctrl = sc.controller("qp", constraints=[impossible], solver_budget=None, compiled_cycle=compiled)
    assert ctrl.compiled_cycle is compiled
    res = sc.simulation(ctrl).run(0.05)
    assert res.fallback_cycles == 0
    entry = res.faults["limited"]
    assert res.faults["limited_cycles"] == entry["cycles"] == 50
    assert "impossible[0] >= 352 N m missed by 176" in entry["first_message"]
    assert "impossible[0] >= 352 N m" in entry["conflict"]
    one = ctrl.compute(robot.q0, np.zeros(7), 0.5)
    assert one.status == "limited" and not one.fallback and one.tau[0] == pytest.approx(robot.tau_max[0])


@pytest.mark.parametrize("compiled", [True, False])
def test_the_solver_budget_stops_a_solve_and_the_cycle_says_so(compiled):
    """A budget far below what the binding cycles need: the solve it stops is flagged, with
    the budget named. (Without the warm active-set step, whose few passes of linear algebra
    run before the solver and may find the optimum without it.)"""
    if compiled:
        require_core()
    sc = load_scenario("icra2015-tight-limits")
    ctrl = sc.controller(
        "qp", solver_budget=1e-7, compiled_cycle=compiled, skip_solve_when_feasible=False, warm_active_set=False
    )
    q, dq = sc.robot.q0 + 0.4, np.full(7, 0.3)
    res = ctrl.compute(q, dq, 12.0)
    assert res.fallback and res.status == "qp failed (budget exceeded)"
    assert "time budget (0.1 us)" in res.message
    generous = sc.controller("qp", solver_budget=None, compiled_cycle=compiled, skip_solve_when_feasible=False)
    assert not generous.compute(q, dq, 12.0).fallback


def test_a_time_that_is_not_finite_is_refused(robot):
    sc = load_scenario("icra2015-static")
    for backend in ("analytical", "qp"):
        ctrl = sc.controller(backend)
        with pytest.raises(g.NonFiniteError, match="t must be a finite time"):
            ctrl.compute(robot.q0, np.zeros(7), float("nan"))
        with pytest.raises(g.NonFiniteError, match="t must be a finite time"):
            ctrl.compute(robot.q0, np.zeros(7), np.inf)
        with pytest.raises(g.InputError, match="t must be a time in seconds"):
            ctrl.compute(robot.q0, np.zeros(7), "soon")


def test_a_huge_state_does_not_warn_and_never_sends_nan(robot):
    """q @ q overflowed (a RuntimeWarning, an error under the test settings): the state is
    now checked with isfinite; a finite but absurd state still gives a finite torque or a
    flagged fallback."""
    sc = load_scenario("icra2015-static")
    for backend, opts in (("analytical", {}), ("qp", {"compiled_cycle": False}), ("qp", {})):
        ctrl = sc.controller(backend, **opts)
        res = ctrl.compute(np.full(7, 1e200), np.full(7, 1e200), 0.0)
        assert np.all(np.isfinite(res.tau))


# --------------------------------------------------------------------------- the core's files
def _installed_copy(tmp_path: Path) -> Path:
    """A copy of the installed package in a folder of its own (to damage its files)."""
    src = Path(g.__file__).parent
    core_file = Path(require_core().__file__)
    dst = tmp_path / "site" / "gproj_qp"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
    for f in core_file.parent.glob("_core*"):  # an editable install keeps the core elsewhere
        shutil.copy2(f, dst / f.name)
    data = core_file.parent / "_data"
    if data.is_dir() and not (dst / "_data").exists():
        shutil.copytree(data, dst / "_data")
    for name in ("robots", "tasks"):
        if not (dst / "_data").exists() and (src.parent / name).is_dir():
            shutil.copytree(src.parent / name, dst.parent / name)
    return dst


def _status_in(site: Path) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        # an editable install's import hook would map gproj_qp back to the source tree
        "sys.meta_path = [f for f in sys.meta_path if 'ScikitBuild' not in type(f).__name__]\n"
        "from gproj_qp import core\n"
        "assert core.__file__.startswith(sys.argv[1]), core.__file__\n"
        "print(core.status()); print(core.available())\n"
    )
    env = dict(os.environ, PYTHONPATH=str(site))
    return subprocess.run(
        [sys.executable, "-c", code, str(site)], capture_output=True, text=True, env=env, timeout=120, cwd=site
    )


def test_a_truncated_core_is_refused_not_a_crash(tmp_path):
    pkg = _installed_copy(tmp_path)
    so = next(pkg.glob("_core*.so"))
    so.write_bytes(so.read_bytes()[:4096])
    out = _status_in(pkg.parent)
    assert out.returncode == 0, out.stderr
    status, available = out.stdout.strip().splitlines()
    assert available == "False" and "not the library that was built" in status


def test_a_core_without_its_entry_point_is_refused(tmp_path):
    pkg = _installed_copy(tmp_path)
    so = next(pkg.glob("_core*.so"))
    other = next((Path(np.__file__).parent / "_core").glob("_multiarray_umath*.so"))  # a library, not ours
    shutil.copy2(other, so)
    out = _status_in(pkg.parent)
    assert out.returncode == 0, out.stderr
    status, available = out.stdout.strip().splitlines()
    assert available == "False" and "not the library that was built" in status
    # even with a record that matches it (a planted pair), it is refused at import, cleanly
    import hashlib

    record = json.loads((pkg / "_core_build.json").read_text())
    record.update(size=so.stat().st_size, sha256=hashlib.sha256(so.read_bytes()).hexdigest())
    (pkg / "_core_build.json").write_text(json.dumps(record))
    status, available = _status_in(pkg.parent).stdout.strip().splitlines()
    assert available == "False" and "cannot be imported" in status


def test_a_damaged_build_record_is_refused(tmp_path):
    pkg = _installed_copy(tmp_path)
    (pkg / "_core_build.json").write_text("{not json")
    out = _status_in(pkg.parent)
    status, available = out.stdout.strip().splitlines()
    assert available == "False" and "unreadable" in status
    (pkg / "_core_build.json").unlink()
    status, available = _status_in(pkg.parent).stdout.strip().splitlines()
    assert available == "False" and "not installed" in status


def test_a_library_planted_in_the_cache_folders_is_never_loaded(tmp_path):
    """The old run-time build loaded any file at a predictable cache path: there is no
    run-time build or cache now, and a planted library's constructor never runs."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the planted library")
    marker = tmp_path / "planted-ran"
    src = tmp_path / "planted.c"
    src.write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void planted(void) {\n"
        f'  FILE *f = fopen("{marker}", "w");\n'
        "  if (f) fclose(f);\n"
        "}\n"
    )
    cache = tmp_path / "cache"
    for folder in (cache / "gproj_qp", tmp_path / "gp"):
        folder.mkdir(parents=True)
        for name in ("libgproj_qp_0000000000000000.so", "libgproj_qp.so"):
            subprocess.run([cc, "-shared", "-fPIC", str(src), "-o", str(folder / name)], check=True)
    code = (
        "import numpy as np, gproj_qp as g\n"
        "sc = g.load_scenario('icra2015-static')\n"
        "for be in ('analytical', 'qp'):\n"
        "    sc.controller(be).compute(sc.robot.q0, np.zeros(7), 0.0)\n"
        "g.StackProjector([3, 3], 7).compute(np.ones((6, 7)), np.zeros((2, 2)))\n"
    )
    env = dict(os.environ, XDG_CACHE_HOME=str(cache), GPROJ_QP_CACHE=str(tmp_path / "gp"), HOME=str(tmp_path))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert not marker.exists()
    assert sorted(p.name for p in (cache / "gproj_qp").iterdir()) == sorted(
        ["libgproj_qp_0000000000000000.so", "libgproj_qp.so"]
    )  # nothing written there either


class _CountingQP:
    """A ProxQP object whose solve() calls are counted (everything else forwarded)."""

    def __init__(self, qp):
        self._qp = qp
        self.calls = 0

    def solve(self):
        self.calls += 1
        return self._qp.solve()

    def __getattr__(self, name):
        return getattr(self._qp, name)


def test_a_budgeted_solve_runs_in_as_few_proxqp_calls_as_the_budget_allows():
    """Each call into ProxQP restarts its inner tolerance schedule: a warm solve cut into
    calls of one outer iteration each (to check the budget between them) took 91 outer
    iterations on a G1 wrench QP where one call took 3 to 6. Once the time per outer
    iteration is measured, a solve with time to spare is one call, and converges in the
    iterations of a solve without a budget; a budget it cannot meet still stops it."""
    import time

    from gproj_qp.controllers.qp_problem import QPProblem
    from gproj_qp.controllers.solvers import ProxQPSolver

    rng = np.random.default_rng(0)
    n, ni = 40, 60
    A = rng.normal(size=(n, n))
    H = A @ A.T + 1e-2 * np.eye(n)
    C = rng.normal(size=(ni, n))
    first = QPProblem(H, np.ones(n), C, np.full(ni, -1.0), np.full(ni, 1.0))
    moved = QPProblem(H, 10.0 * rng.normal(size=n), C, np.full(ni, -1.0), np.full(ni, 1.0))
    runs = {}
    for label, budget in (("none", None), ("budget", 10.0)):
        s = ProxQPSolver()
        s.solve(first, deadline=None if budget is None else time.perf_counter() + budget)
        assert budget is None or (s.outer_time is not None and s.outer_time > 0.0)
        s._qp = _CountingQP(s._qp)
        sol = s.solve(moved, deadline=None if budget is None else time.perf_counter() + budget)
        assert sol.found
        runs[label] = (sol.iterations, s._qp.calls, sol.x)
    assert runs["budget"][1] == 1 and runs["none"][1] == 1  # one call each (the warm solve converged)
    assert runs["budget"][0] == runs["none"][0]  # the same iterations, the same solution
    assert np.allclose(runs["budget"][2], runs["none"][2], rtol=0.0, atol=1e-7)  # eps 1e-9; first solves differ
    # a deadline already passed: the solve stops after its min_outer iterations, flagged
    s = ProxQPSolver()
    s.solve(first)
    sol = s.solve(moved, deadline=time.perf_counter() - 1.0)
    assert not sol.found and sol.failure == "budget exceeded"


def test_a_feasible_whole_body_qp_is_not_declared_infeasible():
    """A G1 whole-body QP (an engagement's end, g1-foot-switch at t = 6.28 s; 65 variables,
    6 equalities, 112 inequalities; forces of hundreds of N) that DAQP solves: ProxQP with
    its default infeasibility tolerance (1e-4) declared it primal infeasible after 8
    iterations, cold; the solver's 1e-8 solves it."""
    from gproj_qp.controllers import solvers as S
    from gproj_qp.controllers.qp_problem import QPProblem

    d = np.load(Path(__file__).parent / "data" / "g1_wholebody_qp_feasible.npz")
    p = QPProblem(d["H"], d["g"], d["C"], d["l"], d["u"], A=d["A"], b=d["b"])
    sol = S.ProxQPSolver().solve(p)
    assert sol.found, sol.reason
    assert np.all(p.C @ sol.x >= p.l - 1e-6) and np.all(p.C @ sol.x <= p.u + 1e-6)
    assert np.abs(p.A @ sol.x - p.b).max() < 1e-6
    daqp = S.make_solver("daqp").solve(p)
    assert daqp.found and np.abs(daqp.x - sol.x).max() < 1e-4 * max(1.0, np.abs(sol.x).max())
    old = S.INFEASIBILITY_EPS
    try:
        S.INFEASIBILITY_EPS = 1e-4  # ProxQP's default: the false certificate
        assert S.ProxQPSolver().solve(p).failure == "infeasible"
    finally:
        S.INFEASIBILITY_EPS = old


# --------------------------------------------------------------------------- implausible states
_BACKENDS = [("analytical", True), ("analytical", False), ("qp", True), ("qp", False)]


@pytest.mark.parametrize(("backend", "compiled"), _BACKENDS)
def test_an_implausible_state_is_a_fault_on_every_backend(robot, backend, compiled):
    """A finite state no robot can be in (q = 1e300 gave status 'ok' and 5e300 N m; a joint
    3 pi past its stop, 150 times its speed limit): the safe torque, flagged, the joint and
    the range expected named; the state is never taken as the last valid one."""
    if compiled:
        require_core()
    sc = load_scenario("icra2015-static")
    opts = {"solver_budget": None} if backend == "qp" else {}  # the same work whatever the machine's load
    ctrl = sc.controller(backend, compiled_cycle=compiled, **opts)
    assert ctrl.compiled_cycle is compiled
    q0, v0 = robot.q0.copy(), np.zeros(7)
    good = ctrl.compute(q0, v0, 0.0)
    assert not good.fallback
    res = ctrl.compute(np.full(7, 1e300), v0, 0.001)
    assert res.status == "implausible state" and res.fallback
    assert "joint 'j1' is at 1e+300 rad" in res.message and "expected within [-9.25, 9.25] rad" in res.message
    np.testing.assert_array_equal(res.tau, good.tau)  # the last valid torque held, not 5e300 N m
    q = q0.copy()
    q[1] = robot.q_max[1] + 3 * np.pi
    res = ctrl.compute(q, v0, 0.002)
    assert res.status == "implausible state" and res.message.startswith(
        "joint 'j2' is at 11.5192 rad, 9.425 rad beyond"
    )
    v = v0.copy()
    v[6] = -150 * robot.v_max[6]
    res = ctrl.compute(q0, v, 0.003)
    assert res.status == "implausible state"
    assert "joint 'j7' moves at -481.711 rad/s, 150 times its velocity limit 3.211 rad/s" in res.message
    assert "expected |dq| <= 321.1 rad/s" in res.message
    q[1] = robot.q_max[1] + 2 * np.pi - 1e-3  # beyond its stop, but not implausibly far
    v[6] = -99 * robot.v_max[6]
    for qq, vv in ((q, v0), (q0, v), (robot.q_min - 6.0, v0)):
        assert ctrl.compute(qq, vv, 0.004).status != "implausible state"
    after = ctrl.compute(q0, v0, 0.005)  # the safe torque was computed at a valid q, not at 1e300
    assert not after.fallback and np.all(np.abs(after.tau) < 1e3)
    strict = sc.controller(backend, compiled_cycle=compiled, on_fault="raise")
    with pytest.raises(g.ControlFault, match=r"failed \(implausible state\): joint 'j1' is at 1e\+300 rad"):
        strict.compute(np.full(7, 1e300), v0, 0.0)


@pytest.fixture(scope="module")
def g1_scenario():
    return load_scenario("g1-foot-switch")


@pytest.mark.parametrize("compiled", [True, False])
def test_a_floating_base_quaternion_that_is_not_unit_is_a_fault(g1_scenario, compiled):
    if compiled:
        require_core()
    sc = g1_scenario
    ctrl = sc.controller("qp", compiled_cycle=compiled, solver_budget=None)
    assert ctrl.compiled_cycle is compiled
    q0, v0 = sc.robot.q0.copy(), np.zeros(sc.robot.nv)
    assert ctrl.compute(q0, v0, 0.0).status != "implausible state"
    for quat, norm in (([0.0, 0.0, 0.0, 0.0], "0"), ([0.0, 0.0, 0.0, 1.5], "1.5"), ([0.002, 0.0, 0.0, 1.002], "1.002")):
        q = q0.copy()
        q[3:7] = quat
        res = ctrl.compute(q, v0, 0.001)
        assert res.status == "implausible state" and res.fallback and np.all(np.isfinite(res.tau))
        assert f"quaternion q[3:7] (x y z w) = {quat} has norm {norm}: expected a unit quaternion" in res.message
    q = q0.copy()
    q[3:7] = [0.0, 0.0, 0.0, 1.0005]  # within the tolerance: left to the controller
    assert ctrl.compute(q, v0, 0.002).status != "implausible state"
    q = q0.copy()
    q[0] = 3e5
    assert "base's position q[0] = 300000 m" in ctrl.compute(q, v0, 0.003).message
    q = q0.copy()
    q[7] = 1e300  # a joint, after the base's 7 coordinates
    res = ctrl.compute(q, v0, 0.004)
    assert res.status == "implausible state" and f"joint {sc.robot.joint_names[0]!r} is at 1e+300 rad" in res.message


_NOT_STATES = {
    "None": None,
    "a string": "abc",
    "a short list": [0.0] * 3,
    "a 2-D array": "2d",
    "complex": "complex",
    "an object array": "object",
    "strings of numbers": "strings",
    "booleans": "bool",
}


def _bad(kind, x):
    return (
        {
            "2d": x.reshape(-1, 1),
            "complex": x + 1e-3j,
            "object": x.astype(object),
            "strings": [str(v) for v in x],
            "bool": np.ones(x.size, dtype=bool),
        }.get(kind, kind)
        if isinstance(kind, str)
        else kind
    )


@pytest.mark.parametrize("which", ["lwr4", "g1"])
@pytest.mark.parametrize("compiled", [True, False])
def test_compute_refuses_what_is_not_a_real_state_vector(robot, g1_scenario, which, compiled):
    """None raised nanobind's own TypeError on the compiled path; a complex q lost its
    imaginary part without a word, strings of numbers were parsed: each is now the package's
    InputError (ShapeError for a shape) saying what was expected, for q and dq alike."""
    if compiled:
        require_core()
    sc = g1_scenario if which == "g1" else load_scenario("icra2015-static")
    opts = {"solver_budget": None} if which == "g1" else {}  # the same work whatever the machine's load
    ctrl = sc.controller("qp" if which == "g1" else "analytical", compiled_cycle=compiled, **opts)
    assert ctrl.compiled_cycle is compiled
    q0, v0 = sc.robot.q0.copy(), np.zeros(sc.robot.nv)
    for name, kind in _NOT_STATES.items():
        for arg in ("q", "dq"):
            x = q0 if arg == "q" else v0
            bad = _bad(kind, x)
            args = (bad, v0) if arg == "q" else (q0, bad)
            with pytest.raises(g.InputError) as err:
                ctrl.compute(*args, 0.0)
            text = str(err.value)
            n = x.size
            if name in ("a short list", "a 2-D array"):
                assert isinstance(err.value, g.ShapeError) and "must have shape" in text, (name, arg, text)
            else:
                assert f"{arg} must be a real 1-D array of {n} floats" in text, (name, arg, text)
    assert ctrl.cycles == 0  # nothing refused was counted as a cycle
    assert not ctrl.compute(list(q0), list(v0), 0.0).fallback  # sequences of numbers are fine
    if which == "lwr4":
        assert not ctrl.compute(np.zeros(7, dtype=np.int64), np.zeros(7, dtype=np.int32), 0.001).fallback
