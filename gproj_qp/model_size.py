"""Model files sized before any parser reads them.

Pinocchio's URDF and MJCF parsers and its ``Data`` are not made for huge models: a URDF
chain of 10,000 links crashes the parser (a segmentation fault, no exception), and the
``Data`` of a model grows with the cube of its joints (300 moving joints: 1.7 GB, 500: about
7 GB). So :class:`~gproj_qp.robot.Robot` measures a model file first, with a streaming XML
reader that builds nothing: its size, its links (URDF ``<link>``, MJCF ``<body>``), its moving
joints (URDF joints other than ``fixed``, MJCF ``<joint>`` and ``<freejoint>``, ``<replicate>``
counts applied) and its depth (links from the root to the deepest one), MJCF ``<include>``
files with it; past a limit it raises :class:`~gproj_qp.errors.ModelError` naming the figure
and the limit. Mesh files are not counted.

The limits (:data:`DEFAULT_LIMITS`) are far above any real robot's (the G1: 29 joints, 43
links, depth 13). Raise them per call (``Robot.from_file(path, limits={"joints": 400})``)
or for a process with the environment variable :data:`LIMITS_ENV`
(``GPROJ_QP_MODEL_LIMITS="joints=400,links=1000"``).
"""

from __future__ import annotations

import dataclasses
import io
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ModelError

__all__ = [
    "DEFAULT_LIMITS",
    "LIMITS_ENV",
    "MAX_DEPTH",
    "MAX_JOINTS",
    "MAX_LINKS",
    "MAX_MODEL_BYTES",
    "ModelLimits",
    "ModelSize",
    "model_limits",
    "size_model_file",
]

#: [bytes] of XML: the model file and its MJCF includes (meshes are not counted)
MAX_MODEL_BYTES = 5_000_000
#: URDF links or MJCF bodies
MAX_LINKS = 500
#: moving joints (a free joint is one); Pinocchio's Data grows with their cube
MAX_JOINTS = 200
#: links from the root to the deepest one (a chain's length)
MAX_DEPTH = 200
#: the environment variable that raises the limits: ``"bytes=2e7,links=1000,joints=400,depth=400"``
LIMITS_ENV = "GPROJ_QP_MODEL_LIMITS"
_MAX_INCLUDES = 100  # MJCF files included, all levels together
_XML_NESTING_MARGIN = 64  # XML levels allowed beyond the depth limit (MJCF: frames, replicates...)


@dataclass(frozen=True)
class ModelLimits:
    """The largest model file accepted (see the module)."""

    bytes: int = MAX_MODEL_BYTES
    links: int = MAX_LINKS
    joints: int = MAX_JOINTS
    depth: int = MAX_DEPTH


DEFAULT_LIMITS = ModelLimits()
_FIELDS = tuple(f.name for f in dataclasses.fields(ModelLimits))


@dataclass(frozen=True)
class ModelSize:
    """What :func:`size_model_file` measured."""

    bytes: int
    links: int
    joints: int
    depth: int
    files: int


def _whole(value: Any, what: str) -> int:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if isinstance(value, bool) or not (x >= 1.0 and x < 1e15 and x == int(x)):
        raise ModelError(f"{what} must be a whole number >= 1, got {value!r}")
    return int(x)


def model_limits(limits: ModelLimits | Mapping[str, Any] | None = None) -> ModelLimits:
    """The limits in force: :data:`DEFAULT_LIMITS`, raised by :data:`LIMITS_ENV`, then by
    ``limits`` (a :class:`ModelLimits` or a mapping of some of its fields)."""
    values = dataclasses.asdict(DEFAULT_LIMITS)
    env = os.environ.get(LIMITS_ENV, "").strip()
    if env:
        for item in env.split(","):
            key, sep, text = item.partition("=")
            key = key.strip()
            if not sep or key not in _FIELDS:
                raise ModelError(
                    f"{LIMITS_ENV}={env!r}: each item must be <limit>=<number> with <limit> one of {list(_FIELDS)}"
                    f", got {item.strip()!r}"
                )
            values[key] = _whole(text.strip(), f"{LIMITS_ENV} {key}")
    if isinstance(limits, ModelLimits):
        return limits
    if limits is not None:
        if not isinstance(limits, Mapping) or set(limits) - set(_FIELDS):
            raise ModelError(f"limits must be a ModelLimits or a mapping of {list(_FIELDS)}, got {limits!r}")
        for key, v in limits.items():
            values[key] = _whole(v, f"limits[{key!r}]")
    return ModelLimits(**values)


class _Count:
    def __init__(self, path: Path, limits: ModelLimits) -> None:
        self.path = path
        self.limits = limits
        self.bytes = 0
        self.links = 0
        self.joints = 0
        self.depth = 0
        self.files: list[Path] = []

    def fail(self, what: str, value: int, limit: int, key: str) -> ModelError:
        return ModelError(
            f"{self.path}: {what.format(f'{value:,}')}, more than the limit of {limit:,}; a real robot is far "
            f"smaller (the G1: 29 joints, 43 links, depth 13). To load it anyway, raise the limit: "
            f'limits={{"{key}": {value}}} (Robot.from_file/from_urdf/from_mjcf) or {LIMITS_ENV}="{key}={value}"'
        )

    def add_file(self, path: Path) -> None:
        if len(self.files) >= _MAX_INCLUDES:
            raise ModelError(f"{self.path}: more than {_MAX_INCLUDES} files included (at {path})")
        try:
            size = path.stat().st_size
        except OSError as exc:
            raise ModelError(f"{self.path}: cannot read model file {path}: {exc}") from exc
        self.files.append(path)
        self.bytes += size
        if self.bytes > self.limits.bytes:
            raise self.fail("{} bytes of XML (the file and its includes)", self.bytes, self.limits.bytes, "bytes")

    def check(self) -> None:
        lim = self.limits
        if self.links > lim.links:
            raise self.fail("{} links (URDF links or MJCF bodies)", self.links, lim.links, "links")
        if self.joints > lim.joints:
            raise self.fail("{} moving joints", self.joints, lim.joints, "joints")
        if self.depth > lim.depth:
            raise self.fail("a depth of {} links from the root to the deepest one", self.depth, lim.depth, "depth")


def _events(path: Path, count: _Count):
    """(event, element, XML level) of a file, streamed; entity declarations refused."""
    with open(path, "rb") as fh:  # its size is checked: at most the byte limit
        head = fh.read()
    if b"<!ENTITY" in head:
        raise ModelError(f"{count.path}: {path.name} declares XML entities; a robot model must not (<!ENTITY ...>)")
    level = 0
    nesting = count.limits.depth + _XML_NESTING_MARGIN
    try:
        for event, elem in ET.iterparse(io.BytesIO(head), events=("start", "end")):
            if event == "start":
                level += 1
                if level > nesting:
                    raise ModelError(
                        f"{count.path}: {path.name} nests XML elements more than {nesting} levels deep "
                        f"(the depth limit {count.limits.depth} plus {_XML_NESTING_MARGIN})"
                    )
                yield event, elem, level
            else:
                yield event, elem, level
                level -= 1
                elem.clear()  # keep nothing: the file is only counted
    except ET.ParseError as exc:
        raise ModelError(f"{count.path}: {path.name} is not valid XML: {exc}") from exc


def _tag(elem: ET.Element) -> str:
    return elem.tag.rpartition("}")[2] if isinstance(elem.tag, str) else ""


def _size_urdf(path: Path, count: _Count) -> None:
    parent_of: dict[str, str] = {}
    joint: dict[str, Any] | None = None
    for event, elem, level in _events(path, count):
        tag = _tag(elem)
        if event == "start" and level == 2:
            if tag == "link":
                count.links += 1
            elif tag == "joint":
                joint = {"type": elem.get("type", ""), "parent": None, "child": None}
        elif event == "start" and level == 3 and joint is not None and tag in ("parent", "child"):
            joint[tag] = elem.get("link")
        elif event == "end" and level == 2 and tag == "joint" and joint is not None:
            if joint["type"] != "fixed":
                count.joints += 1
            if joint["parent"] and joint["child"]:
                parent_of[joint["child"]] = joint["parent"]
            joint = None
    depth: dict[str, int] = {}
    for link in parent_of:  # the chain's length, iteratively (a cycle counts once)
        chain = []
        node: str | None = link
        seen: set[str] = set()
        while node is not None and node not in depth and node not in seen:
            seen.add(node)
            chain.append(node)
            node = parent_of.get(node)
        d = depth.get(node, 0) if node is not None else 0
        for n in reversed(chain):
            d += 1
            depth[n] = d
    count.depth = max(depth.values(), default=1 if count.links else 0)


def _size_mjcf(path: Path, count: _Count, *, in_world: bool, body_depth: int, mult: int) -> None:
    world = 0  # open <worldbody> elements
    bodies = body_depth
    mults = [mult]
    for event, elem, _level in _events(path, count):
        tag = _tag(elem)
        inside = in_world or world > 0
        if event == "start":
            if tag == "worldbody":
                world += 1
            elif tag == "replicate" and inside:
                try:
                    n = max(1, int(elem.get("count", "1")))
                except ValueError:
                    n = 1
                mults.append(mults[-1] * n)
            elif tag == "body" and inside:
                bodies += 1
                count.links += mults[-1]
                count.depth = max(count.depth, bodies)
            elif tag in ("joint", "freejoint") and inside:
                count.joints += mults[-1]
            elif tag == "include":
                name = elem.get("file")
                if name:
                    sub = count.path.parent / name  # MuJoCo: relative to the main file's folder
                    count.add_file(sub)
                    _size_mjcf(sub, count, in_world=inside, body_depth=bodies, mult=mults[-1])
        else:
            if tag == "worldbody":
                world -= 1
            elif tag == "replicate" and inside and len(mults) > 1:
                mults.pop()
            elif tag == "body" and inside:
                bodies -= 1


def size_model_file(path: str | Path, limits: ModelLimits | Mapping[str, Any] | None = None) -> ModelSize:
    """Measure a URDF (``.urdf``) or MJCF file without building it; a
    :class:`~gproj_qp.errors.ModelError` past the limits (:func:`model_limits` of ``limits``)."""
    path = Path(path)
    count = _Count(path, model_limits(limits))
    count.add_file(path)  # the file's size first: a huge file is refused unread
    if path.suffix == ".urdf":
        _size_urdf(path, count)
    else:
        _size_mjcf(path, count, in_world=False, body_depth=0, mult=1)
    count.check()
    return ModelSize(count.bytes, count.links, count.joints, count.depth, len(count.files))
