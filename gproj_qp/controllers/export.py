"""A controller written to a file for the C++ library: configured and checked in Python, run
by a C++ program (a real-time thread, a ros2_control plugin) with ``gproj::load_controller``
(``cpp/include/gproj/api.hpp``), the same compiled cycle with the same numbers.

>>> import gproj_qp as g
>>> sc = g.load_scenario("icra2015-static")
>>> ctrl = sc.controller("qp")
>>> path = g.export_controller(ctrl, "/tmp/icra2015-static.gpc")  # doctest: +SKIP

The file holds what the controller's compiled cycle holds: its model (Pinocchio's own
serialisation), its tasks (their types, frames, rows, weights), gains, feed-forwards and
targets (constant, or one of the trajectories the core samples itself: minimum-jerk moves,
waypoints, the lemniscate), the priority schedule and the contacts' schedules, and every
option (limits, formulation, budget) under the core's own field names. A controller whose
cycle does not run compiled (see ``compiled_cycle_reason``), or whose target is a trajectory
of the user's own (sampled in Python at every cycle), cannot be written: the error says so.
The format is line-based text, described in ``cpp/src/api.cpp`` (``load_controller``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["export_controller"]

VERSION = 1


def _num(x: float) -> str:
    x = float(x)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if math.isnan(x):
        raise InputError("export_controller: a NaN cannot be written (the controller holds one)")
    return repr(x)


def _vec(v: Any) -> str:
    a = np.asarray(v, dtype=float).ravel()
    return " ".join([str(a.size), *(_num(x) for x in a)])


def _word(what: str, name: Any) -> str:
    """A name written as one word of the file."""
    name = str(name)
    if not name or any(c.isspace() for c in name):
        raise InputError(
            f"export_controller: {what} {name!r} cannot be written: the file's names are single words "
            "(no spaces), rename it"
        )
    return name


def _ints(v: Any) -> str:
    a = [int(x) for x in v]
    return " ".join([str(len(a)), *(str(x) for x in a)])


class _Timeline:
    """What CoreCycle hands a core's timeline, written as lines."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines

    def set_priority(self, A: np.ndarray) -> None:
        self.lines.append(f"priority {_vec(A)}")

    def add_transition(self, t1: float, t2: float, start: np.ndarray, end: np.ndarray) -> None:
        self.lines.append(f"transition {_num(t1)} {_num(t2)} {_vec(start)} {_vec(end)}")

    def set_path(self, i: int, kind: int, points: Any, times: Any) -> None:
        if kind:
            self.lines.append(f"path {i} {kind} {_vec(points)} {_vec(times)}")

    def set_contact(self, k: int, initial: float, t1: Any, t2: Any, target: Any) -> None:
        self.lines.append(f"contact_schedule {k} {_num(initial)} {_vec(t1)} {_vec(t2)} {_vec(target)}")


class _Core:
    """What CoreCycle hands a core's controller (its setters), written as lines."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines
        self.timeline = _Timeline(lines)

    def set_gains(self, i: int, kp: Any, kd: Any, kpa: Any, kda: Any, ff: Any) -> None:
        d = int(np.asarray(ff).size)
        accel = kpa is not None and kda is not None
        parts = [f"gains {i} {d} {int(accel)}", *(_num(x) for x in np.ravel(kp)), *(_num(x) for x in np.ravel(kd))]
        if accel:
            parts += [*(_num(x) for x in np.ravel(kpa)), *(_num(x) for x in np.ravel(kda))]
        parts += [_num(x) for x in np.ravel(ff)]
        self.lines.append(" ".join(parts))

    def set_weight(self, i: int, w: float) -> None:  # (the task line holds the weight)
        pass

    def set_rotation(self, i: int, R: Any) -> None:
        self.lines.append(" ".join([f"rotation {i}", *(_num(x) for x in np.ravel(R))]))

    def set_target(self, i: int, p: Any, v: Any, a: Any) -> None:
        k = int(np.asarray(p).size)
        vals = [_num(x) for arr in (p, v, a) for x in np.ravel(arr)]
        self.lines.append(" ".join([f"target {i} {k}", *vals]))


def _options(o: Any) -> list[str]:
    """Every field of a core Options object, by name."""
    lines = []
    for name in sorted(n for n in dir(o) if not n.startswith("_")):
        v = getattr(o, name)
        if callable(v):
            continue
        if name == "constraints":
            for c in v:
                E = np.asarray(c.E, dtype=float)
                vals = [_num(x) for x in E.ravel()] + [_num(x) for x in c.lower] + [_num(x) for x in c.upper]
                head = f"option constraint {_word('the constraint', c.name)} {int(c.on)} {E.shape[0]} {E.shape[1]}"
                lines.append(" ".join([head, *vals]))
        elif isinstance(v, bool):
            lines.append(f"option {name} {int(v)}")
        elif isinstance(v, int):
            lines.append(f"option {name} {v}")
        elif isinstance(v, float):
            lines.append(f"option {name} {_num(v)}")
        else:
            lines.append(f"option {name} {_vec(v)}")
    return lines


def export_controller(ctrl: Any, path: str | Path, *, name: str = "") -> Path:
    """Write ``ctrl`` (a controller whose cycle runs compiled) to ``path`` for the C++
    library's ``gproj::load_controller``; returns the path. ``name``: a label kept in the
    file (no spaces)."""
    from . import compiled
    from .base import Controller
    from .compiled import CoreCycle

    if not isinstance(ctrl, Controller):
        raise InputError(
            f"export_controller: expected a controller (such as load_scenario(name).controller('qp')), "
            f"got {type(ctrl).__name__}"
        )
    cyc = getattr(ctrl, "_cycle", None)
    if cyc is None:
        raise InputError(
            f"export_controller: the controller's cycle does not run compiled ({ctrl.compiled_cycle_reason}); "
            "only a compiled cycle can be written for the C++ library"
        )
    if any(c.isspace() for c in name):
        raise InputError(f"export_controller: name must have no spaces, got {name!r}")
    options = cyc.options
    options.budget = float(cyc.c.budget)
    options.skip_solve_when_feasible = bool(cyc.c.skip_solve_when_feasible) if not cyc.floating else True
    lines = [f"gproj-controller {VERSION}"]
    if name:
        lines.append(f"scenario {name}")
    lines.append(f"kind {'floating' if cyc.floating else 'fixed'}")
    for j in ctrl.robot.joint_names:
        lines.append(f"joint {_word('the joint', j)}")
    text = ctrl.robot.model.saveToString()
    lines.append(f"model {len(text.encode())}\n{text}")
    lines += _options(options)
    from .. import core

    mod = core.require()
    for task in cyc.tasks:
        s = compiled._spec(mod, task)
        lines.append(
            f"task {_word('the task', task.name)} {s.type} {s.frame} {_num(s.weight)} {_ints(s.rows)} {_ints(s.q_rows)}"
        )
    for c in cyc.contacts:
        s = compiled._contact_spec(mod, c)
        lines.append(
            f"contact {_word('the contact', c.name)} {s.frame} {s.kind} {_num(s.mu)} {_num(s.f_max)} {_vec(s.points)}"
        )
    lines.append("build")
    # the tasks' gains, targets and paths, and the schedules: what the compiled cycle was
    # handed (CoreCycle's own binding, run on a writer)
    rec = _Core(lines)
    fake = _Binding(cyc, rec)
    for i, task in enumerate(cyc.tasks):
        CoreCycle._bind_task(fake, i, task)  # type: ignore[arg-type]
    moving = [t.name for t, m in zip(cyc.tasks, fake._moving) if m]
    if moving:
        raise InputError(
            f"export_controller: the target of task(s) {moving} is a trajectory of your own, sampled in Python at "
            "every cycle: it cannot be written (the C++ program sets it with set_target at each cycle)"
        )
    CoreCycle._bind_schedules(fake)  # type: ignore[arg-type]
    # the cycle every controller runs once when it is built (at q0, at rest, t = 0, no
    # budget: the solver's first solve and first-use costs), which leaves its warm start
    lines.append(f"prime {_vec(ctrl.robot.q0)}")
    lines.append("end")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return out


class _Binding:
    """The parts of a CoreCycle its binding methods read, over a writer instead of a core."""

    def __init__(self, cyc: Any, rec: _Core) -> None:
        self.c = rec
        self.timeline = rec.timeline
        self.tasks = cyc.tasks
        self.stack = cyc.stack
        self.contacts = cyc.contacts
        self.accel = cyc.accel
        self._has_target = list(cyc._has_target)
        self._has_rotation = list(cyc._has_rotation)
        self._moving = [False] * len(cyc.tasks)
        self._revs = [-1] * len(cyc.tasks)
        self._moving_tasks: list = []
        self._schedules: tuple = ()

    def _schedule_key(self) -> tuple:
        return ()
