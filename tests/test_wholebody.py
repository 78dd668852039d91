"""The whole-body QP on a floating-base humanoid (the Unitree G1 in MuJoCo): it stands
with the weight carried by the contacts, releases and engages a foot through eq. 7
without torque steps (and measurably better than the abrupt switch), and runs the
balance-reach scenario (shift, release, lift, reach, swap, step down, re-engage) without
falling. Every figure is the plant's: MuJoCo's contact forces and the measured state."""

from __future__ import annotations

import json

import numpy as np
import pytest

import gproj_qp as g
from gproj_qp.experiment import run_scenario
from gproj_qp.resources import scenarios_dir


def _run(tmp_path, name, *, duration=None, overrides=None, options=None):
    sc = g.load_scenario(name, **(overrides or {}))
    out = run_scenario(sc, "qp", tmp_path / name, duration=duration, figures=False, controller_options=options or {})
    return json.loads((out.folder / "metrics.json").read_text())


@pytest.mark.parametrize("formulation", ["dynamics", "wrench"])
def test_the_g1_stands_on_its_feet_with_the_weight_on_the_contacts(tmp_path, formulation):
    m = _run(tmp_path, "g1-foot-switch", duration=0.8, options={"formulation": formulation})
    sup = m["support"]
    assert not sup["fell"]
    assert m["fallback_cycles"] <= 2  # a 5 ms budget overrun on a loaded machine is flagged, not fatal
    assert sup["base_height_deviation_m"] < 1e-3  # [m]
    assert sup["max_slip_m"] < 0.5e-3
    lo, hi = sup["double_support_load_ratio"]  # the plant's normal forces / (m g), at rest
    assert 0.99 < lo <= hi < 1.01
    assert sup["min_cone_margin"] > 0.0 and sup["min_cop_margin_m"] > 0.0


def test_a_foot_released_and_engaged_through_eq7_against_the_abrupt_switch(tmp_path, caplog):
    """The same weight shift, foot release, lift, placement and engagement, smooth (0.5 s,
    eq. 7, the default blend of the switch's two ends) and abrupt (one cycle, what the peers
    do), and smooth with the one-QP interpolation: the blend is at least 10 times smoother
    than the abrupt switch, in closed loop at the release and in the switch's own step (the
    command against a twin one cycle behind on the contacts, on the same state) and load
    rate at both; and smoother than the interpolation, which makes most of the switch in its
    first cycles.

    No solver budget: the runs are deterministic, whatever the machine's load (the budget
    has its own tests)."""
    opts = {"solver_budget": None}
    with caplog.at_level("WARNING", logger="gproj_qp.controllers.wholebody"):
        blend = _run(tmp_path / "blend", "g1-foot-switch", options=opts)
    assert not [r for r in caplog.records if "above the floor" in r.getMessage()]  # the foot is put down first
    abrupt = _run(tmp_path / "abrupt", "g1-foot-switch", overrides={"contact_transition": 0.0}, options=opts)
    interp = _run(tmp_path / "interp", "g1-foot-switch", options=dict(opts, contact_switching="interpolate"))
    b, a, i = blend["support"], abrupt["support"], interp["support"]
    for m in (blend, abrupt, interp):
        sup = m["support"]
        assert not sup["fell"] and m["fallback_cycles"] == 0
        assert sup["max_slip_m"] < 0.5e-3
        # every loaded contact inside its cone (measured >= 0.51; the interpolated switch's
        # release leaves it briefly: -0.03, at the right foot's corner impact)
        assert sup["min_cone_margin"] > (-0.1 if m is interp else 0.0)
        for sw in sup["switches"]:
            assert sw["twin_agreement_before"] < 1e-4  # [N m]: the twin is the controller, before the switch
        for ph in m["phases"]:  # the top task (the centre of mass) at its target in every phase
            assert ph["steady_state_error"]["com"] < 5e-3  # [m]
    for sw_b, sw_a, sw_i in zip(b["switches"], a["switches"], i["switches"], strict=True):
        kind = sw_b["kind"]
        assert kind == sw_a["kind"] == sw_i["kind"] and sw_b["duration"] == 0.5 and sw_a["duration"] == 0.0
        # measured (N m): closed loop release 0.07 / 1.62, engagement 0.02 / 0.19 (the abrupt
        # engagement of a foot the centre of mass does not load steps little); own step
        # 0.024 / 1.48 and 0.015 / 0.19; load rate 9.0 / 4280 and 8.9 / 518 N/s;
        # interpolated: own step 0.36 and 0.12, closed loop 9.9 N m at the release
        assert sw_a["switch_torque_step"] > 0.9 * sw_a["max_torque_step"]  # the abrupt step is the switch's own
        assert sw_a["max_torque_step"] > {"release": 10.0, "engage": 5.0}[kind] * sw_b["max_torque_step"], kind
        assert sw_a["switch_torque_step"] > 10.0 * sw_b["switch_torque_step"], (sw_b, sw_a)
        assert sw_a["switch_load_rate"] > 10.0 * sw_b["switch_load_rate"], (sw_b, sw_a)
        assert sw_i["switch_torque_step"] > 3.0 * sw_b["switch_torque_step"], (sw_b, sw_i)
        assert sw_b["max_torque_step"] < 0.2  # [N m] in one 1 ms cycle


@pytest.mark.parametrize("formulation", ["dynamics", "wrench"])
def test_a_blended_switch_whose_solver_never_converges_fails_safely(formulation):
    """In the middle of the release the QP of one end fails: the cycle is flagged with why
    and which end, and repeats the last valid torque; the next cycle with a working solver
    recovers."""
    from gproj_qp.controllers.solvers import QPSolution, QPSolver

    class Never(QPSolver):
        name = "never"

        def solve(self, problem, x0=None, *, deadline=None):
            sol = QPSolution(None, False, "MAX_ITER_REACHED", 0.0, 200, {})
            sol.failure, sol.reason = "not converged", "no convergence (a test solver)"
            return sol

    sc = g.load_scenario("g1-foot-switch")
    ctrl = sc.controller("qp", solver_budget=None, formulation=formulation)
    sim = sc.simulation(ctrl)
    sim.run(2.6, log=False)  # the release runs at 2.5-3.0 s
    q, dq = sc.robot.model_state(sim.data.qpos, sim.data.qvel)
    good = ctrl.compute(q, dq, 2.6)
    assert not good.fallback and 0.0 < good.activation[1] < 1.0
    working = ctrl.solver
    ctrl.solver = Never()
    res = ctrl.compute(q, dq, 2.601)
    assert res.fallback and res.status == "QP not converged"
    assert "no convergence" in res.message and "end s = " in res.message
    np.testing.assert_array_equal(res.tau, good.tau)
    ctrl.solver = working
    assert not ctrl.compute(q, dq, 2.602).fallback


def test_an_engagement_of_a_foot_above_the_floor_warns(tmp_path, caplog):
    """Without the swing task the released foot drifts up (the posture moves the leg), and
    engaging it puts it down on the floor, an impact: the controller says so."""
    text = (scenarios_dir() / "g1_foot_switch.toml").read_text()
    a, b = text.index('[[tasks]]\nname = "swing"'), text.index('[[tasks]]\nname = "posture"')
    text = text[:a] + text[b:]
    for old, new in (
        ('priority = "swing > com > torso > posture"\ninsert = ["swing"]', 'priority = "com > torso > posture"'),
        ('remove = ["swing"]\n', ""),
        ("hold = 3.0 ", "hold = 1.0 "),
    ):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "hover.toml"
    path.write_text(text)
    sc = g.load_scenario(path)
    sim = sc.simulation(sc.controller("qp", solver_budget=None))
    with caplog.at_level("WARNING", logger="gproj_qp.controllers.wholebody"):
        sim.run(4.02, log=False)
    msgs = [r.getMessage() for r in caplog.records if "engaging contact 'right_foot'" in r.getMessage()]
    assert len(msgs) == 1 and "above the floor" in msgs[0], msgs


def test_a_shadow_controller_must_match_the_loop_and_have_contacts():
    sc = g.load_scenario("g1-foot-switch")
    ctrl = sc.controller("qp", solver_budget=None)
    sim = sc.simulation(ctrl)
    for bad in ([(1.0,)], [(2.0, 1.0)], [(0.0, float("nan"))], [("a", 1.0)]):
        with pytest.raises(g.InputError, match="shadow window"):
            sim.shadow(sc.controller("qp", solver_budget=None), bad)
    for lag in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(g.InputError, match="activation_lag"):
            ctrl.activation_lag = lag
    arm = g.load_scenario("icra2015-static")
    with pytest.raises(g.InputError, match="same robot"):
        sim.shadow(arm.controller("analytical"), [(0.0, 1.0)])
    arm_sim = arm.simulation(arm.controller("analytical"))
    with pytest.raises(g.InputError, match="has none"):
        arm_sim.shadow(arm.controller("analytical"), [(0.0, 1.0)])


@pytest.mark.slow
@pytest.mark.parametrize("formulation", ["dynamics", "wrench"])
def test_the_g1_balances_steps_and_reaches_without_falling(tmp_path, formulation):
    # no solver budget: deterministic whatever the machine's load (the budget has its own tests)
    m = _run(tmp_path, "g1-balance-reach", options={"formulation": formulation, "solver_budget": None})
    sup = m["support"]
    assert not sup["fell"]
    assert sup["base_height_deviation_m"] < 0.02  # [m], the bound
    assert sup["max_slip_m"] < 1e-3
    assert sup["min_cone_margin"] > 0.0  # every loaded contact inside its cone
    assert sup["min_cop_margin_m"] > -0.01  # the CoP inside the sole (the force points are 1 cm inside it)
    lo, hi = sup["double_support_load_ratio"]
    assert 0.99 < lo <= hi < 1.01
    assert m["max_torque_ratio"] <= 1.0 + 1e-9 and not m["limit_exceedances"]["torque"]
    assert m["fallback_cycles"] == 0
    tops = {ph["label"]: {n: ph["steady_state_error"][n] for n in ph["top_tasks"]} for ph in m["phases"]}
    # [m] or [rad]; the wrench formulation's PD wrenches have no acceleration feed-forward
    # (measured: the centre of mass 5.4e-3 behind its moving target, the lifted foot 9.3e-3)
    bound = 5e-3 if formulation == "dynamics" else 1.5e-2
    for label, errs in tops.items():
        for name, err in errs.items():
            assert err < bound, (label, name, err)
    reach = next(ph for ph in m["phases"] if ph["label"].startswith("reach"))
    assert reach["steady_state_error"]["hand"] < 0.05  # the hand reaches while the G1 balances on one foot
    # measured: engagement 0.33 N m; release 5.2 N m, the controller's answer to the right
    # foot's re-contact impacts (the plant's normal force 0 -> 12 N in a cycle while the QP
    # commands 1.3 N); an unstable switch stepped it by 136 N m
    for sw in sup["switches"]:
        assert sw["max_torque_step"] < {"release": 10.0, "engage": 2.0}[sw["kind"]], sw


def test_the_whole_body_controller_refuses_what_it_cannot_do():
    sc = g.load_scenario("g1-foot-switch")
    with pytest.raises(g.InputError, match="release_acceleration"):
        sc.controller("qp", release_acceleration=-1.0)
    with pytest.raises(g.GprojError, match="blend"):
        sc.controller("qp", contact_switching="smooth")
    with pytest.raises(g.GprojError, match="kinematic"):
        sc.controller("qp", formulation="wrench", wrench_projector="metric")
    with pytest.raises(g.InputError, match="needs contact_switching='blend'"):
        sc.controller("qp", formulation="wrench", wrench_projector="dynamic", contact_switching="interpolate")
    assert sc.controller("qp", formulation="wrench", contact_switching="interpolate").wrench_projector == "kinematic"
    with pytest.raises(g.GprojError, match="floating"):
        g.make_controller("analytical", sc.robot, sc.stack)
    arm = g.load_robot("lwr4")
    with pytest.raises(g.InputError, match="floating-base"):
        g.WholeBodyController(arm, g.TaskStack([g.PostureTask("posture", arm, gains="auto")], priority="posture"))
    stack = g.TaskStack([g.CoMTask("com", sc.robot, gains="auto")], priority="com")
    with pytest.raises(g.GprojError):
        stack.add_contact(g.Contact("bad", sc.robot, "no_such_frame"))


def test_a_release_with_the_centre_of_mass_outside_the_other_foot_warns(caplog):
    """Releasing a foot while the centre of mass is not over the other one makes the robot
    fall (measured: a fall 1.1 s later while the QP said "solved"); the controller says so."""
    sc = g.load_scenario("g1-foot-switch")
    com = sc.stack.task("com")
    com.target = com.target.position(0.0)  # the centre of mass stays between the feet
    ctrl = sc.controller("qp", solver_budget=None)
    sim = sc.simulation(ctrl)
    with caplog.at_level("WARNING", logger="gproj_qp.controllers.wholebody"):
        sim.run(2.6, log=False)
    assert any("outside the support" in r.getMessage() and "right_foot" in r.getMessage() for r in caplog.records)
    assert np.isfinite(sim.data.qpos).all()


@pytest.mark.parametrize("formulation", ["dynamics", "wrench"])
def test_the_go2_stands_on_four_feet_and_lifts_one(tmp_path, formulation):
    """A second floating-base robot (point contacts, a quadruped): nothing is G1-specific."""
    m = _run(tmp_path, "go2-stand-lift", options={"formulation": formulation, "solver_budget": None})
    sup = m["support"]
    assert not sup["fell"] and m["fallback_cycles"] == 0
    assert sup["base_height_deviation_m"] < 0.01
    # the feet are spheres (22 mm) and their centres the contact points: they roll as the
    # legs turn under the shifted body (measured 6 mm, and back to 0.4 mm at the end)
    assert sup["max_slip_m"] < 0.01
    assert sup["min_cone_margin"] > 0.0 and sup["min_cop_margin_m"] is None  # point contacts: no CoP
    lo, hi = sup["double_support_load_ratio"]
    assert 0.99 < lo <= hi < 1.01
    for sw in sup["switches"]:
        assert sw["max_torque_step"] < 1.0, sw  # measured 0.03 and 0.07 N m
    lifted = next(ph for ph in m["phases"] if ph["label"].startswith("FR released"))
    # [m], the foot held 5 cm up (measured 1e-5 with dynamics, 1.4e-3 with the PD wrenches)
    assert lifted["steady_state_error"]["swing"] < (1e-3 if formulation == "dynamics" else 3e-3)


def test_a_floating_base_run_draws_its_figures_with_the_contact_activations(tmp_path):
    from gproj_qp.experiment import run_data

    sc = g.load_scenario("g1-foot-switch")
    out = run_scenario(sc, "qp", tmp_path / "fig", duration=0.2, figures=True)
    names = {p.name for p in out.files}
    assert {"priorities_errors.png", "torques.png", "joints.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in out.files if p.suffix == ".png")
    from gproj_qp.runlog import load_log

    data = run_data(sc, load_log(out.folder), "qp", sc.controller("qp").tau_limit)
    assert list(data.contact_names) == ["left_foot", "right_foot"] and "contact_s" in data.log


def _solved_at(ctrl, q, v, t):
    """A cycle at a state (the controller primed at q0), its result and the QP's maps."""
    res = ctrl.compute(q, v, t)
    assert res.status == "ok", res.message
    return res


def test_the_wrench_projector_in_the_constrained_metric_keeps_the_priorities_and_the_contacts():
    """The whole-body wrench formulation's default projector: whatever wrench the QP gives a
    task, it does not accelerate the tasks the task yields to (J_h B_l = 0), and the held
    contacts do not move (J_c B_i = 0, J_c a0 = -dJ_c v). Paper eq. 5's joint-space projector
    ('kinematic') has neither property on a floating base with contacts: its lower tasks push
    the higher ones through the robot's inertia."""
    sc = g.load_scenario("g1-foot-switch")
    robot = sc.robot
    rng = np.random.default_rng(3)
    q = robot.q0.copy()
    q[7:] += rng.uniform(-0.1, 0.1, robot.nv - 6)
    v = rng.uniform(-0.3, 0.3, robot.nv)
    maps = {}
    for projector in ("dynamic", "kinematic"):
        ctrl = sc.controller("qp", formulation="wrench", wrench_projector=projector, solver_budget=None)
        assert ctrl.wrench_projector == projector
        t = 2.0  # com > torso > posture, both feet held
        _solved_at(ctrl, q, v, t)
        inputs = ctrl._front_end(q, v, t)
        common = ctrl._state_terms(inputs)
        engaged = [0, 1]
        if projector == "dynamic":
            a0, B = ctrl._dynamic_task_part(inputs, engaged, common[7])
            cterms = inputs.contacts[1]
            Jc = np.vstack([c[0] for c in cterms])
            drift = np.concatenate([c[1] for c in cterms])
            assert np.abs(Jc @ a0 + drift).max() < 1e-9 * max(1.0, np.abs(drift).max())
        else:
            # the accelerations of eq. 5's wrenches with the contacts held (by the consistency
            # wrenches lambda): the contact-constrained inverse inertia N times P_i J_i^T
            Minv = common[2]
            Jc = np.vstack([c[0] for c in inputs.contacts[1]])
            N = Minv - Minv @ Jc.T @ np.linalg.solve(Jc @ Minv @ Jc.T, Jc @ Minv)
            B = [N @ P @ tt.jacobian.T for P, tt in zip(inputs.projectors, inputs.terms)]
        names = [task.name for task in ctrl.stack.tasks]
        J = {n: tt.jacobian for n, tt in zip(names, inputs.terms)}
        Bn = dict(zip(names, B))
        # relative sizes: each pair against the higher task's own response to its own wrench
        maps[projector] = {
            (h, lo): np.abs(J[h] @ Bn[lo]).max() / np.abs(J[lo] @ Bn[lo]).max()
            for h, lo in (("com", "torso"), ("com", "posture"), ("torso", "posture"))
        }
        if projector == "dynamic":  # the feet do not move, without consistency wrenches
            for n in ("com", "torso", "posture"):
                assert np.abs(Jc @ Bn[n]).max() < 1e-9 * np.abs(Jc).max() * np.abs(Bn[n]).max(), n
    for key, value in maps["dynamic"].items():
        assert value < 1e-9, (key, value)  # measured 3e-17 .. 7e-17
    # the joint-space projector: the posture's and the torso's wrenches move the centre of mass
    # and the torso (measured 7.0e-4 .. 8.5e-2 of the higher task's own response)
    for key, value in maps["kinematic"].items():
        assert value > 1e-4, (key, value)


def test_the_wrench_formulation_carries_the_weight_shift_release_and_engagement(tmp_path):
    """g1-foot-switch with the wrench formulation (task wrenches, eq. 5 in the QP): it stands
    through the shift onto the left sole, the release, the lift, the placement and the
    engagement, contacts inside their cones, switches smooth. With paper eq. 5's joint-space
    projector the same run falls at the end of the weight shift (the lower tasks' wrenches
    push the centre of mass and the torso once the left sole's centre of pressure binds)."""
    opts = {"formulation": "wrench", "solver_budget": None}
    m = _run(tmp_path / "dynamic", "g1-foot-switch", options=opts)
    sup = m["support"]
    assert not sup["fell"] and m["fallback_cycles"] == 0
    assert sup["base_height_deviation_m"] < 0.02  # [m], the bound (measured 13 mm)
    assert sup["max_slip_m"] < 1e-3
    assert sup["min_cone_margin"] > 0.0
    assert m["max_torque_ratio"] <= 1.0 + 1e-9
    for sw in sup["switches"]:
        # [N m]: the release's measured 0.003; the engagement's 0.028 to 0.098 across
        # rounding-level changes of the cycle (the unloaded foot chatters on its corner
        # spheres; the mass estimate's 1e-5 is one), 8 to 30x below the abrupt engagement's 0.81
        assert sw["switch_torque_step"] < (0.05 if sw["kind"] == "release" else 0.1), sw
        assert sw["max_torque_step"] < 0.5, sw  # closed loop, measured 0.12 and 0.01
    for ph in m["phases"]:
        for name in ph["top_tasks"]:
            assert ph["steady_state_error"][name] < 1e-2, (ph["label"], name)  # measured <= 6.4e-3
    # (it falls at 3.3 s; at 2.9 s once the mass estimate's rounding moved it)
    kin = _run(tmp_path / "kinematic", "g1-foot-switch", duration=4.0, options=dict(opts, wrench_projector="kinematic"))
    assert kin["support"]["fell"] or kin["fallback_cycles"] > 0
