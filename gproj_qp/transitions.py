r"""Continuous priority transitions (paper eq. 7) and schedules of them.

The profile :math:`s(t) = 0.5 - 0.5 \cos(\pi (t - t_1) / (t_2 - t_1))` on
:math:`[t_1, t_2]` (0 before, 1 after) moves a matrix from :math:`A_0` to :math:`A_1`:
:math:`A(t) = A_0 + s(t) (A_1 - A_0)`. For a swap this keeps
:math:`\alpha_{ij} + \alpha_{ji} = 1`. Times are in seconds.

A :class:`PrioritySchedule` is an initial matrix plus transitions; transitions that
overlap in time must change disjoint entries (several simultaneous transitions).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .changes import CHANGES
from .errors import PriorityError, ScheduleError
from .priority import PriorityMatrix
from .validation import as_float

__all__ = [
    "Phase",
    "PrioritySchedule",
    "PriorityTransition",
    "transition_profile",
    "transition_profile_rate",
]


def transition_profile(t: float, t1: float, t2: float) -> float:
    """Eq. 7: 0 for ``t <= t1``, 1 for ``t >= t2``, ``0.5 - 0.5 cos(pi (t-t1)/(t2-t1))`` between."""
    if t <= t1:
        return 0.0
    if t >= t2:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (t - t1) / (t2 - t1))


def transition_profile_rate(t: float, t1: float, t2: float) -> float:
    """ds/dt [1/s] of :func:`transition_profile`; its peak is ``pi / (2 (t2 - t1))``."""
    if t <= t1 or t >= t2:
        return 0.0
    T = t2 - t1
    return 0.5 * math.pi / T * math.sin(math.pi * (t - t1) / T)


@dataclass(frozen=True)
class PriorityTransition:
    """A transition of some entries from ``start`` to ``end`` over ``[t1, t2]`` [s]."""

    start: PriorityMatrix
    end: PriorityMatrix
    t1: float
    t2: float
    label: str = ""

    def __post_init__(self) -> None:
        if self.start.names != self.end.names:
            raise PriorityError(
                f"a transition needs the same tasks at both ends: {list(self.start.names)} vs {list(self.end.names)}"
            )
        t1 = as_float(self.t1, "transition start t1")
        t2 = as_float(self.t2, "transition end t2")
        if not t2 > t1:
            raise ScheduleError(f"a transition must end after it starts: t1 = {t1} s, t2 = {t2} s")

    @property
    def changed(self) -> np.ndarray:
        """Boolean mask of the entries this transition moves."""
        return self.start.values != self.end.values

    def values_at(self, t: float) -> np.ndarray:
        s = transition_profile(t, self.t1, self.t2)
        return self.start.values + s * (self.end.values - self.start.values)

    def at(self, t: float) -> PriorityMatrix:
        return PriorityMatrix(self.start.names, self.values_at(t))


@dataclass(frozen=True)
class Phase:
    """A hold: the priority matrix is constant on ``[t_start, t_end]`` [s]."""

    label: str
    t_start: float
    t_end: float
    matrix: PriorityMatrix


class PrioritySchedule:
    """The priority matrix as a function of time: an initial matrix and transitions.

    >>> from gproj_qp import PriorityMatrix, PrioritySchedule
    >>> s = PrioritySchedule(PriorityMatrix.from_order("a > b"), label="a > b")
    >>> _ = s.add(PriorityMatrix.from_order("b > a", names=["a", "b"]), 1.0, 3.0, label="b > a")
    >>> s.values_at(2.0)[0, 1]   # halfway through the swap
    0.5
    """

    def __init__(self, initial: PriorityMatrix, *, label: str = "initial") -> None:
        if not isinstance(initial, PriorityMatrix):
            raise PriorityError(f"the initial priority must be a PriorityMatrix, got {initial!r}")
        self.initial = initial
        self.initial_label = label
        self.transitions: list[PriorityTransition] = []
        # per transition: the mask of the entries it changes
        self._masks: list[np.ndarray] = []
        # per transition: end - start on its entries, 0 elsewhere (the one-transition path)
        self._deltas: list[np.ndarray] = []
        self._final = initial
        self._starts: list[float] = []
        self._ends_max: list[float] = []
        self._hold_cache: dict[int, np.ndarray] = {}
        self._rev = 0  # one more at every change (the compiled cycle's copy follows it)
        CHANGES[0] += 1

    @property
    def names(self) -> tuple[str, ...]:
        return self.initial.names

    @property
    def final(self) -> PriorityMatrix:
        """The matrix once every transition has ended."""
        return self._final

    @property
    def end_time(self) -> float:
        return max((tr.t2 for tr in self.transitions), default=0.0)

    def add(self, target: PriorityMatrix, t1: float, t2: float, *, label: str = "") -> PriorityTransition:
        """Schedule a transition to ``target`` over ``[t1, t2]`` [s].

        It starts from the matrix reached after every earlier transition, so it must
        start no earlier than the previous transition's start; if it overlaps earlier
        transitions in time, it must change other entries than they do.
        """
        if not isinstance(target, PriorityMatrix):
            raise PriorityError(f"a transition target must be a PriorityMatrix, got {target!r}")
        if target.names != self.names:
            if sorted(target.names) != sorted(self.names):
                raise PriorityError(f"target tasks {list(target.names)} differ from the schedule's {list(self.names)}")
            target = target.reordered(self.names)
        t1 = as_float(t1, "transition start")
        t2 = as_float(t2, "transition end")
        if self.transitions and t1 < self.transitions[-1].t1:
            raise ScheduleError(
                f"transition {label!r} starts at {t1} s, before the previous one "
                f"({self.transitions[-1].label!r} at {self.transitions[-1].t1} s): time cannot go back"
            )
        tr = PriorityTransition(self._final, target, t1, t2, label)
        mask = tr.changed
        for prev, pmask in zip(self.transitions, self._masks):
            if prev.t2 > t1 and np.any(mask & pmask):
                i, j = np.argwhere(mask & pmask)[0]
                raise ScheduleError(
                    f"transition {label!r} on [{t1}, {t2}] s overlaps {prev.label!r} on "
                    f"[{prev.t1}, {prev.t2}] s and both change alpha[{self.names[i]}, {self.names[j]}]"
                )
        self.transitions.append(tr)
        self._masks.append(mask)
        self._deltas.append(np.where(mask, tr.end.values - tr.start.values, 0.0))
        self._final = target
        self._starts = [x.t1 for x in self.transitions]
        self._ends_max = list(np.maximum.accumulate(np.array([x.t2 for x in self.transitions])))
        self._hold_cache.clear()
        self._rev += 1
        CHANGES[0] += 1
        # validate the matrix wherever a transition begins or ends
        for t in sorted({t1, t2} | {p.t1 for p in self.transitions} | {p.t2 for p in self.transitions}):
            PriorityMatrix(self.names, self.values_at(t))
        return tr

    def values_at(self, t: float) -> np.ndarray:
        """The ``nt x nt`` matrix at time ``t`` [s] (read-only; a cached array during holds)."""
        hold = self._hold_index(t)
        if hold is not None:
            cached = self._hold_cache.get(hold)
            if cached is None:
                cached = self._evaluate(t)
                cached.setflags(write=False)
                self._hold_cache[hold] = cached
            return cached
        A = self._evaluate(t)
        A.setflags(write=False)
        return A

    def _hold_index(self, t: float) -> int | None:
        """Index k of the hold containing t (no transition under way), else None."""
        if not self.transitions:
            return 0
        starts, ends = self._starts, self._ends_max
        k = bisect.bisect_left(starts, t)  # transitions with t1 < t: k of them
        if k == 0:
            return 0  # before the first transition
        if t >= ends[k - 1]:
            return k  # after every transition that started before t
        return None

    def _evaluate(self, t: float) -> np.ndarray:
        # Each transition interpolates its own entries between its exact start and end
        # values, so a finished transition leaves exactly its target (no rounding drift:
        # summing deltas, 1 - 0.98 - 0.02 != 0).
        # Every transition of the leading m (in start order) has ended by t: the matrix
        # they leave is the m-th transition's target (it starts from the matrix the
        # earlier ones reach and changes only its own entries), so the loop starts there
        # and costs the transitions still under way, not the whole history.
        m = bisect.bisect_right(self._ends_max, t)
        transitions = self.transitions
        if m < len(transitions):
            tr = transitions[m]
            if tr.t1 < t < tr.t2 and (m + 1 == len(transitions) or t <= transitions[m + 1].t1):
                # the common case, one transition under way after every earlier one ended:
                # its start is the matrix they leave, and start + s (end - start) on its
                # entries is what the loop below computes, op for op (0 elsewhere: exact)
                return tr.start.values + transition_profile(t, tr.t1, tr.t2) * self._deltas[m]
        A = (self.transitions[m - 1].end.values if m else self.initial.values).copy()
        masks = self._masks
        for k in range(m, len(transitions)):  # indices, not slices: no copy of the history
            tr, mask = transitions[k], masks[k]
            if t <= tr.t1:
                break
            if t >= tr.t2:
                A[mask] = tr.end.values[mask]
            else:
                s = transition_profile(t, tr.t1, tr.t2)
                a0 = tr.start.values[mask]
                A[mask] = a0 + s * (tr.end.values[mask] - a0)
        return A

    def at(self, t: float) -> PriorityMatrix:
        return PriorityMatrix(self.names, self.values_at(t))

    def drop_after(self, t: float) -> int:
        """Cancel the transitions that start after ``t`` [s] (those under way or ended stay):
        a live change then takes over from a script. Returns how many were cancelled."""
        keep = [tr for tr in self.transitions if tr.t1 <= t]
        dropped = len(self.transitions) - len(keep)
        if dropped:
            self.transitions, self._masks, self._deltas = [], [], []
            self._final = self.initial
            self._starts, self._ends_max = [], []
            self._hold_cache.clear()
            self._rev += 1
            CHANGES[0] += 1
            for tr in keep:
                self.add(tr.end, tr.t1, tr.t2, label=tr.label)
        return dropped

    def vertices_at(self, t: float) -> list[tuple[float, np.ndarray]]:
        """The matrix at ``t`` as a convex combination of the ends of the transitions under
        way: ``[(weight, matrix), ...]`` with weights summing to 1 and ``sum weight *
        matrix == values_at(t)``. With no transition under way, ``[(1.0, values_at(t))]``;
        with one, its start and end entries (weights ``1 - s``, ``s``); with ``k``
        overlapping ones (disjoint entries), the ``2^k`` combinations of their ends. Each
        weight is a product of eq. 7 profiles, so it is continuous in time."""
        A = self.values_at(t)
        under_way = [(tr, mask) for tr, mask in zip(self.transitions, self._masks) if tr.t1 < t < tr.t2]
        if not under_way:
            return [(1.0, A)]
        out: list[tuple[float, np.ndarray]] = []
        for pick in range(1 << len(under_way)):
            V = A.copy()
            w = 1.0
            for k, (tr, mask) in enumerate(under_way):
                s = transition_profile(t, tr.t1, tr.t2)
                if pick >> k & 1:
                    V[mask] = tr.end.values[mask]
                    w *= s
                else:
                    V[mask] = tr.start.values[mask]
                    w *= 1.0 - s
            if w > 0.0:
                V.setflags(write=False)
                out.append((w, V))
        return out

    def in_transition(self, t: float) -> bool:
        return any(tr.t1 < t < tr.t2 for tr in self.transitions)

    def phases(self, t_end: float) -> list[Phase]:
        """Holds (no transition under way) up to ``t_end`` [s], each labelled by the
        transition that leads into it (the first by the initial label)."""
        out: list[Phase] = []
        label = self.initial_label
        cursor = 0.0  # end of the last transition so far: a hold may start here
        for tr in self.transitions:  # sorted by start time
            if tr.t1 > cursor:
                out.append(Phase(label, cursor, min(tr.t1, t_end), self.at(cursor)))
            if tr.t2 >= cursor:
                cursor = tr.t2
                label = tr.label or f"phase {len(out) + 1}"
        if t_end > cursor:
            out.append(Phase(label, cursor, t_end, self.at(cursor)))
        return [p for p in out if p.t_end > p.t_start]

    def breakpoints(self) -> Sequence[float]:
        return sorted({tr.t1 for tr in self.transitions} | {tr.t2 for tr in self.transitions})
