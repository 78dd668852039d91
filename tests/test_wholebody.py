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


def test_a_foot_released_and_engaged_through_eq7_against_the_abrupt_switch(tmp_path):
    """The same weight shift, foot release and engagement, smooth (0.5 s, eq. 7) and abrupt
    (one cycle, what the peers do): smooth, the torque never steps by more than a fraction
    of a newton metre and the feet stay where they are; abrupt, the engagement steps the
    torque by several N m and the foot slides on the floor. The switch's own step (against
    a twin one cycle behind on the contacts, on the same state) is at least 10 times smaller
    smooth than abrupt, at the release and at the engagement; its commanded load rate 10
    times at the engagement, 5 times at the release.

    No solver budget: the runs are deterministic, whatever the machine's load (the budget
    has its own tests)."""
    smooth = _run(tmp_path / "smooth", "g1-foot-switch", options={"solver_budget": None})
    abrupt = _run(
        tmp_path / "abrupt", "g1-foot-switch", overrides={"contact_transition": 0.0}, options={"solver_budget": None}
    )
    s, a = smooth["support"], abrupt["support"]
    assert not s["fell"] and not a["fell"]
    for sw_s, sw_a in zip(s["switches"], a["switches"], strict=True):
        assert sw_s["kind"] == sw_a["kind"] and sw_s["duration"] == 0.5 and sw_a["duration"] == 0.0
        assert sw_s["max_torque_step"] < 2.0  # [N m] in one 1 ms cycle
        # measured: release 0.17 against 1.47 N m, engagement 1.17 against 3.43 N m (the
        # smooth engagement's is the plant's answer to the foot touching the floor)
        ratio = {"release": 5.0, "engage": 2.0}[sw_s["kind"]]
        assert sw_a["max_torque_step"] > ratio * sw_s["max_torque_step"], (sw_s, sw_a)
        # the switching law's own step: measured release 0.134 against 1.48 N m (11x),
        # engagement 0.125 against 3.43 N m (27x)
        for sw in (sw_s, sw_a):
            assert sw["twin_agreement_before"] < 1e-4  # [N m]: the twin is the controller, before the switch
        assert sw_a["switch_torque_step"] > 0.9 * sw_a["max_torque_step"]  # the abrupt step is the switch's own
        assert sw_a["switch_torque_step"] > 10.0 * sw_s["switch_torque_step"], (sw_s, sw_a)
        # the commanded normal load's rate: measured 21x at the engagement, 7.3x at the release
        # (its first cycles: the command's sensitivity to s is concentrated near s = 1)
        load_ratio = {"release": 5.0, "engage": 10.0}[sw_s["kind"]]
        assert sw_a["switch_load_rate"] > load_ratio * sw_s["switch_load_rate"], (sw_s, sw_a)
    assert s["max_slip_m"] < 0.5e-3 < 10e-3 < a["max_slip_m"]
    assert s["min_cone_margin"] > 0.0 and a["min_cone_margin"] < 0.0  # the abrupt run leaves the cone
    assert smooth["fallback_cycles"] <= 5
    # the top task (the centre of mass) at its target in every phase
    for ph in smooth["phases"]:
        assert ph["steady_state_error"]["com"] < 3e-3  # [m]


def test_a_shadow_controller_must_match_the_loop_and_have_contacts():
    sc = g.load_scenario("g1-foot-switch")
    sim = sc.simulation(sc.controller("qp", solver_budget=None))
    arm = g.load_scenario("icra2015-static")
    with pytest.raises(g.InputError, match="same robot"):
        sim.shadow(arm.controller("analytical"), [(0.0, 1.0)])
    arm_sim = arm.simulation(arm.controller("analytical"))
    with pytest.raises(g.InputError, match="has none"):
        arm_sim.shadow(arm.controller("analytical"), [(0.0, 1.0)])


@pytest.mark.slow
def test_the_g1_balances_steps_and_reaches_without_falling(tmp_path):
    m = _run(tmp_path, "g1-balance-reach")
    sup = m["support"]
    assert not sup["fell"]
    assert sup["base_height_deviation_m"] < 0.02  # [m], the bound
    assert sup["max_slip_m"] < 1e-3
    assert sup["min_cone_margin"] > 0.0  # every loaded contact inside its cone
    assert sup["min_cop_margin_m"] > -0.01  # the CoP inside the sole (the force points are 1 cm inside it)
    lo, hi = sup["double_support_load_ratio"]
    assert 0.99 < lo <= hi < 1.01
    assert m["max_torque_ratio"] <= 1.0 + 1e-9 and not m["limit_exceedances"]["torque"]
    assert m["fallback_cycles"] <= 10
    tops = {ph["label"]: {n: ph["steady_state_error"][n] for n in ph["top_tasks"]} for ph in m["phases"]}
    for label, errs in tops.items():
        for name, err in errs.items():
            assert err < 5e-3, (label, name, err)  # [m] or [rad]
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


def test_the_go2_stands_on_four_feet_and_lifts_one(tmp_path):
    """A second floating-base robot (point contacts, a quadruped): nothing is G1-specific."""
    m = _run(tmp_path, "go2-stand-lift")
    sup = m["support"]
    assert not sup["fell"] and m["fallback_cycles"] <= 3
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
    assert lifted["steady_state_error"]["swing"] < 1e-3  # [m], the foot held 5 cm up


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
