"""Sweeps: many closed-loop runs of one scenario, its parameters gridded or drawn at random,
on a local process pool or a Ray cluster.

A sweep spec is a TOML file (shipped ones in ``tasks/sweeps/``)::

    [sweep]
    name = "icra2015-montecarlo"
    scenario = "icra2015-static"    # a shipped scenario or a .toml path (relative to the spec)
    backend = "qp"                  # "analytical" or "qp"
    samples = 100                   # random draws per point of the grid (default 1)
    seed = 7                        # the whole sweep's seed
    # duration = 10.0               # [s] simulated per run (default: the scenario's)
    # retries = 1                   # reruns of a run whose worker process died
    # keep_logs = false             # keep every run's log.npz (large: ~50 MB per minute)
    # max_runs = 100000             # refuse more runs than this (default MAX_RUNS)
    metrics = ["max_torque_ratio", "max_torque_rate", "fallback_cycles", "top_task_error"]
    success = ["fallback_cycles == 0", "max_torque_ratio <= 1.0"]

    [sweep.options]                 # controller options of every run (QPController keywords)
    solver_budget = 0.0005

    [[parameters]]
    path = "plant.mass_scale"       # where the value goes in the scenario document
    uniform = [0.8, 1.2]            # or normal = [mean, std], loguniform = [lo, hi],
                                    # integers = [lo, hi] (both included), choice = [...]
    [[parameters]]
    path = "qp.formulation"
    values = ["wrench", "dynamics"] # a grid axis: every value, crossed with the other axes

Parameter paths address the scenario's TOML document: ``scenario.<key>`` (e.g.
``scenario.torque_limit_scale``, ``scenario.phase_transition``: every phase's transition
[s]), ``plant.<key>`` (``mass_scale``, ``payload_mass`` [kg], ``q_noise_std`` [rad],
``dq_noise_std`` [rad/s], ``latency_cycles``), ``qp.<key>`` (QP backend options),
``tasks.<task name>.<key>`` (``kp``, ``kd``, ``accel_kp``... a gain, a target),
``contacts.<contact name>.<key>``, ``phases.<index>.<key>`` (``transition``, ``hold``,
``priority``, ``soft``...) and ``scenario`` alone: the scenario itself (a schedule variant
is a scenario file that inherits the base with ``base = ...`` and other phases).

The runs are the grid's points (the ``values`` axes crossed, in the order given), each with
``samples`` random draws. They are counted before any is made: a sweep of more than
``max_runs`` runs (:data:`MAX_RUNS`, 100,000, unless the spec or ``gproj-qp sweep --max-runs``
raises it) is refused with its count. Run ``k`` draws from ``numpy.random.SeedSequence([seed, k])``, and
its plant noise seed comes from the same sequence (unless a parameter sets ``plant.seed``):
a sweep's table depends on its spec only, not on the executor or the number of workers.

Metrics are paths into a run's ``metrics.json`` (``max_torque_ratio``,
``phases.2.steady_state_error.ee``, ``control_time_us.p99``...) or one of the sweep's own:
``top_task_error`` (the largest steady-state error [m] of a Cartesian top task over the
phases' holds) and ``top_task_rms`` (the largest RMS error [m] of a Cartesian top task over
a whole hold); a floating base's are under ``support.`` (``support.fell``,
``support.min_cone_margin``...). A metric must start with a key of :data:`METRICS_KEYS`. ``success`` lists conditions
``"<metric> <op> <number>"`` (``<``, ``<=``, ``>``, ``>=``, ``==``, ``!=``); a run succeeds
when it finished (status ``ok``) and meets all of them.

The output folder holds ``spec.json`` (the spec as read), ``runs/<k>/result.json`` (one per
run: parameters, seed, status, error, attempts, time, metrics, and ``worker``: the executor,
host, process and nice value that ran it) and ``runs/<k>/metrics.json`` (the run's full
metrics), ``results.csv`` (one row per run, rebuilt from the results) and ``summary.json``
(``sessions``: every call that ran into the folder, its executor and workers, the runs it
made, whether it resumed earlier ones and whether it was interrupted; ``executors``: the
runs per executor) and figures. A run that raises is a row with status ``failed`` and its
error; a run whose worker process died is rerun (``retries`` times) and then a row with
status ``crashed``; the sweep goes on either way. Ctrl-C or SIGTERM stops a sweep, every
finished run kept in the table. Rerunning a sweep into the same folder runs only the runs
without a result (``retry_failed=True``: also the failed and crashed ones), on either
executor; a folder holding a different spec's results is refused.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import itertools
import json
import logging
import math
import multiprocessing as mp
import operator
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

import numpy as np

from .errors import GprojError, InputError, SweepError, UnknownNameError
from .validation import check_folder_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "DERIVED_METRICS",
    "EXECUTORS",
    "MAX_RUNS",
    "METRICS_KEYS",
    "Parameter",
    "SweepOutcome",
    "SweepSpec",
    "available_sweeps",
    "load_sweep",
    "run_sweep",
    "sweep_from_dict",
]

logger = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")
_RANDOM = ("uniform", "loguniform", "normal", "integers", "choice")
_KINDS = ("values", *_RANDOM)
_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "==": operator.eq,
    "!=": operator.ne,
    "<": operator.lt,
    ">": operator.gt,
}
#: the most runs a sweep may have unless its spec (``max_runs``) or the caller raises it: the
#: runs are counted before any is made, so a spec of 5e11 runs is refused at once
MAX_RUNS = 100_000
_SWEEP_KEYS = {
    "max_runs",
    "name",
    "description",
    "scenario",
    "backend",
    "samples",
    "seed",
    "duration",
    "retries",
    "keep_logs",
    "metrics",
    "success",
    "options",
}
_TABLES = ("scenario", "plant", "qp")
_LISTS = ("tasks", "contacts")
DEFAULT_METRICS = ("max_torque_ratio", "max_torque_rate", "fallback_cycles", "top_task_error")


def _top_task(key: str) -> Callable[[Mapping[str, Any]], float]:
    """The largest ``key`` (a per-phase error [m]) of a Cartesian task at the top of a phase."""

    def f(m: Mapping[str, Any]) -> float:
        units = m.get("units", {})
        worst = float("nan")
        for ph in m.get("phases", []):
            if not ph.get("complete", False):
                continue
            for name in ph.get("top_tasks", []):
                e = ph.get(key, {}).get(name)
                if units.get(name) == "m" and e is not None:
                    worst = float(e) if math.isnan(worst) else max(worst, float(e))
        return worst

    return f


#: The sweep's own metrics, computed from a run's ``metrics.json``.
DERIVED_METRICS: dict[str, Callable[[Mapping[str, Any]], float]] = {
    "top_task_error": _top_task("steady_state_error"),  # [m] over the last second of each hold
    "top_task_rms": _top_task("tracking_rms"),  # [m] over each whole hold
}

#: The top-level keys of a run's ``metrics.json`` (``support``: floating-base runs only); a
#: metric path starts with one of them (tests/test_sweep.py checks them against a run).
METRICS_KEYS = frozenset(
    {
        "backend", "budget_overruns", "contact_switching", "control_time_us", "cycles", "dt", "duration",
        "fallback_cycles", "faults",
        "formulation", "gproj_qp_version", "joint_limit_violation", "limit_exceedances", "machine",
        "max_torque_rate", "max_torque_ratio", "max_velocity_ratio", "partial", "phases", "priority_mode", "python",
        "requested_duration", "robot", "scenario", "scenario_file", "solve_time_us", "solver", "support",
        "task_deviation", "tasks", "torque_limit_scale", "torque_limits", "unconstrained_fraction", "units",
        "wrench_projector",
    }
)  # fmt: skip


# --------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Parameter:
    """One swept parameter: where it goes (``path``), its column name and its values."""

    path: str
    name: str
    kind: str  # "values" (a grid axis) or a random distribution (see the module)
    args: tuple[Any, ...]

    @property
    def is_grid(self) -> bool:
        return self.kind == "values"

    def draw(self, rng: np.random.Generator) -> Any:
        """A random value (not for grid axes)."""
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "integers":
            return int(rng.integers(a[0], a[1], endpoint=True))
        if self.kind == "choice":
            return a[int(rng.integers(len(a)))]
        raise SweepError(f"parameter {self.name!r}: {self.kind} values are not drawn")  # pragma: no cover


@dataclass
class SweepSpec:
    """A parsed sweep spec (see the module)."""

    name: str
    scenario: str
    backend: str
    parameters: list[Parameter]
    samples: int = 1
    seed: int = 0
    duration: float | None = None
    retries: int = 1
    keep_logs: bool = False
    metrics: tuple[str, ...] = DEFAULT_METRICS
    success: tuple[str, ...] = ()
    options: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    path: Path | None = None
    #: the scenario's TOML document (its base merged), as every worker receives it
    document: dict[str, Any] = field(default_factory=dict)
    scenario_path: Path | None = None

    #: the most runs allowed (:data:`MAX_RUNS` unless the spec's ``max_runs`` or the caller's)
    max_runs: int = MAX_RUNS

    def count(self) -> int:
        """The number of runs (the grid's points times ``samples``), counted without making them."""
        return math.prod(len(p.args) for p in self.parameters if p.is_grid) * self.samples

    def check_size(self) -> int:
        """The number of runs, or a :class:`~gproj_qp.errors.SweepError` past ``max_runs``."""
        n = self.count()
        if n > self.max_runs:
            axes = [f"{len(p.args)} ({p.name})" for p in self.parameters if p.is_grid]
            grid = f"grid points {' x '.join(axes)}" if axes else "1 grid point"
            raise _fail(
                self.path,
                "sweep",
                f"the sweep has {n:,} runs ({grid}, each x {self.samples:,} samples), more than the limit of "
                f"{self.max_runs:,}: shrink it, or raise the limit with max_runs = {n} in [sweep] "
                f"(gproj-qp sweep --max-runs {n})",
            )
        return n

    def iter_runs(self) -> Iterator[dict[str, Any]]:
        """The runs one at a time (see :meth:`runs`); refused past ``max_runs``."""
        self.check_size()
        grid = [p for p in self.parameters if p.is_grid]
        draws = [p for p in self.parameters if not p.is_grid]
        k = 0
        for point in itertools.product(*(p.args for p in grid)):
            for _ in range(self.samples):
                ss = np.random.SeedSequence([self.seed, k])
                rng = np.random.default_rng(ss)
                params = {p.name: v for p, v in zip(grid, point)}
                for p in draws:
                    params[p.name] = p.draw(rng)
                noise_seed = int(ss.generate_state(1)[0])
                yield {"run": k, "seed": noise_seed, "params": {p.name: params[p.name] for p in self.parameters}}
                k += 1

    def runs(self) -> list[dict[str, Any]]:
        """Every run: ``{"run": k, "seed": s, "params": {name: value}}``, in order (refused
        past ``max_runs``, before any run is made)."""
        return list(self.iter_runs())

    def as_dict(self) -> dict[str, Any]:
        """The spec as JSON (what ``spec.json`` holds and what a resumed sweep must match)."""
        return {
            "name": self.name,
            "description": self.description,
            "scenario": self.scenario,
            "scenario_document": self.document,
            "backend": self.backend,
            "samples": self.samples,
            "seed": self.seed,
            "duration": self.duration,
            "retries": self.retries,
            "keep_logs": self.keep_logs,
            "max_runs": self.max_runs,
            "metrics": list(self.metrics),
            "success": list(self.success),
            "options": self.options,
            "parameters": [{"path": p.path, "name": p.name, p.kind: list(p.args)} for p in self.parameters],
        }

    def fingerprint(self) -> str:
        """SHA-256 of what decides the runs and their results (not retries, keep_logs or max_runs)."""
        d = self.as_dict()
        for k in ("retries", "keep_logs", "description", "max_runs"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def available_sweeps() -> dict[str, Path]:
    """Shipped sweeps by name (``tasks/sweeps/icra2015_montecarlo.toml`` is ``icra2015-montecarlo``)."""
    from .resources import scenarios_dir

    root = scenarios_dir() / "sweeps"
    return {p.stem.replace("_", "-"): p for p in sorted(root.glob("*.toml"))} if root.is_dir() else {}


def load_sweep(name_or_path: str | Path, *, max_runs: int | None = None) -> SweepSpec:
    """Load a shipped sweep by name or a sweep spec file by path (``max_runs``: see
    :func:`sweep_from_dict`)."""
    p = Path(name_or_path)
    if p.suffix != ".toml":
        shipped = available_sweeps()
        key = str(name_or_path).replace("_", "-")
        if key not in shipped:
            raise UnknownNameError(str(name_or_path), shipped, what="sweep")
        p = shipped[key]
    if not p.is_file():
        raise SweepError(f"sweep spec file {p} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"not valid TOML: {exc}", path=p) from exc
    return sweep_from_dict(data, path=p.resolve(), max_runs=max_runs)


def _fail(path: Path | None, entry: str, message: str) -> SweepError:
    return SweepError(message, path=path, entry=entry)


def _parameter(spec: Any, k: int, path: Path | None) -> Parameter:
    entry = f"parameters[{k}]"
    if not isinstance(spec, Mapping):
        raise _fail(path, entry, f"must be a table with 'path' and one of {list(_KINDS)}, got {spec!r}")
    unknown = sorted(set(spec) - {"path", "name", *_KINDS})
    if unknown:
        raise _fail(
            path, entry, f"unknown key(s) {unknown}; allowed are ['name', 'path', {', '.join(map(repr, _KINDS))}]"
        )
    where = spec.get("path")
    if not isinstance(where, str) or not where:
        raise _fail(path, entry, "needs a 'path' (e.g. 'plant.mass_scale'; see gproj_qp.sweep)")
    _check_path(where, path, entry)
    kinds = [kd for kd in _KINDS if kd in spec]
    if len(kinds) != 1:
        raise _fail(path, entry, f"give exactly one of {list(_KINDS)}, got {kinds or 'none'}")
    kind = kinds[0]
    args = spec[kind]
    if not isinstance(args, list) or not args:
        raise _fail(path, f"{entry}.{kind}", f"must be a non-empty list, got {args!r}")
    if kind in ("uniform", "loguniform", "normal", "integers"):
        if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
            raise _fail(path, f"{entry}.{kind}", f"must be two numbers, got {args!r}")
        lo, hi = float(args[0]), float(args[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise _fail(path, f"{entry}.{kind}", f"must be finite, got {args!r}")
        if kind == "normal" and hi < 0.0:
            raise _fail(path, f"{entry}.normal", f"the standard deviation must be >= 0, got {hi}")
        if kind != "normal" and lo > hi:
            raise _fail(path, f"{entry}.{kind}", f"the low end must not exceed the high end, got {args!r}")
        if kind == "loguniform" and lo <= 0.0:
            raise _fail(path, f"{entry}.loguniform", f"both ends must be > 0, got {args!r}")
        if kind == "integers" and not all(isinstance(a, int) for a in args):
            raise _fail(path, f"{entry}.integers", f"must be two whole numbers, got {args!r}")
    name = spec.get("name", where)
    if not isinstance(name, str) or not name:
        raise _fail(path, f"{entry}.name", f"must be a non-empty string, got {name!r}")
    return Parameter(where, name, kind, tuple(args))


def _check_path(where: str, path: Path | None, entry: str) -> None:
    parts = where.split(".")
    head = parts[0]
    ok = (
        (where == "scenario")
        or (head in _TABLES and len(parts) == 2)
        or (head in _LISTS and len(parts) == 3)
        or (head == "phases" and len(parts) == 3 and parts[1].isdigit())
    )
    if not ok:
        raise _fail(
            path,
            f"{entry}.path",
            f"cannot address {where!r}: use 'scenario', 'scenario.<key>', 'plant.<key>', 'qp.<key>', "
            "'tasks.<task>.<key>', 'contacts.<contact>.<key>' or 'phases.<index>.<key>'",
        )


def sweep_from_dict(data: Mapping[str, Any], *, path: Path | None = None, max_runs: int | None = None) -> SweepSpec:
    """Build a :class:`SweepSpec` from parsed TOML (``path``: for messages and relative files).

    The runs are counted first: more than ``max_runs`` (default the spec's ``max_runs``, else
    :data:`MAX_RUNS`) are refused before any is made. The first run's scenario is built here,
    so that a wrong path or value fails now, not in every worker, with the spec's entry named
    (``parameters[1].path`` for a key the scenario does not have, ``parameters[1].values`` for
    a value it refuses; controller options and ``qp.<key>`` paths checked against the backend).
    """
    if not isinstance(data, Mapping) or not isinstance(data.get("sweep"), Mapping):
        raise _fail(path, "sweep", "a sweep spec needs a [sweep] table (see gproj_qp.sweep)")
    unknown = sorted(set(data) - {"sweep", "parameters"})
    if unknown:
        raise _fail(path, "", f"unknown table(s) {unknown}; allowed are ['parameters', 'sweep']")
    sw = dict(data["sweep"])
    bad = sorted(set(sw) - _SWEEP_KEYS)
    if bad:
        raise _fail(path, "sweep", f"unknown key(s) {bad}; allowed are {sorted(_SWEEP_KEYS)}")

    def text(key: str, default: str | None = None) -> str:
        v = sw.get(key, default)
        if not isinstance(v, str) or not v:
            raise _fail(path, f"sweep.{key}", f"must be a non-empty string, got {v!r}")
        return v

    def whole(key: str, default: int, low: int) -> int:
        v = sw.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise _fail(path, f"sweep.{key}", f"must be a whole number >= {low}, got {v!r}")
        return int(v)

    def strings(key: str, default: Sequence[str]) -> tuple[str, ...]:
        v = sw.get(key, list(default))
        if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
            raise _fail(path, f"sweep.{key}", f"must be a list of strings, got {v!r}")
        return tuple(v)

    name = text("name")
    try:  # the default output folder is sweeps/<name>
        check_folder_name(name, "the sweep name", "sweeps/")
    except InputError as exc:
        raise _fail(path, "sweep.name", str(exc)) from exc
    backend = text("backend", "qp")
    if backend not in ("analytical", "qp"):
        raise _fail(path, "sweep.backend", f"must be 'analytical' or 'qp', got {backend!r}")
    duration = sw.get("duration")
    if duration is not None and (
        isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0.0 < duration < math.inf
    ):
        raise _fail(path, "sweep.duration", f"must be a positive number of seconds, got {duration!r}")
    keep_logs = sw.get("keep_logs", False)
    if not isinstance(keep_logs, bool):
        raise _fail(path, "sweep.keep_logs", f"must be true or false, got {keep_logs!r}")
    options = sw.get("options", {})
    if not isinstance(options, Mapping):
        raise _fail(path, "sweep.options", f"must be a table of controller options, got {options!r}")
    metrics = strings("metrics", DEFAULT_METRICS)
    success = strings("success", ())
    for k, cond in enumerate(success):  # a condition's metric is kept in the table too
        key = _parse_condition(cond, path, f"sweep.success[{k}]")[0]
        if key not in metrics:
            metrics = (*metrics, key)
    for key in metrics:
        if key not in DERIVED_METRICS and key.split(".")[0] not in METRICS_KEYS:
            raise _fail(
                path,
                "sweep.metrics",
                f"unknown metric {key!r}: give {sorted(DERIVED_METRICS)} or a path into metrics.json starting with "
                f"one of {sorted(METRICS_KEYS)}",
            )
    plist = data.get("parameters", [])
    if not isinstance(plist, list):
        raise _fail(path, "parameters", "must be an array of tables ([[parameters]])")
    params = [_parameter(p, k, path) for k, p in enumerate(plist)]
    names = [p.name for p in params]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _fail(path, "parameters", f"two parameters share the name(s) {dup}: give each a distinct 'name'")
    clash = sorted(set(names) & {"run", "seed", "status", "success", "attempts", "seconds", "error", *metrics})
    if clash:
        raise _fail(path, "parameters", f"parameter name(s) {clash} clash with the table's columns: rename them")
    spec = SweepSpec(
        name=name,
        description=str(sw.get("description", "")),
        scenario=text("scenario"),
        backend=backend,
        parameters=params,
        samples=whole("samples", 1, 1),
        seed=whole("seed", 0, 0),
        duration=None if duration is None else float(duration),
        retries=whole("retries", 1, 0),
        keep_logs=keep_logs,
        metrics=metrics,
        success=success,
        options=dict(options),
        path=path,
    )
    if max_runs is not None:
        if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1:
            raise SweepError(f"max_runs must be a whole number >= 1, got {max_runs!r}")
        spec.max_runs = max_runs
    else:
        spec.max_runs = whole("max_runs", MAX_RUNS, 1)
    spec.check_size()  # counted before the scenario is read or any run made
    spec.scenario_path, spec.document = _scenario_document(spec.scenario, path, "sweep.scenario")
    first = next(spec.iter_runs(), None)
    if first is None:  # pragma: no cover - every axis is non-empty
        raise _fail(path, "parameters", "the sweep has no runs")
    for k, p in enumerate(params):  # every grid value of the scenario itself
        if p.path == "scenario":
            for v in p.args:
                _scenario_document(v, path, f"parameters[{k}].values")
    try:  # the first run's scenario
        sc = _build_scenario(spec, first)
    except GprojError as exc:
        raise _first_run_error(spec, first, exc) from exc
    _check_options(spec, sc.robot)
    return spec


def _bare(exc: GprojError) -> str:
    """An error's message without the scenario file's name in front (the user wrote the
    sweep spec, not the scenario it names: the spec's entry is named instead)."""
    text = str(exc)
    where = getattr(exc, "path", None)
    return text if where is None else text.replace(f"{where}: ", "")


def _first_run_error(spec: SweepSpec, first: Mapping[str, Any], exc: GprojError) -> SweepError:
    """The first run's scenario is refused: which parameter did it (each is set alone on the
    scenario until one is refused), as an error naming that parameter's entry of the spec
    (``parameters[k].path`` for a path the scenario does not have, ``parameters[k].<kind>``
    for a value it refuses)."""
    scenario = spec.scenario
    for k, p in enumerate(spec.parameters):
        if p.path == "scenario":
            continue
        alone = [q for q in spec.parameters if q is p or q.path == "scenario"]
        try:
            _build_scenario(spec, first, alone)
        except GprojError as e:
            why = _bare(e).replace(f"parameter path {p.path!r}: ", "")
            value = first["params"][p.name]
            if isinstance(e, _PathError) or "unknown key" in why:
                return _fail(spec.path, f"parameters[{k}].path", f"{p.path!r} is not in scenario {scenario!r}: {why}")
            return _fail(
                spec.path,
                f"parameters[{k}].{p.kind}",
                f"{p.path} = {value!r} (the first run's value) is refused by scenario {scenario!r}: {why}",
            )
    return _fail(spec.path, "parameters", f"the first run's scenario ({scenario!r}) is invalid: {_bare(exc)}")


def _check_options(spec: SweepSpec, robot: Any) -> None:
    """The spec's controller options and its ``qp.<key>`` parameters are options the backend takes."""
    from .controllers import option_names

    floating = bool(getattr(robot, "floating", False))
    valid = option_names(spec.backend, floating=floating)
    bad = sorted(set(spec.options) - set(valid))
    if bad:
        raise _fail(spec.path, "sweep.options", f"option(s) {bad} do not apply to the {spec.backend!r} backend; "
                    f"its options are {list(valid)}")  # fmt: skip
    for k, p in enumerate(spec.parameters):
        head, _, key = p.path.partition(".")
        if head != "qp":
            continue
        if spec.backend != "qp":
            raise _fail(spec.path, f"parameters[{k}].path", f"{p.path!r} sets a QP option, and the sweep's backend "
                        f"is {spec.backend!r}: use backend = 'qp', or another parameter")  # fmt: skip
        qp = option_names("qp", floating=floating)
        if key not in qp:
            raise _fail(spec.path, f"parameters[{k}].path",
                        f"{p.path!r}: the QP backend has no option {key!r}; its options are {list(qp)}")  # fmt: skip


def _scenario_document(name: Any, spec_path: Path | None, entry: str) -> tuple[Path, dict[str, Any]]:
    from .scenario import _read_with_base, scenario_path

    if not isinstance(name, str):
        raise _fail(spec_path, entry, f"a scenario is a shipped name or a .toml path, got {name!r}")
    try:
        if name.endswith(".toml") and spec_path is not None and not Path(name).is_absolute():
            p = scenario_path(spec_path.parent / name)
        else:
            p = scenario_path(name)
        return p, _read_with_base(p, set())
    except GprojError as exc:
        raise _fail(spec_path, entry, str(exc)) from exc


def _parse_condition(cond: str, path: Path | None, entry: str) -> tuple[str, Callable[[float, float], bool], float]:
    for sym in _OPS:  # two-character operators first
        if sym in cond:
            left, right = cond.split(sym, 1)
            try:
                value = float(right)
            except ValueError:
                break
            if left.strip():
                return left.strip(), _OPS[sym], value
    raise _fail(path, entry, f"a condition is '<metric> <op> <number>' with op in {list(_OPS)}, got {cond!r}")


# --------------------------------------------------------------------------- one run
class _PathError(SweepError):
    """A parameter's path names a task, contact or phase the scenario does not have."""


def _apply(doc: dict[str, Any], where: str, value: Any) -> None:
    """Set ``value`` at a parameter path of a scenario document (in place)."""
    parts = where.split(".")
    head = parts[0]
    if head in _TABLES:
        table = doc.setdefault(head, {})
        table[parts[1]] = value
        return
    if head == "phases":
        phases = doc.get("phases", [])
        k = int(parts[1])
        if k >= len(phases):
            raise _PathError(f"parameter path {where!r}: the scenario has {len(phases)} phases (0-based index)")
        phases[k][parts[2]] = value
        return
    entries = doc.get(head, [])
    for e in entries:
        if e.get("name") == parts[1]:
            e[parts[2]] = value
            return
    have = [e.get("name") for e in entries]
    raise _PathError(f"parameter path {where!r}: the scenario has no {head[:-1]} {parts[1]!r}; it has {have}")


def _build_scenario(spec: SweepSpec, run: Mapping[str, Any], parameters: Sequence[Parameter] | None = None) -> Any:
    """The scenario of one run: the document, each parameter's value set in it (only those
    of ``parameters`` if given)."""
    import copy

    from .scenario import scenario_from_dict

    doc, where = spec.document, spec.scenario_path
    params = run["params"]
    chosen = spec.parameters if parameters is None else parameters
    for p in chosen:
        if p.path == "scenario":
            where, doc = _scenario_document(params[p.name], spec.path, p.name)
    doc = copy.deepcopy(doc)
    doc.setdefault("plant", {})["seed"] = run["seed"]  # the run's noise seed (a parameter may set it)
    for p in chosen:
        if p.path != "scenario":
            _apply(doc, p.path, params[p.name])
    return scenario_from_dict(doc, path=where)


def _metric(metrics: Mapping[str, Any], key: str) -> Any:
    if key in DERIVED_METRICS:
        return DERIVED_METRICS[key](metrics)
    node: Any = metrics
    for part in key.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, Mapping) and part in node:
            node = node[part]
        else:
            return None
    if isinstance(node, bool):
        return int(node)
    return node if isinstance(node, (int, float, str)) else None


def execute_run(payload: Mapping[str, Any]) -> dict[str, Any]:
    """Run one sweep run (in a worker process or a Ray task) and return its result record.

    ``payload``: ``{"spec": SweepSpec, "run": {...}, "folder": str | None}``. Never raises for
    a failing run: its record has status ``failed`` and the error.
    """
    from .experiment import run_scenario

    spec: SweepSpec = payload["spec"]
    run = payload["run"]
    folder = payload.get("folder")
    t0 = time.perf_counter()
    record: dict[str, Any] = {"run": run["run"], "seed": run["seed"], "params": run["params"]}
    record["worker"] = _worker_info(str(payload.get("executor", "local")))
    # the run's folder is used only where it can be reached (on a cluster without a shared
    # file system it cannot): the log is written there if the spec keeps logs
    here = folder is not None and Path(folder).parent.is_dir()
    tmp = None if (here and spec.keep_logs) else tempfile.mkdtemp(prefix=f"gproj_sweep_{run['run']}_")
    out = Path(tmp) if tmp is not None else Path(folder)  # type: ignore[arg-type]
    try:
        if here:
            Path(folder).mkdir(parents=True, exist_ok=True)  # type: ignore[arg-type]
            (Path(folder) / "started").write_text(f"{os.getpid()}\n")  # type: ignore[arg-type]
        sc = _build_scenario(spec, run)
        outcome = run_scenario(
            sc,
            spec.backend,
            out,
            duration=spec.duration,
            figures=False,
            catch_interrupt=False,
            controller_options=dict(spec.options),
            overwrite=True,  # the run's own folder (a failed run's rerun replaces what it left)
        )
        m = outcome.metrics
        record["status"] = "partial" if m.get("partial") else "ok"
        record["error"] = m.get("error", "")
        record["metrics"] = {k: _metric(m, k) for k in spec.metrics}
        record["full_metrics"] = m
    except Exception as exc:  # a failing run is a row, never a lost sweep
        record["status"] = "failed"
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["traceback"] = traceback.format_exc(limit=8)
        record["metrics"] = {k: None for k in spec.metrics}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    record["seconds"] = time.perf_counter() - t0
    return record


# --------------------------------------------------------------------------- executors
#: Every worker (a local process or a Ray task) runs one run on one thread: no
#: oversubscription of the cores, and the same arithmetic whichever executor runs it.
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Ray's workers get these too. Ray starts its workers at nice 15 (its ``worker_niceness``)
#: so that they yield to Ray's own processes; a sweep's workers are the job itself, and at
#: nice 15 any ordinary process on the machine starves them (cycle medians of 0.5-1 ms
#: against 13-23 us, and a solver budget that binds where it never would). At 0 they run at
#: the driver's priority, as the local executor's processes do.
RAY_WORKER_ENV = {**WORKER_ENV, "RAY_worker_niceness": "0"}


def _worker_info(executor: str) -> dict[str, Any]:
    """Where a run ran: the executor, the host, the process and its niceness (read from
    /proc where there is one)."""
    import socket

    nice: int | None
    try:
        nice = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):  # pragma: no cover - not a POSIX system
        nice = None
    return {"executor": executor, "host": socket.gethostname(), "pid": os.getpid(), "nice": nice}


def _worker_main(conn: Connection) -> None:  # pragma: no cover - runs in a child process
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the workers
    logging.disable(logging.WARNING)  # the parent reports; a worker's warnings would interleave
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        conn.send(execute_run(job))


class _LocalPool:
    """Worker processes fed one run at a time over pipes; a worker that dies is replaced and
    its run reported (the parent knows which run each worker held)."""

    def __init__(self, workers: int) -> None:
        self.ctx = mp.get_context("spawn")  # no state inherited from the parent (MuJoCo, Ray)
        self.workers = workers
        self.procs: list[tuple[Any, Connection]] = []

    def _start(self) -> tuple[Any, Connection]:
        parent, child = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker_main, args=(child,), daemon=True)
        saved = {k: os.environ.get(k) for k in WORKER_ENV}
        os.environ.update(WORKER_ENV)  # the spawned worker inherits them before it imports numpy
        try:
            p.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        return p, parent

    def run(
        self,
        jobs: list[dict[str, Any]],
        on_result: Callable[[dict[str, Any]], None],
        on_crash: Callable[[dict[str, Any], str], bool],
    ) -> None:
        """Run ``jobs``; ``on_crash(job, why)`` returns whether to run the job again."""
        queue = list(reversed(jobs))
        busy: dict[int, tuple[Any, Connection, dict[str, Any]]] = {}
        idle: list[tuple[Any, Connection]] = []
        try:
            while queue or busy:
                while queue and len(busy) < self.workers:
                    p, conn = idle.pop() if idle else self._start()
                    job = queue.pop()
                    conn.send(job)
                    busy[p.sentinel] = (p, conn, job)
                ready = wait([c for _, c, _ in busy.values()] + list(busy), timeout=1.0)
                for key in list(busy):
                    p, conn, job = busy[key]
                    if conn in ready or key in ready:
                        try:
                            if conn.poll():
                                rec = conn.recv()
                                del busy[key]
                                idle.append((p, conn))
                                on_result(rec)
                                continue
                        except (EOFError, OSError):
                            pass
                        if not p.is_alive():
                            del busy[key]
                            conn.close()
                            code = p.exitcode
                            why = f"the worker process died (exit code {code}" + (
                                f", signal {-code})" if code is not None and code < 0 else ")"
                            )
                            if on_crash(job, why):
                                queue.append(job)
        finally:
            everyone = idle + [(p, c) for p, c, _ in busy.values()]
            for _p, conn in everyone:
                with contextlib.suppress(OSError):
                    conn.send(None)
            for p, _ in everyone:
                p.join(timeout=2.0)
                if p.is_alive():
                    p.kill()


def _ray_run(
    jobs: list[dict[str, Any]],
    workers: int,
    address: str | None,
    retries: int,
    on_result: Callable[[dict[str, Any]], None],
    on_crash: Callable[[dict[str, Any], str], bool],
) -> None:
    try:
        import ray
    except ImportError as exc:
        raise SweepError("the ray executor needs Ray: pip install 'gproj-qp[ray]'") from exc
    import signal
    import threading

    runtime_env = {"env_vars": dict(RAY_WORKER_ENV)}
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": logging.WARNING,
            "runtime_env": runtime_env,
        }
        # ray.init replaces the SIGTERM handler (by sys.exit, behind Ray's C++ handler that
        # prints a stack trace): the one in force before is put back, so that SIGTERM stops
        # the sweep as Ctrl-C does, its finished runs kept, without a trace
        main = threading.current_thread() is threading.main_thread()
        before = signal.getsignal(signal.SIGTERM) if main else None
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=workers, **kwargs)
        finally:
            if before is not None:
                signal.signal(signal.SIGTERM, before)
    # the task's own runtime env too: a Ray initialised by the caller, or a cluster's
    # workers, get the normal priority and one thread as well
    remote = ray.remote(num_cpus=1, max_retries=retries, runtime_env=runtime_env)(execute_run)
    queue = list(reversed(jobs))
    pending: dict[Any, dict[str, Any]] = {}
    try:
        while queue or pending:
            while queue and len(pending) < workers:
                job = queue.pop()
                pending[remote.remote(job)] = job
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                job = pending.pop(ref)
                try:
                    on_result(ray.get(ref))
                except Exception as exc:  # the task's worker died more than `retries` times
                    on_crash(job, f"Ray gave up on the task after {retries} retries: {type(exc).__name__}: {exc}")
    finally:
        if started_here:
            ray.shutdown()


# --------------------------------------------------------------------------- the sweep
@dataclass
class SweepOutcome:
    """What :func:`run_sweep` wrote and found."""

    folder: Path
    table: Path
    rows: list[dict[str, Any]]
    ran: int  #: runs executed by this call (the others were already done)
    seconds: float
    figures: list[Path] = field(default_factory=list)

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.rows:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * self.ran / self.seconds if self.seconds > 0 else float("nan")


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default, allow_nan=True))
    os.replace(tmp, path)  # atomic: a killed sweep never leaves half a record


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class _Progress:
    def __init__(self, spec: SweepSpec, total: int, todo: int, workers: int, enabled: bool) -> None:
        self.name, self.total, self.todo, self.workers, self.enabled = spec.name, total, todo, workers, enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, counts: Mapping[str, int], force: bool = False) -> None:
        self.done += 1
        now = time.perf_counter()
        if not self.enabled or (not force and now - self.last < 2.0 and self.done < self.todo):
            return
        self.last = now
        rate = self.done / max(now - self.t0, 1e-9)
        left = (self.todo - self.done) / rate if rate > 0 else float("nan")
        width = 24
        fill = int(width * self.done / max(self.todo, 1))
        status = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        print(
            f"\r{self.name} [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.todo} runs ({status}), "
            f"{self.workers} worker(s), {60 * rate:.1f} runs/min, ETA {_hms(left)}   ",
            end="" if self.done < self.todo else "\n",
            file=sys.stderr,
            flush=True,
        )


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def run_sweep(
    spec: SweepSpec | str | Path,
    out: str | Path | None = None,
    *,
    executor: str = "local",
    workers: int = 2,
    address: str | None = None,
    retry_failed: bool = False,
    progress: bool = False,
    figures: bool = True,
) -> SweepOutcome:
    """Run a sweep (a :class:`SweepSpec`, a shipped name or a spec path) into ``out``
    (default ``sweeps/<name>``). See the module for the folder's contents.

    Args:
        executor: ``"local"`` (worker processes on this machine) or ``"ray"`` (local Ray with
            ``workers`` CPUs, or the cluster at ``address``).
        workers: runs at a time.
        address: a Ray cluster's address (``"auto"``, ``"ray://host:10001"``...).
        retry_failed: also rerun the runs whose result is ``failed`` or ``crashed``.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    spec.check_size()  # before any folder is made (a spec changed after loading too)
    if executor not in EXECUTORS:
        raise UnknownNameError(executor, EXECUTORS, what="executor")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 4096:
        raise SweepError(f"workers must be a whole number in [1, 4096], got {workers!r}")
    if address is not None and executor != "ray":
        raise SweepError("--address names a Ray cluster: use it with executor 'ray'")
    if out is None:  # a name with a separator or '..' would write outside sweeps/
        check_folder_name(spec.name, "the sweep name", "sweeps/")
    folder = Path(out) if out is not None else Path("sweeps") / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    runs_dir = folder / "runs"
    runs_dir.mkdir(exist_ok=True)
    stored = folder / "spec.json"
    fp = spec.fingerprint()
    if stored.exists():
        try:
            old = json.loads(stored.read_text()).get("fingerprint")
        except (OSError, json.JSONDecodeError):
            old = None
        if old != fp:
            raise SweepError(
                f"{folder} holds the results of a different sweep (its spec.json differs from this spec): "
                "choose another output folder, or remove that one to start again"
            )
    _write_json(stored, dict(spec.as_dict(), fingerprint=fp, spec_file=spec.path))
    runs = spec.runs()
    records: dict[int, dict[str, Any]] = {}
    for r in runs:
        f = runs_dir / str(r["run"]) / "result.json"
        if f.exists():
            try:
                rec = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError):
                continue  # unreadable: run it again
            same = rec.get("params") == _jsonable(r["params"]) and rec.get("seed") == r["seed"]
            if same and (rec.get("status") in ("ok", "partial") or not retry_failed):
                records[r["run"]] = rec
    todo = [r for r in runs if r["run"] not in records]
    attempts: dict[int, int] = {}
    counts: dict[str, int] = {}
    bar = _Progress(spec, len(runs), len(todo), workers, progress)
    payloads = [
        {"spec": spec, "run": r, "folder": str((runs_dir / str(r["run"])).resolve()), "executor": executor}
        for r in todo
    ]
    previous = _sessions(folder / "summary.json")
    session: dict[str, Any] = {
        "executor": executor,
        "workers": workers,
        "address": address,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "resumed": bool(records),  # runs of an earlier call were kept
        "ran": 0,
    }

    def store(rec: dict[str, Any]) -> None:
        k = int(rec["run"])
        rec.setdefault("attempts", attempts.get(k, 0) + 1)  # the worker deaths before, and this run
        d = runs_dir / str(k)
        d.mkdir(exist_ok=True)
        full = rec.pop("full_metrics", None)
        if full is not None:
            _write_json(d / "metrics.json", full)
        _write_json(d / "result.json", rec)
        (d / "started").unlink(missing_ok=True)
        records[k] = rec
        session["ran"] += 1
        counts[rec["status"]] = counts.get(rec["status"], 0) + 1
        bar.update(counts)

    def crashed(job: dict[str, Any], why: str) -> bool:
        k = int(job["run"]["run"])
        attempts[k] = attempts.get(k, 0) + 1
        logger.warning("sweep %s: run %d: %s (attempt %d)", spec.name, k, why, attempts[k])
        if executor == "local" and attempts[k] <= spec.retries:
            return True
        r = job["run"]
        store(
            {
                "run": k,
                "seed": r["seed"],
                "params": r["params"],
                "status": "crashed",
                "error": why,
                "attempts": attempts[k] if executor == "local" else spec.retries + 1,
                "metrics": {m: None for m in spec.metrics},
                "seconds": float("nan"),
                "worker": {"executor": executor},
            }
        )
        return False

    t0 = time.perf_counter()
    interrupted = True
    try:
        if todo:
            with _sigterm_interrupts():
                if executor == "local":
                    _LocalPool(workers).run(payloads, store, crashed)
                else:
                    _ray_run(payloads, workers, address, spec.retries, store, crashed)
        interrupted = False
    finally:  # an interrupted sweep keeps every finished run in its table
        seconds = time.perf_counter() - t0
        session.update(seconds=seconds, interrupted=interrupted)
        rows = [_row(spec, records[r["run"]]) for r in runs if r["run"] in records]
        table = _write_table(spec, rows, folder / "results.csv")
        summary = _summary(spec, rows, len(runs), len(todo), seconds, executor, workers)
        summary["executors"] = _executors(records.values())
        summary["sessions"] = [*previous, session]
        _write_json(folder / "summary.json", summary)
    figs: list[Path] = []
    if figures and rows:
        from .figures import plot_sweep

        figs = plot_sweep(spec, rows, folder)
    return SweepOutcome(folder, table, rows, len(todo), seconds, figs)


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """While a sweep runs (in the main thread), SIGTERM stops it as Ctrl-C does (a
    ``KeyboardInterrupt``: the finished runs are kept in the table), unless the caller
    has a SIGTERM handler of its own."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.getsignal(signal.SIGTERM)
    if before is not signal.SIG_DFL:
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _sessions(path: Path) -> list[dict[str, Any]]:
    """The calls that ran this folder's sweep before (its ``summary.json``'s ``sessions``)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return []
    sessions = old.get("sessions") if isinstance(old, dict) else None
    if isinstance(sessions, list):
        return [s for s in sessions if isinstance(s, dict)]
    if isinstance(old, dict) and old.get("executor"):  # a summary written before sessions were kept
        return [{"executor": old["executor"], "workers": old.get("workers"), "ran": old.get("ran_now")}]
    return []


def _executors(records: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """The runs of a folder per executor that ran them (``unknown``: a result written before
    results said so)."""
    out: dict[str, int] = {}
    for rec in records:
        w = rec.get("worker")
        name = str(w.get("executor", "unknown")) if isinstance(w, Mapping) else "unknown"
        out[name] = out.get(name, 0) + 1
    return out


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=_json_default))


def _success(spec: SweepSpec, rec: Mapping[str, Any]) -> bool:
    if rec.get("status") != "ok":
        return False
    for k, cond in enumerate(spec.success):
        key, op, value = _parse_condition(cond, spec.path, f"sweep.success[{k}]")
        v = rec["metrics"].get(key)
        if not isinstance(v, (int, float)) or not op(float(v), value):
            return False
    return True


def _row(spec: SweepSpec, rec: Mapping[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run": rec["run"],
        "status": rec["status"],
        "success": _success(spec, rec),
        "attempts": rec.get("attempts", 1),
        "seconds": rec.get("seconds", float("nan")),
        "seed": rec["seed"],
    }
    row.update(rec["params"])
    row.update({k: rec["metrics"].get(k) for k in spec.metrics})
    row["error"] = rec.get("error", "") or ""
    return row


def _columns(spec: SweepSpec) -> list[str]:
    return ["run", "status", "success", "attempts", "seconds", "seed"] + [p.name for p in spec.parameters]


def _write_table(spec: SweepSpec, rows: list[dict[str, Any]], path: Path) -> Path:
    cols = _columns(spec) + list(spec.metrics) + ["error"]
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k)) for k in cols})
    os.replace(tmp, path)
    return path


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The rows of a sweep's ``results.csv`` (strings, as written)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def _summary(
    spec: SweepSpec, rows: list[dict[str, Any]], total: int, ran: int, seconds: float, executor: str, workers: int
) -> dict[str, Any]:
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    out: dict[str, Any] = {
        "name": spec.name,
        "runs": total,
        "finished": len(rows),
        "ran_now": ran,
        "statuses": counts,
        "success_rate": (sum(bool(r["success"]) for r in rows) / len(rows)) if rows else float("nan"),
        "executor": executor,
        "workers": workers,
        "seconds": seconds,
        "runs_per_minute": 60.0 * ran / seconds if ran and seconds > 0 else float("nan"),
        "metrics": {},
    }
    for k in spec.metrics:
        vals = np.array(
            [float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and r["status"] == "ok"], dtype=float
        )
        vals = vals[np.isfinite(vals)]
        if vals.size:
            out["metrics"][k] = {
                "median": float(np.median(vals)),
                "p05": float(np.percentile(vals, 5)),
                "p95": float(np.percentile(vals, 95)),
                "max": float(vals.max()),
            }
    return out
