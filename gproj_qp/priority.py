"""The priority matrix over named tasks (paper section II-B).

``alpha[i, j]`` is the priority of task ``j`` with respect to task ``i``:

* 0: ``j`` has no influence on ``i`` (``i`` is strictly above ``j``, or they are free);
* 1: ``i`` lies entirely in the null space of ``j`` (``j`` strictly above ``i``);
* in between: a soft priority; the larger, the more ``i`` yields to ``j``.

``alpha[i, i]`` is the existence of task ``i``: 0 = active, 1 = removed.

>>> from gproj_qp import PriorityMatrix
>>> A = PriorityMatrix.from_order("ee > elbow > posture")
>>> A["posture", "ee"], A["ee", "posture"]
(1.0, 0.0)
>>> A.removed("elbow").is_removed("elbow")
True

Strings: a chain ``"a > b > c"`` is a strict ladder (every pair of the chain); several
chains separated by ``,`` or ``;`` form a network (``"1 > 2 > 3, 4 > 5 > 6, 2 > 5"``),
and pairs not related by any chain are free.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .errors import (
    DuplicateNameError,
    InputError,
    NonFiniteError,
    PriorityCycleError,
    PriorityError,
    RangeError,
    ShapeError,
    UnknownTaskError,
)
from .validation import check_names, readonly

__all__ = ["PriorityMatrix", "parse_chains"]

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


def parse_chains(spec: str) -> list[list[str]]:
    """Split ``"a > b > c, d > e"`` into ``[["a", "b", "c"], ["d", "e"]]``."""
    if not isinstance(spec, str):
        raise PriorityError(f"a priority specification must be a string, got {spec!r}")
    chains = []
    for part in re.split(r"[;,]", spec):
        part = part.strip()
        if not part:
            continue
        names = [n.strip() for n in part.split(">")]
        for n in names:
            if not _NAME.match(n):
                raise PriorityError(
                    f"cannot read {part!r} in priority {spec!r}: {n!r} is not a task name; "
                    "expected chains like 'a > b > c' separated by ','"
                )
        if len(set(names)) != len(names):
            raise PriorityCycleError(f"chain {part!r} names a task twice: a strict priority cannot be circular")
        chains.append(names)
    if not chains:
        raise PriorityError(f"empty priority specification {spec!r}")
    return chains


class PriorityMatrix:
    """An immutable ``nt x nt`` priority matrix over named tasks.

    Operations return new matrices. Construction validates: square, finite, entries in
    [0, 1], unique names, no cycle of strict relations, and nobody yielding to a removed
    task.
    """

    __slots__ = ("_index", "_names", "_values")

    def __init__(self, names: Sequence[str], values: Any = None) -> None:
        self._names = check_names(list(names), "task")
        if not self._names:
            raise PriorityError("a priority matrix needs at least one task")
        self._index = {n: k for k, n in enumerate(self._names)}
        nt = len(self._names)
        if values is None:
            arr = np.zeros((nt, nt))
        else:
            try:
                arr = np.array(values, dtype=float, copy=True)
            except (TypeError, ValueError) as exc:
                raise InputError(f"priority values must be numeric, got {values!r}") from exc
        if arr.shape != (nt, nt):
            raise ShapeError(
                f"priority matrix for {nt} tasks {list(self._names)} must be {nt} x {nt}, got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError("priority matrix entries must be finite (no NaN or inf)")
        if np.any(arr < 0.0) or np.any(arr > 1.0):
            i, j = np.argwhere((arr < 0.0) | (arr > 1.0))[0]
            raise RangeError(f"alpha[{self._names[i]}, {self._names[j]}] = {arr[i, j]} is outside [0, 1]")
        self._values = readonly(arr)
        self._validate()

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_order(cls, order: str | Sequence[str], names: Sequence[str] | None = None) -> PriorityMatrix:
        """A strict ladder: ``"a > b > c"`` or ``["a", "b", "c"]`` (highest first).

        ``names`` gives the matrix's task order (default: the order's); tasks of
        ``names`` absent from ``order`` are free with respect to all others.
        """
        chain = parse_chains(order)[0] if isinstance(order, str) else list(order)
        if isinstance(order, str) and len(parse_chains(order)) != 1:
            raise PriorityError(f"from_order takes a single chain, got {order!r}; use from_spec")
        return cls.from_spec(names or chain, [chain])

    @classmethod
    def from_spec(
        cls,
        names: Sequence[str],
        spec: str | Sequence[Sequence[str]] | None = None,
        *,
        removed: Iterable[str] = (),
        soft: Mapping[tuple[str, str], float] | None = None,
        base: PriorityMatrix | None = None,
    ) -> PriorityMatrix:
        """Build a matrix from strict chains, soft entries and removed tasks.

        Args:
            names: task names in matrix order.
            spec: chains (``"a > b > c, d > e"`` or a list of lists, highest first).
            removed: tasks removed (``alpha_ii = 1``; nobody yields to them).
            soft: ``{(i, j): value}`` sets ``alpha[i, j]`` (priority of ``j`` w.r.t. ``i``).
            base: where given, a removed task keeps its own row from ``base``.
        """
        names = check_names(list(names), "task")
        idx = {n: k for k, n in enumerate(names)}
        nt = len(names)
        A = np.zeros((nt, nt))
        chains = parse_chains(spec) if isinstance(spec, str) else [list(c) for c in (spec or [])]
        for chain in chains:
            for n in chain:
                if n not in idx:
                    raise UnknownTaskError(n, names)
            for a_pos, hi in enumerate(chain):
                for lo in chain[a_pos + 1 :]:
                    if A[idx[hi], idx[lo]] == 1.0:
                        raise PriorityCycleError(f"contradictory strict priorities: {hi} > {lo} and {lo} > {hi}")
                    A[idx[lo], idx[hi]] = 1.0
        for (i, j), v in (soft or {}).items():
            for n in (i, j):
                if n not in idx:
                    raise UnknownTaskError(n, names)
            if i == j:
                raise PriorityError(f"soft entry ({i}, {i}) is a task's existence; use removed=[{i!r}] instead")
            A[idx[i], idx[j]] = float(v)
        removed = list(removed)
        for n in removed:
            if n not in idx:
                raise UnknownTaskError(n, names)
            k = idx[n]
            placed = [c for c in chains if n in c]
            if placed:
                raise PriorityError(f"task {n!r} is both removed and placed in the chain {placed[0]}")
            if base is not None and n in base:
                row = np.array([base[n, m] if m in base else 0.0 for m in names])
                A[k] = row
            A[:, k] = 0.0
            A[k, k] = 1.0
        return cls(names, A)

    # ------------------------------------------------------------ accessors
    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    @property
    def values(self) -> np.ndarray:
        """The read-only ``nt x nt`` array."""
        return self._values

    @property
    def nt(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise UnknownTaskError(name, self._names) from None

    def __getitem__(self, key: tuple[str, str]) -> float:
        i, j = key
        return float(self._values[self.index(i), self.index(j)])

    def is_removed(self, name: str) -> bool:
        k = self.index(name)
        return bool(self._values[k, k] == 1.0)

    @property
    def active_names(self) -> tuple[str, ...]:
        return tuple(n for n in self._names if not self.is_removed(n))

    def strict_pairs(self) -> list[tuple[str, str]]:
        """``(higher, lower)`` for every strict relation (``alpha[lower, higher] == 1``)."""
        A = self._values
        out = []
        for lo in range(self.nt):
            for hi in range(self.nt):
                if lo != hi and A[lo, hi] == 1.0:
                    out.append((self._names[hi], self._names[lo]))
        return out

    def levels(self) -> tuple[tuple[int, ...], ...]:
        """The strict levels of the hierarchy, top first, as task indices: a task's level is
        the length of the longest chain of strict relations above it (``alpha[i, j] == 1``:
        ``i`` below ``j``). Tasks in a soft or free relation with no strict chain between
        them share a level; removed tasks (``alpha_ii == 1``) form a last level of their
        own. The lexicographic QP solves one level after the other (see
        :class:`~gproj_qp.controllers.qp_controller.QPController`)."""
        A = self._values
        nt = self.nt
        removed = [k for k in range(nt) if A[k, k] == 1.0]
        depth = [0] * nt
        for _ in range(nt):  # longest path in a DAG (checked acyclic): at most nt relaxations
            changed = False
            for lo in range(nt):
                for hi in range(nt):
                    if lo != hi and A[lo, hi] == 1.0 and depth[lo] < depth[hi] + 1:
                        depth[lo] = depth[hi] + 1
                        changed = True
            if not changed:
                break
        active = [k for k in range(nt) if k not in removed]
        out = [tuple(k for k in active if depth[k] == d) for d in sorted({depth[k] for k in active})]
        if removed:
            out.append(tuple(removed))
        return tuple(out)

    def relation(self, a: str, b: str) -> str:
        """``"a > b"``, ``"b > a"``, ``"free"`` or ``"soft"`` for a pair of tasks."""
        ab, ba = self[a, b], self[b, a]
        if ba == 1.0 and ab == 0.0:
            return f"{a} > {b}"
        if ab == 1.0 and ba == 0.0:
            return f"{b} > {a}"
        if ab == 0.0 and ba == 0.0:
            return "free"
        return "soft"

    # ------------------------------------------------------------ operations
    def _with(self, A: np.ndarray) -> PriorityMatrix:
        return PriorityMatrix(self._names, A)

    def with_strict(self, higher: str, lower: str) -> PriorityMatrix:
        """``higher > lower``: ``alpha[lower, higher] = 1``, ``alpha[higher, lower] = 0``."""
        h, lo = self.index(higher), self.index(lower)
        if h == lo:
            raise PriorityError(f"a task cannot be above itself ({higher!r})")
        A = self._values.copy()
        A[lo, h], A[h, lo] = 1.0, 0.0
        return self._with(A)

    def with_soft(self, i: str, j: str, value: float, *, complementary: bool = False) -> PriorityMatrix:
        """Set ``alpha[i, j] = value`` (and ``alpha[j, i] = 1 - value`` if complementary)."""
        a, b = self.index(i), self.index(j)
        if a == b:
            raise PriorityError(f"alpha[{i}, {i}] is the existence of {i!r}; use removed()/inserted()")
        A = self._values.copy()
        A[a, b] = float(value)
        if complementary:
            A[b, a] = 1.0 - float(value)
        return self._with(A)

    def with_free(self, a: str, b: str) -> PriorityMatrix:
        """Neither task yields to the other."""
        i, j = self.index(a), self.index(b)
        A = self._values.copy()
        A[i, j] = A[j, i] = 0.0
        return self._with(A)

    def swapped(self, a: str, b: str) -> PriorityMatrix:
        """Exchange ``alpha[a, b]`` and ``alpha[b, a]`` (swap the pair's priority)."""
        i, j = self.index(a), self.index(b)
        A = self._values.copy()
        A[i, j], A[j, i] = A[j, i], A[i, j]
        return self._with(A)

    def removed(self, name: str) -> PriorityMatrix:
        """Remove a task: ``alpha_ii = 1`` and nobody yields to it (``alpha_ji = 0``)."""
        k = self.index(name)
        if self.is_removed(name):
            raise PriorityError(f"task {name!r} is already removed")
        A = self._values.copy()
        A[:, k] = 0.0
        A[k, k] = 1.0
        return self._with(A)

    def inserted(self, name: str, *, above: Iterable[str] = (), below: Iterable[str] = ()) -> PriorityMatrix:
        """Insert a removed task: ``alpha_ii = 0``; it is strictly above the tasks of
        ``above`` and strictly below those of ``below``; free with respect to the rest."""
        k = self.index(name)
        if not self.is_removed(name):
            raise PriorityError(f"task {name!r} is not removed; only a removed task can be inserted")
        A = self._values.copy()
        A[k, k] = 0.0
        A[k, :] = 0.0
        A[k, k] = 0.0
        for n in above:
            j = self.index(n)
            A[j, k], A[k, j] = 1.0, 0.0
        for n in below:
            j = self.index(n)
            if n in set(above):
                raise PriorityError(f"task {n!r} cannot be both above and below {name!r}")
            A[k, j], A[j, k] = 1.0, 0.0
        return self._with(A)

    # ------------------------------------------------------------ validation
    def _validate(self) -> None:
        A = self._values
        nt = self.nt
        for k in range(nt):
            if A[k, k] == 1.0:
                yielding = [self._names[j] for j in range(nt) if j != k and A[j, k] > 0.0]
                if yielding:
                    raise PriorityError(
                        f"task {self._names[k]!r} is removed (alpha_ii = 1) but "
                        f"{yielding} still yield to it; a removed task cannot be above others"
                    )
        # Strict relations must form a directed acyclic graph: edge higher -> lower.
        succ = {hi: [lo for lo in range(nt) if lo != hi and A[lo, hi] == 1.0] for hi in range(nt)}
        state = [0] * nt  # 0 new, 1 on stack, 2 done
        for root in range(nt):
            if state[root]:
                continue
            stack = [(root, iter(succ[root]))]
            path = [root]
            state[root] = 1
            while stack:
                node, it = stack[-1]
                nxt = next(it, None)
                if nxt is None:
                    stack.pop()
                    path.pop()
                    state[node] = 2
                    continue
                if state[nxt] == 1:
                    cyc = [*path[path.index(nxt) :], nxt]
                    text = " > ".join(self._names[c] for c in cyc)
                    raise PriorityCycleError(f"strict priorities form a cycle: {text}")
                if state[nxt] == 0:
                    state[nxt] = 1
                    path.append(nxt)
                    stack.append((nxt, iter(succ[nxt])))

    # ------------------------------------------------------------ misc
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PriorityMatrix):
            return NotImplemented
        return self._names == other._names and np.array_equal(self._values, other._values)

    def __hash__(self) -> int:
        return hash((self._names, self._values.tobytes()))

    def reordered(self, names: Sequence[str]) -> PriorityMatrix:
        """The same relations with the tasks in another order."""
        if sorted(names) != sorted(self._names):
            raise PriorityError(f"reordering needs the same tasks {list(self._names)}, got {list(names)}")
        if len(set(names)) != len(names):
            raise DuplicateNameError(f"duplicate names in {list(names)}")
        p = [self.index(n) for n in names]
        return PriorityMatrix(names, self._values[np.ix_(p, p)])

    def describe(self) -> str:
        """Strict relations, soft entries and removed tasks, as text."""
        parts = [f"{h} > {lo}" for h, lo in self.strict_pairs()]
        A = self._values
        for i in range(self.nt):
            for j in range(self.nt):
                if i != j and 0.0 < A[i, j] < 1.0:
                    parts.append(f"alpha[{self._names[i]},{self._names[j]}]={A[i, j]:.3g}")
        rem = [n for n in self._names if self.is_removed(n)]
        soft_rm = [f"{n}:{A[k, k]:.3g}" for k, n in enumerate(self._names) if 0.0 < A[k, k] < 1.0]
        if rem:
            parts.append("removed: " + ", ".join(rem))
        if soft_rm:
            parts.append("existence: " + ", ".join(soft_rm))
        return "; ".join(parts) if parts else "all free"

    def __repr__(self) -> str:
        return f"PriorityMatrix({list(self._names)}, {self.describe()!r})"
