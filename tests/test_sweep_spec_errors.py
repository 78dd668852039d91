"""A sweep spec's mistakes are named by the spec's entry, never by the shipped scenario file
the user did not write."""

from __future__ import annotations

import re

import pytest

import gproj_qp as g
from gproj_qp.sweep import sweep_from_dict


def _spec(path: str, value, *, backend: str = "qp", options=None) -> dict:
    sweep = {"name": "typo", "scenario": "icra2015-static", "backend": backend}
    if options is not None:
        sweep["options"] = options
    return {
        "sweep": sweep,
        "parameters": [
            {"path": "plant.mass_scale", "values": [1.0]},
            {"path": path, "values": [value]},
        ],
    }


@pytest.mark.parametrize(
    ("path", "value", "entry", "why"),
    [
        ("plant.mass_scal", 1.0, "parameters[1].path", r"'plant.mass_scal' is not in scenario 'icra2015-static': "
         r"\[plant\] unknown key\(s\) \['mass_scal'\]"),
        ("tasks.ee.kpp", 1.0, "parameters[1].path", r"unknown key\(s\) \['kpp'\]"),
        ("scenario.torque_limit_scal", 1.0, "parameters[1].path", r"unknown key\(s\) \['torque_limit_scal'\]"),
        ("tasks.eee.kp", 1.0, "parameters[1].path", r"the scenario has no task 'eee'; it has \['posture'"),
        ("phases.9.hold", 1.0, "parameters[1].path", r"the scenario has 5 phases"),
        ("qp.formulatio", "wrench", "parameters[1].path", r"the QP backend has no option 'formulatio'"),
        ("plant.payload_mass", -1.0, "parameters[1].values", r"plant.payload_mass = -1.0 \(the first run's value\) "
         r"is refused by scenario 'icra2015-static'"),
    ],
)  # fmt: skip
def test_a_parameter_typo_names_the_parameters_entry_not_the_shipped_file(path, value, entry, why):
    with pytest.raises(g.SweepError, match=re.escape(f"[{entry}] ") + ".*" + why) as err:
        sweep_from_dict(_spec(path, value))
    assert "icra2015_static.toml" not in str(err.value)  # the shipped file the user did not write


def test_controller_options_and_qp_parameters_are_checked_against_the_backend():
    with pytest.raises(g.SweepError, match=r"\[sweep.options\] option\(s\) \['solver_budget'\] do not apply to the "
                       r"'analytical' backend"):  # fmt: skip
        sweep_from_dict(_spec("plant.payload_mass", 0.1, backend="analytical", options={"solver_budget": 1e-3}))
    with pytest.raises(g.SweepError, match=r"\[parameters\[1\].path\] 'qp.formulation' sets a QP option, and the "
                       r"sweep's backend is 'analytical'"):  # fmt: skip
        sweep_from_dict(_spec("qp.formulation", "wrench", backend="analytical"))
    assert sweep_from_dict(_spec("qp.formulation", "dynamics")).count() == 1
