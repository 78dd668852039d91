"""The task stack: tasks plus their priority matrix as a function of time.

>>> import gproj_qp as g
>>> robot = g.load_robot("lwr4")
>>> stack = g.TaskStack([
...     g.PostureTask("posture", robot, kp=5.0, kd=0.01),
...     g.PositionTask("ee", robot, "ee", [0.55, 0.05, 0.40], kp=300.0, kd=80.0),
... ], priority="posture > ee")
>>> _ = stack.swap("posture", "ee", start=1.0, duration=2.0)   # ee on top from t = 3 s
>>> stack.priority_at(5.0).relation("ee", "posture")
'ee > posture'

All tasks are added before any transition is scheduled; a task that should appear later
is added with ``active=False`` and inserted with :meth:`TaskStack.insert`.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from .contacts import Contact, ContactSchedule
from .errors import DuplicateNameError, InputError, PriorityError, ScheduleError, UnknownTaskError
from .priority import PriorityMatrix, parse_chains
from .tasks.base import Task, TaskTerms
from .transitions import Phase, PrioritySchedule
from .validation import as_float

if TYPE_CHECKING:
    from .state import RobotState

__all__ = ["TaskStack"]


class TaskStack:
    """Named tasks and a :class:`~gproj_qp.transitions.PrioritySchedule` over them.

    Args:
        tasks: the tasks, in stack order (their order in the Jacobian ``J``).
        priority: the initial priority: a string of chains (``"a > b > c"``), a
            :class:`PriorityMatrix`, or None (every task free and active).
        label: name of the initial phase (default: the priority string).
    """

    def __init__(
        self,
        tasks: Iterable[Task] = (),
        priority: str | PriorityMatrix | None = None,
        *,
        label: str | None = None,
    ) -> None:
        self._tasks: dict[str, Task] = {}
        self._inactive: set[str] = set()
        self._schedule: PrioritySchedule | None = None
        self._initial_spec: str | PriorityMatrix | None = None
        self._initial_label = label
        self._clock: float | None = None  # time [s] of the last computed control cycle
        self._contacts: dict[str, Contact] = {}
        self._contact_schedules: dict[str, ContactSchedule] = {}
        for t in tasks:
            self.add(t)
        if priority is not None:
            self.set_priority(priority, label=label)

    # ----------------------------------------------------------------- tasks
    def add(self, task: Task, *, active: bool = True) -> Task:
        """Add a task (before any transition). Inactive tasks start removed (``alpha_ii = 1``)."""
        if not isinstance(task, Task):
            raise InputError(f"a stack holds Task objects, got {task!r}")
        if task.name in self._tasks or task.name in self._contacts:
            raise DuplicateNameError(
                f"the stack already has a task or contact named {task.name!r}; names must be unique"
            )
        if self._schedule is not None and self._schedule.transitions:
            raise PriorityError(
                f"cannot add task {task.name!r} after transitions are scheduled; add every task "
                "first (use active=False for one that appears later, then insert() it)"
            )
        self._tasks[task.name] = task
        if not active:
            self._inactive.add(task.name)
        if self._schedule is not None:
            # extend the initial matrix: the new task is free (and removed if inactive)
            old = self._schedule.initial
            names = self.names
            A = np.zeros((len(names), len(names)))
            A[: old.nt, : old.nt] = old.values
            if not active:
                A[-1, -1] = 1.0
            self._schedule = PrioritySchedule(PriorityMatrix(names, A), label=self._schedule.initial_label)
        return task

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._tasks)

    @property
    def tasks(self) -> tuple[Task, ...]:
        return tuple(self._tasks.values())

    def __len__(self) -> int:
        return len(self._tasks)

    def __iter__(self):
        return iter(self._tasks.values())

    def __getitem__(self, name: str) -> Task:
        return self.task(name)

    def task(self, name: str) -> Task:
        try:
            return self._tasks[name]
        except KeyError:
            raise UnknownTaskError(name, self.names) from None

    def index(self, name: str) -> int:
        self.task(name)
        return self.names.index(name)

    @property
    def inactive_names(self) -> tuple[str, ...]:
        """Tasks added with ``active=False`` (removed at the start)."""
        return tuple(n for n in self.names if n in self._inactive)

    @property
    def block_sizes(self) -> tuple[int, ...]:
        return tuple(t.dim for t in self._tasks.values())

    @property
    def dim(self) -> int:
        return sum(self.block_sizes)

    # ----------------------------------------------------------------- priorities
    def build_matrix(
        self,
        spec: str | Sequence[Sequence[str]] | PriorityMatrix | None,
        *,
        removed: Iterable[str] = (),
        soft: Mapping[tuple[str, str], float] | None = None,
        base: PriorityMatrix | None = None,
        complete: bool = True,
    ) -> PriorityMatrix:
        """A priority matrix over this stack's tasks from chains, soft entries and removals.

        With ``complete`` (default), every task must be mentioned: placed in a chain,
        related by a soft entry, or removed. A task named alone (``"ee > posture, elbow"``)
        is placed free of the others; a task left out is an error, so that a typo or a
        forgotten task never silently becomes free.
        """
        if isinstance(spec, PriorityMatrix):
            if sorted(spec.names) != sorted(self.names):
                raise PriorityError(f"the matrix's tasks {list(spec.names)} differ from the stack's {list(self.names)}")
            return spec.reordered(self.names)
        removed = list(removed)
        if complete and spec is not None:
            chains = parse_chains(spec) if isinstance(spec, str) else [list(c) for c in spec]
            for n in [n for c in chains for n in c]:
                self.task(n)  # an unknown name first: the error lists the valid ones
            mentioned = {n for c in chains for n in c} | set(removed)
            for i, j in soft or {}:
                mentioned |= {i, j}
            missing = [n for n in self.names if n not in mentioned]
            if missing:
                text = spec if isinstance(spec, str) else " , ".join(" > ".join(c) for c in chains)
                raise PriorityError(
                    f"the priority {text!r} does not mention task(s) {missing}: place every task in a chain, "
                    f"or name it alone to keep it free of the others (e.g. {text + ', ' + missing[0]!r})"
                )
        return PriorityMatrix.from_spec(self.names, spec, removed=removed, soft=soft, base=base)

    def set_priority(self, priority: str | PriorityMatrix, *, label: str | None = None) -> PriorityMatrix:
        """Set the initial priority (before any transition)."""
        if self._schedule is not None and self._schedule.transitions:
            raise PriorityError("the initial priority cannot change once transitions are scheduled")
        if not self._tasks:
            raise PriorityError("add tasks before setting their priority")
        inactive = [n for n in self.names if n in self._inactive]
        if isinstance(priority, PriorityMatrix):
            A = self.build_matrix(priority)
        else:
            A = self.build_matrix(priority, removed=inactive)
        default_label = priority if isinstance(priority, str) else A.describe()
        schedule = PrioritySchedule(A, label=label or default_label)
        self._vet(schedule, label or default_label)
        self._schedule = schedule
        return A

    def _vet(self, schedule: PrioritySchedule, what: str) -> None:
        """Have every controller using this stack check the schedule a priority change would
        make before it is made (:func:`gproj_qp.gains.vet_schedule_change`: a GainError
        leaves the schedule as it was). Nothing to do before a controller is built."""
        if self.__dict__.get("_watchers"):
            from .gains import vet_schedule_change

            vet_schedule_change(self, schedule, what)

    def _add_transition(self, target: PriorityMatrix, t1: float, t2: float, label: str) -> None:
        """``schedule.add``, checked first on a copy of the schedule by the controllers using the stack."""
        if self.__dict__.get("_watchers"):
            sch = self.schedule
            trial = copy.copy(sch)
            trial.transitions, trial._masks, trial._deltas = list(sch.transitions), list(sch._masks), list(sch._deltas)
            trial._starts, trial._ends_max, trial._hold_cache = list(sch._starts), list(sch._ends_max), {}
            trial.add(target, t1, t2, label=label)  # the schedule's own errors first
            self._vet(trial, label)
        self.schedule.add(target, t1, t2, label=label)

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        state.pop("_watchers", None)  # weak references to the controllers: not copied or pickled
        return state

    @property
    def schedule(self) -> PrioritySchedule:
        """The priority as a function of time (all tasks free if no priority was set)."""
        if self._schedule is None:
            if not self._tasks:
                raise PriorityError("the stack has no task")
            removed = [n for n in self.names if n in self._inactive]
            self._schedule = PrioritySchedule(
                PriorityMatrix.from_spec(self.names, None, removed=removed), label="all free"
            )
        return self._schedule

    @property
    def final_priority(self) -> PriorityMatrix:
        """The matrix once every scheduled transition has ended (where new transitions start)."""
        return self.schedule.final

    # ----------------------------------------------------------------- clock
    def note_cycle(self, t: float) -> None:
        """Record that a controller computed a cycle at ``t`` [s] (called by controllers)."""
        if self._clock is None or t > self._clock:
            self._clock = t

    @property
    def clock(self) -> float | None:
        """Time [s] of the last control cycle computed with this stack (None before any)."""
        return self._clock

    def rewind(self) -> None:
        """Forget the clock (a new run from t = 0 with the same stack; called by
        :meth:`~gproj_qp.Simulation.reset`)."""
        self._clock = None

    def _check_window(self, start: float | str, duration: float) -> tuple[float, float]:
        """``(t1, t2)`` of a transition. ``start="now"`` is the last computed cycle (the
        transition's first effect is at the next one); a numeric start before the last
        computed cycle is refused: the matrix would jump to the middle of the profile."""
        if isinstance(start, str):
            if start != "now":
                raise ScheduleError(f"start must be a time [s] or 'now', got {start!r}")
            t1 = self._clock if self._clock is not None else 0.0
        else:
            t1 = as_float(start, "start [s]", low=0.0)
            if self._clock is not None and t1 < self._clock - 1e-12:
                raise ScheduleError(
                    f"a transition cannot start in the past: start = {t1:g} s, but the last control cycle "
                    f"was computed at t = {self._clock:g} s (a past start would make the priority matrix, "
                    "and the torque, jump); use start='now' or a time >= the last cycle"
                )
        T = as_float(duration, "duration [s]", low=0.0, low_open=True)
        return t1, t1 + T

    def transition_to(
        self,
        priority: str | Sequence[Sequence[str]] | PriorityMatrix,
        start: float | str,
        duration: float,
        *,
        remove: Iterable[str] = (),
        insert: Iterable[str] = (),
        soft: Mapping[tuple[str, str], float] | None = None,
        label: str | None = None,
    ) -> PriorityMatrix:
        """Move every entry that differs to a new priority over ``[start, start + duration]`` [s] (eq. 7).

        Args:
            priority: chains over the tasks that stay or become active.
            remove: tasks removed by this transition (their ``alpha_ii -> 1``).
            insert: removed tasks made active again (they must be placed in ``priority``).
            soft: soft entries ``{(i, j): alpha_ij}`` on top of the chains.

        Every task must end up either placed in a chain, related by a soft entry, or
        removed; a task that is removed and not re-inserted stays removed.
        """
        t1, t2 = self._check_window(start, duration)
        cur = self.final_priority
        remove, insert = list(remove), list(insert)
        for n in remove + insert:
            self.task(n)
        for n in remove:
            if cur.is_removed(n):
                raise PriorityError(f"cannot remove task {n!r}: it is already removed")
        for n in insert:
            if not cur.is_removed(n):
                raise PriorityError(f"cannot insert task {n!r}: it is active (only a removed task can be inserted)")
        if isinstance(priority, PriorityMatrix):
            target = self.build_matrix(priority)
        else:
            still_removed = [n for n in self.names if cur.is_removed(n) and n not in insert]
            placed: set[str] = set()
            chain_list = parse_chains(priority) if isinstance(priority, str) else [list(c) for c in priority]
            for c in chain_list:
                placed.update(c)
            for n in insert:
                if n not in placed:
                    raise PriorityError(f"task {n!r} is inserted but not placed in the priority {priority!r}")
            for n in still_removed:
                if n in placed:
                    raise PriorityError(
                        f"task {n!r} is removed; list it in insert=[...] to place it in the priority again"
                    )
            target = self.build_matrix(
                chain_list, removed=sorted(set(remove) | set(still_removed), key=self.names.index), soft=soft, base=cur
            )
        text = priority if isinstance(priority, str) else target.describe()
        if remove:
            text += f" ({', '.join(remove)} removed)"
        if insert:
            text += f" ({', '.join(insert)} inserted)"
        self._add_transition(target, t1, t2, label or text)
        return target

    def swap(self, a: str, b: str, start: float | str, duration: float, *, label: str | None = None) -> PriorityMatrix:
        """Exchange the priorities of two tasks (``alpha_ab <-> alpha_ba``), eq. 7."""
        t1, t2 = self._check_window(start, duration)
        target = self.final_priority.swapped(a, b)
        self._add_transition(target, t1, t2, label or f"swap {a}, {b}")
        return target

    def set_soft(
        self,
        i: str,
        j: str,
        value: float,
        start: float | str,
        duration: float,
        *,
        complementary: bool = True,
        label: str | None = None,
    ) -> PriorityMatrix:
        """Move ``alpha[i, j]`` (and ``alpha[j, i] = 1 - value`` if complementary) to ``value``."""
        t1, t2 = self._check_window(start, duration)
        v = as_float(value, f"alpha[{i}, {j}]", low=0.0, high=1.0)
        target = self.final_priority.with_soft(i, j, v, complementary=complementary)
        self._add_transition(target, t1, t2, label or f"alpha[{i},{j}] = {v:g}")
        return target

    def remove(self, name: str, start: float | str, duration: float, *, label: str | None = None) -> PriorityMatrix:
        """Remove a task smoothly: ramp ``alpha_ii`` to 1 and release the tasks that yielded to it."""
        t1, t2 = self._check_window(start, duration)
        target = self.final_priority.removed(name)
        self._add_transition(target, t1, t2, label or f"{name} removed")
        return target

    def insert(
        self,
        name: str,
        start: float | str,
        duration: float,
        *,
        above: Iterable[str] = (),
        below: Iterable[str] = (),
        label: str | None = None,
    ) -> PriorityMatrix:
        """Insert a removed task smoothly: ``alpha_ii -> 0``, strictly above the tasks of
        ``above`` and strictly below those of ``below``."""
        t1, t2 = self._check_window(start, duration)
        target = self.final_priority.inserted(name, above=above, below=below)
        self._add_transition(target, t1, t2, label or f"{name} inserted")
        return target

    def priority_at(self, t: float) -> PriorityMatrix:
        return self.schedule.at(t)

    def alpha_at(self, t: float) -> np.ndarray:
        """The ``nt x nt`` priority values at time ``t`` [s]."""
        return self.schedule.values_at(t)

    def phases(self, t_end: float) -> list[Phase]:
        """The holds of the schedule up to ``t_end`` [s]."""
        return self.schedule.phases(t_end)

    # ----------------------------------------------------------------- contacts
    def add_contact(self, contact: Contact, *, active: bool = True) -> Contact:
        """Add a contact of a floating-base robot (engaged at the start unless ``active=False``).
        Every task yields to an engaged contact (see :mod:`gproj_qp.contacts`)."""
        if not isinstance(contact, Contact):
            raise InputError(f"add_contact takes a gproj_qp.Contact, got {contact!r}")
        if contact.name in self._contacts or contact.name in self._tasks:
            raise DuplicateNameError(
                f"the stack already has a task or contact named {contact.name!r}; names must be unique"
            )
        self._contacts[contact.name] = contact
        self._contact_schedules[contact.name] = ContactSchedule(active)
        return contact

    @property
    def contacts(self) -> tuple[Contact, ...]:
        return tuple(self._contacts.values())

    @property
    def contact_names(self) -> tuple[str, ...]:
        return tuple(self._contacts)

    def contact(self, name: str) -> Contact:
        try:
            return self._contacts[name]
        except KeyError:
            from .errors import UnknownNameError

            raise UnknownNameError(name, self.contact_names, what="contact") from None

    def contact_schedule(self, name: str) -> ContactSchedule:
        self.contact(name)
        return self._contact_schedules[name]

    def _contact_window(self, start: float | str, duration: float) -> tuple[float, float]:
        T = as_float(duration, "duration [s]", low=0.0)
        if T == 0.0:  # abrupt: a step (what a stack without smooth switching does)
            t1, _ = self._check_window(start, 1.0)
            return t1, 0.0
        return self._check_window(start, T)[0], T

    def release(self, name: str, start: float | str, duration: float, *, label: str | None = None) -> None:
        """Unload and release contact ``name`` over ``[start, start + duration]`` [s] (eq. 7;
        ``duration=0``: abruptly)."""
        t1, T = self._contact_window(start, duration)
        self.contact_schedule(name).add(t1, T, 0.0, label or f"{name} released", name)

    def engage(self, name: str, start: float | str, duration: float, *, label: str | None = None) -> None:
        """Engage contact ``name`` and load it over ``[start, start + duration]`` [s]."""
        t1, T = self._contact_window(start, duration)
        self.contact_schedule(name).add(t1, T, 1.0, label or f"{name} engaged", name)

    def contact_activation(self, t: float) -> np.ndarray:
        """Every contact's activation ``s_c(t)`` in [0, 1]."""
        return np.array([self._contact_schedules[n].value(t) for n in self._contacts])

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, state: RobotState, t: float, *, with_drift: bool = False) -> list[TaskTerms]:
        """Every task's terms at the state and time ``t`` [s]."""
        return [task.compute(state, t, with_drift=with_drift) for task in self._tasks.values()]

    def describe(self) -> str:
        lines = [f"task stack of {len(self)} tasks:"]
        for t in self._tasks.values():
            lines.append(f"  {t.name:<10} {type(t).__name__:<16} dim {t.dim}")
        sch = self.schedule
        lines.append(f"  initial priority: {sch.initial.describe()}")
        for tr in sch.transitions:
            lines.append(f"  [{tr.t1:g}, {tr.t2:g}] s -> {tr.label}")
        for c in self._contacts.values():
            cs = self._contact_schedules[c.name]
            lines.append(f"  contact {c.name} ({c.kind}, {c.frame}), {'engaged' if cs.initial else 'released'} at 0")
            for sw in cs.switches:
                lines.append(f"  [{sw.t1:g}, {sw.t2:g}] s -> {sw.label}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"TaskStack({list(self.names)})"
