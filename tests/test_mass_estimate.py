"""The plant's mass 20 % off the model's, both ways (gproj_qp.controllers.mass_estimate):
the G1 shifts its weight, releases a foot, lifts it, puts it down and engages it (its arms
and waist, which hold no contact, measure the plant's mass); the Go2 stands and lifts a foot
(its feet's force sensors measure it). Without the estimate the G1 fell both ways and the
Go2 stood 5 cm low. Closed-loop runs of the compiled cycle; the compiled and the reference
estimators agree along the same recorded states."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_core

import gproj_qp as g
from gproj_qp.errors import InputError
from gproj_qp.simulation import PlantMismatch


def _run(name: str, scale: float, **opts):
    sc = g.load_scenario(name)
    ctrl = sc.controller("qp", solver_budget=None, **opts)
    res = sc.simulation(ctrl, mismatch=PlantMismatch(mass_scale=scale)).run(sc.duration)
    return ctrl, res, sc


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.2, 0.8])
def test_the_g1_switches_a_foot_with_its_mass_twenty_percent_off(scale):
    require_core()
    ctrl, res, _ = _run("g1-foot-switch", scale)
    assert ctrl.compiled_cycle and ctrl.mass_estimate.mode == "joints"
    z = res.log["q"][:, 2]
    assert res.fallback_cycles == 0
    assert z.min() > 0.76 and np.ptp(z[500:]) < 0.01  # [m]: standing, no sag (the fall went to 0.07 m)
    assert ctrl.mass_scale == pytest.approx(scale, rel=1e-3)
    com = np.abs(res.log["err"][500:, :3]).max(axis=0)  # the centre of mass task, after the first 0.5 s
    assert np.all(com < 0.01), com  # [m] (measured <= 5.6 mm; 13 cm when it fell)


@pytest.mark.slow
def test_without_the_estimate_the_heavier_g1_falls():
    """What the estimate guards: the same run with it off falls (base height below 0.5 m)."""
    require_core()
    _, res, _ = _run("g1-foot-switch", 1.2, mass_estimate="off")
    assert res.log["q"][:, 2].min() < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.2, 0.8])
def test_the_go2_stands_and_lifts_a_foot_with_its_mass_twenty_percent_off(scale):
    require_core()
    ctrl, res, _ = _run("go2-stand-lift", scale)
    assert ctrl.mass_estimate.mode == "loads"  # the scenario's: the Go2's feet sense their loads
    assert res.fallback_cycles == 0
    assert ctrl.mass_scale == pytest.approx(scale, rel=1e-3)
    z_err = np.abs(res.log["err"][1000:, 2]).max()  # the centre of mass's height, after the first second
    assert z_err < 0.01, z_err  # [m] (without the estimate: 5 cm)
    off = _run("go2-stand-lift", scale, mass_estimate="off")[1]
    assert np.abs(off.log["err"][1000:, 2]).max() > 0.03  # what it guards


def test_compiled_and_reference_estimates_agree_along_the_same_states():
    """Both estimators read the same consecutive recorded states and send the same torques
    (each its own): their estimates agree to rounding; a gap in time leaves the estimate as
    it was (the torques between are unknown)."""
    require_core()
    sc = g.load_scenario("g1-foot-switch")
    driver = sc.controller("qp", solver_budget=None)
    log = sc.simulation(driver, mismatch=PlantMismatch(mass_scale=1.2)).run(0.3).log
    fast = sc.controller("qp", solver_budget=None)
    ref = sc.controller("qp", solver_budget=None, compiled_cycle=False)
    assert fast.compiled_cycle and not ref.compiled_cycle
    for q, dq, t in zip(log["q"], log["dq"], log["t"], strict=True):
        a, b = fast.compute(q, dq, float(t)), ref.compute(q, dq, float(t))
        assert not a.fallback and not b.fallback
        assert fast.mass_scale == pytest.approx(ref.mass_scale, rel=1e-9, abs=1e-12)
    assert fast.mass_scale > 1.1  # it moved: the states are the heavier plant's
    before = (fast.mass_scale, ref.mass_scale)
    q, dq, t = log["q"][-1], log["dq"][-1], float(log["t"][-1]) + 0.5
    fast.compute(q, dq, t)
    ref.compute(q, dq, t)
    assert (fast.mass_scale, ref.mass_scale) == before


def test_the_mass_scale_is_set_only_when_not_estimated():
    require_core()
    sc = g.load_scenario("g1-foot-switch")
    est = sc.controller("qp")
    with pytest.raises(InputError, match="mass_estimate='off'"):
        est.mass_scale = 1.1
    twin = sc.controller("qp", mass_estimate="off")
    twin.mass_scale = 1.1
    assert twin.mass_scale == 1.1 and twin._cycle.c.mass_scale == 1.1
    with pytest.raises(InputError):
        twin.mass_scale = 3.0
    with pytest.raises(g.UnknownNameError):
        sc.controller("qp", mass_estimate="guess")
