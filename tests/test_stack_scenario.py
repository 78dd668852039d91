"""The task stack and the declarative scenarios of tasks/."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gproj_qp as g
from gproj_qp.scenario import available_scenarios, load_scenario, scenario_from_dict


def three_tasks(robot):
    return [
        g.PostureTask("posture", robot, kp=5.0, kd=0.01),
        g.PositionTask("ee", robot, "ee", [0.6762, 0.047, 0.3781], kp=300.0, kd=80.0),
        g.PositionTask("elbow", robot, "elbow", [0.0866, 0.0, 0.701], kp=300.0, kd=80.0),
    ]


def test_stack_with_a_priority_swap(robot):
    stack = g.TaskStack(three_tasks(robot), priority="posture > ee > elbow")
    stack.transition_to("ee > elbow > posture", start=5.0, duration=3.0)
    stack.swap("ee", "elbow", start=20.0, duration=3.0)
    assert stack.priority_at(0.0).relation("posture", "ee") == "posture > ee"
    assert stack.priority_at(10.0).relation("ee", "posture") == "ee > posture"
    assert stack.priority_at(30.0).relation("elbow", "ee") == "elbow > ee"
    A = stack.alpha_at(21.5)
    i, j = stack.index("ee"), stack.index("elbow")
    assert A[i, j] == pytest.approx(0.5) and A[j, i] == pytest.approx(0.5)
    assert [p.label for p in stack.phases(40.0)] == ["posture > ee > elbow", "ee > elbow > posture", "swap ee, elbow"]


def test_remove_and_insert(robot):
    stack = g.TaskStack(three_tasks(robot), priority="elbow > ee > posture")
    stack.remove("elbow", start=1.0, duration=2.0)
    A = stack.priority_at(4.0)
    assert A.is_removed("elbow")
    assert A["ee", "elbow"] == 0.0 and A["posture", "elbow"] == 0.0
    stack.insert("elbow", start=5.0, duration=2.0, above=["ee", "posture"])
    assert stack.priority_at(8.0) == g.PriorityMatrix.from_order("elbow > ee > posture", names=stack.names)
    # the existence entry ramps continuously
    ramp = [stack.alpha_at(t)[2, 2] for t in np.linspace(0.5, 8.0, 31)]
    assert max(abs(np.diff(ramp))) < 0.2


def test_transition_to_with_remove_and_insert(robot):
    stack = g.TaskStack(three_tasks(robot), priority="elbow > ee > posture")
    stack.transition_to("ee > posture", 1.0, 1.0, remove=["elbow"])
    with pytest.raises(g.PriorityError, match="already removed"):
        stack.transition_to("ee > posture", 3.0, 1.0, remove=["elbow"])
    with pytest.raises(g.PriorityError, match="list it in insert"):
        stack.transition_to("elbow > ee > posture", 3.0, 1.0)
    with pytest.raises(g.PriorityError, match="it is active"):
        stack.transition_to("elbow > ee > posture", 3.0, 1.0, insert=["ee"])
    stack.transition_to("elbow > ee > posture", 3.0, 1.0, insert=["elbow"])
    assert not stack.priority_at(5.0).is_removed("elbow")


def test_inactive_task_starts_removed(robot):
    stack = g.TaskStack()
    for t in three_tasks(robot)[:2]:
        stack.add(t)
    stack.add(three_tasks(robot)[2], active=False)
    stack.set_priority("ee > posture")
    assert stack.priority_at(0.0).is_removed("elbow")


def test_stack_errors(robot):
    tasks = three_tasks(robot)
    with pytest.raises(g.DuplicateNameError, match="already has a task or contact named 'ee'"):
        g.TaskStack([tasks[1], tasks[1]])
    stack = g.TaskStack(tasks, priority="ee > elbow > posture")
    with pytest.raises(g.UnknownTaskError, match="unknown task 'wrist'"):
        stack.swap("ee", "wrist", 1.0, 1.0)
    stack.swap("ee", "elbow", 1.0, 1.0)
    with pytest.raises(g.PriorityError, match="after transitions are scheduled"):
        stack.add(g.PostureTask("p2", robot, kp=1.0, kd=0.1))
    with pytest.raises(g.ScheduleError, match="time cannot go back"):
        stack.swap("ee", "elbow", 0.5, 1.0)
    with pytest.raises(g.RangeError, match=r"duration \[s\] must be > 0"):
        stack.swap("ee", "elbow", 3.0, 0.0)
    with pytest.raises(g.InputError, match="a stack holds Task objects"):
        stack.add("ee")


def test_shipped_scenarios_are_found():
    shipped = available_scenarios()
    assert {"icra2015-static", "icra2015-lemniscate"} <= set(shipped)
    with pytest.raises(g.UnknownScenarioError, match=r"unknown scenario 'paper'.*'icra2015-static'"):
        load_scenario("paper")


def test_paper_scenario_follows_spec_section_4(robot):
    sc = load_scenario("icra2015-static")
    assert sc.stack.names == ("posture", "ee", "elbow")
    ee, elbow = sc.stack["ee"], sc.stack["elbow"]
    assert ee.kp.value == 300.0 and ee.kd.value == 80.0
    assert sc.stack["posture"].kp.value == 5.0 and sc.stack["posture"].kd.value == 0.01
    np.testing.assert_allclose(sc.stack["posture"].target.value, robot.q0)  # the initial posture
    s = robot.state(sc.initial_q)
    Ft, Et = ee.target.value, elbow.target.value
    assert np.linalg.norm(Ft - s.frame_position(robot.frame_id("ee"))) == pytest.approx(0.10, abs=5e-4)
    assert np.linalg.norm(Et - s.frame_position(robot.frame_id("elbow"))) == pytest.approx(0.19, abs=5e-4)
    # the elbow target lies on the elbow's 0.4 m sphere about the shoulder: reachable
    assert np.linalg.norm(Et - [0.0, 0.0, 0.3105]) == pytest.approx(0.4, abs=1e-3)
    # conflict: the flange is at most 0.39 + 0.078 m from the elbow, so with either task
    # on its target the other stays at least 0.2 m from its own
    assert np.linalg.norm(Ft - Et) - (0.39 + 0.078) > 0.2
    labels = [p.label for p in sc.phases]
    assert labels == [
        "posture > ee > elbow",
        "ee > elbow > posture",
        "elbow > ee > posture",
        "ee > posture (elbow removed)",
        "elbow > ee > posture (elbow inserted)",
    ]
    tops = [sc.stack.priority_at(p.t_end - 0.1) for p in sc.phases]
    assert tops[3].is_removed("elbow")
    assert tops[4] == g.PriorityMatrix.from_order("elbow > ee > posture", names=sc.stack.names)
    assert all(p.t_end - p.t2 >= 5.0 for p in sc.phases)  # holds long enough to settle
    lem = load_scenario("icra2015-lemniscate")
    assert isinstance(lem.stack["ee"].target, g.Lemniscate)
    assert lem.stack["ee"].target.period == pytest.approx(2 * np.pi)


BASE = {
    "scenario": {"name": "t", "robot": "lwr4"},
    "tasks": [
        {"name": "posture", "type": "posture", "kp": 5.0, "kd": 0.1},
        {"name": "ee", "type": "position", "frame": "ee", "target": [0.6, 0.0, 0.4], "kp": 300.0, "kd": 80.0},
    ],
    "phases": [{"priority": "ee > posture", "hold": 1.0}, {"priority": "posture > ee", "transition": 1.0, "hold": 1.0}],
}


def _with(path, value):
    import copy

    d = copy.deepcopy(BASE)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("scenario", "name"), _DELETE, r"\[scenario\] missing key 'name'"),
        (("scenario", "robot"), "ur10", r"\[scenario.robot\] unknown robot 'ur10'"),
        (("scenario", "duration"), "long", r"\[scenario.duration\] must be a number, got 'long'"),
        (("scenario", "colour"), "red", r"unknown key\(s\) \['colour'\]"),
        (("tasks", 1, "kp"), -3.0, r"\[tasks\[1\] \(ee\)\] task 'ee': kp must be > 0"),
        (("tasks", 1, "kd"), _DELETE, r"\[tasks\[1\] \(ee\)\] missing key 'kd'"),
        (("tasks", 1, "frame"), "hand", r"unknown frame 'hand'"),
        (("tasks", 1, "type"), "force", r"unknown task type 'force'"),
        (("tasks", 1, "target"), [0.6, 0.0], r"\[tasks\[1\] \(ee\).target\] must hold 3 numbers"),
        (("tasks", 1, "name"), "posture", r"already has a task or contact named 'posture'"),
        (("phases", 1, "start"), 0.5, r"time cannot go back"),
        (("phases", 1, "priority"), "posture > wrist", r"unknown task 'wrist'"),
        (("phases", 1, "transition"), _DELETE, r"\[phases\[1\] \(posture > ee\)\] missing key 'transition'"),
        (("phases", 1, "remove"), ["wrist"], r"unknown task 'wrist'"),
        (("phases", 0, "transition"), 1.0, r"the first phase sets the initial priority"),
        (("phases",), [], r"missing \[\[phases\]\]"),
    ],
)
def test_scenario_errors_name_the_file_the_entry_and_the_fault(tmp_path, path, value, message):
    data = _with(path, value)
    with pytest.raises(g.ScenarioError, match=message) as err:
        scenario_from_dict(data, path=tmp_path / "bad.toml")
    assert str(err.value).startswith(str(tmp_path / "bad.toml"))


def test_removing_a_task_that_is_not_there(tmp_path):
    d = _with(("phases", 1, "remove"), ["ee"])
    d["phases"][1]["priority"] = "posture"
    d["phases"].append({"priority": "posture", "remove": ["ee"], "transition": 1.0, "hold": 1.0})
    with pytest.raises(
        g.ScenarioError, match=r"\[phases\[2\] \(posture\)\] cannot remove task 'ee': it is already removed"
    ):
        scenario_from_dict(d, path=tmp_path / "x.toml")


def test_invalid_toml_is_reported(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[scenario\nname = 1")
    with pytest.raises(g.ScenarioError, match=r"broken\.toml: not valid TOML"):
        load_scenario(p)


def test_scenario_file_round_trip(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(
        """
[scenario]
name = "mine"
[[tasks]]
name = "posture"
type = "posture"
kp = 5.0
kd = 0.1
[[tasks]]
name = "ee"
type = "position"
frame = "ee"
kp = 300.0
kd = 80.0
target = { type = "minimum_jerk", goal = [0.6, 0.1, 0.4], t0 = 0.5, duration = 2.0 }
[[tasks]]
name = "tool"
type = "orientation"
frame = "ee"
kp = 20.0
kd = 2.0
active = false
[[phases]]
priority = "ee > posture"
hold = 3.0
[[phases]]
priority = "tool > ee > posture"
insert = ["tool"]
transition = 1.0
hold = 2.0
soft = { "posture,tool" = 0.5 }
"""
    )
    sc = load_scenario(p, duration=4.5)
    assert sc.duration == 4.5
    assert sc.stack.priority_at(0.0).is_removed("tool")
    A = sc.stack.priority_at(6.0)
    assert A["posture", "tool"] == 0.5 and A["ee", "tool"] == 1.0
    assert isinstance(sc.stack["ee"].target, g.MinimumJerk)


keys = st.sampled_from(["scenario", "tasks", "phases", "plant", "qp", "extra"])
values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(keys, values, max_size=5))
def test_fuzzed_scenarios_load_or_raise_a_scenario_error(doc):
    with contextlib.suppress(g.ScenarioError):
        scenario_from_dict(doc)


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(["scenario", "tasks", "phases"]),
    st.integers(0, 2),
    st.sampled_from(
        ["name", "type", "kp", "kd", "frame", "target", "priority", "hold", "transition", "remove", "start"]
    ),
    values,
)
def test_fuzzed_entries_of_a_valid_scenario(table, index, key, value):
    import copy

    d = copy.deepcopy(BASE)
    node = d[table]
    if isinstance(node, list):
        node = node[min(index, len(node) - 1)]
    node[key] = value
    with contextlib.suppress(g.ScenarioError):
        scenario_from_dict(d)


_ESCAPING_NAMES = ["../escape", "/tmp/absolute", "a/b", "a\\b", "..", ".hidden", "-flag", "", "x" * 101]


@pytest.mark.parametrize("name", _ESCAPING_NAMES)
def test_a_scenario_name_that_would_leave_runs_is_refused_at_load(tmp_path, name):
    p = tmp_path / "s.toml"
    p.write_text(f'[scenario]\nbase = "icra2015-static"\nname = {json.dumps(name)}\n')
    with pytest.raises(g.ScenarioError, match=r"\[scenario.name\]") as err:
        load_scenario(p)
    if name:  # an empty name fails as a missing string, before the folder rule
        assert repr(name) in str(err.value) and "no path separator, no absolute path" in str(err.value)


def test_a_run_folder_is_never_made_outside_runs_from_a_name(tmp_path, monkeypatch):
    from gproj_qp.experiment import run_scenario

    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    sc = load_scenario("icra2015-static")
    for name in ("../escape", str(tmp_path / "absolute")):
        sc.name = name  # a Scenario built or changed in code, not read from a file
        with pytest.raises(g.InputError, match=r"cannot name a folder in runs/: use 1-100 characters"):
            run_scenario(sc, "analytical", duration=0.002, figures=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"] and not (tmp_path / "work" / "runs").exists()
    out = run_scenario(sc, "analytical", tmp_path / "work" / "mine", duration=0.002, figures=False)  # explicit
    assert out.folder == tmp_path / "work" / "mine" and (out.folder / "metrics.json").is_file()


def test_a_task_name_makes_a_figure_file_inside_the_run_folder():
    from gproj_qp.validation import safe_file_stem

    assert safe_file_stem("../../etc/x") == "_._.._etc_x"  # no separator, no leading '.'
    assert safe_file_stem("..") == "_." and safe_file_stem("ee") == "ee" and safe_file_stem("") == "_"
