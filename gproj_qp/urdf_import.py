"""A URDF made readable by Pinocchio and by MuJoCo's URDF importer alike.

:meth:`gproj_qp.robot.Robot.from_urdf` reads one URDF twice: Pinocchio builds the
controllers' model, MuJoCo's importer the plant. URDFs from the ecosystem (ROS packages,
``example-robot-data``) need a few things before both accept them, all done here, in
memory (nothing is written next to the user's files, nothing is cached or downloaded):

* **Mesh files** named ``package://<pkg>/<rest>`` are found in the folder of package
  ``<pkg>``, searched in this order: the folders given (``package_dirs=`` in Python,
  ``--package-dir DIR`` on the command line, repeatable), the side file's
  ``package_dirs = [...]`` (relative to the side file), the folders of the environment
  variable ``ROS_PACKAGE_PATH``, then upward from the URDF (a folder named ``<pkg>``, or
  whose ``package.xml`` names it, or that holds a folder ``<pkg>``). Each folder may hold
  the package's folder or be it. ``file://`` and relative names are relative to the URDF.
  A mesh that cannot be found is a :class:`~gproj_qp.errors.ModelError` that names the
  package, the folders searched and these four ways to point at it.
* **Meshes MuJoCo cannot decode** (COLLADA ``.dae``, ``.ply``, ASCII STL, an STL of more
  than 200,000 faces...) are read by ``trimesh`` (``pip install 'gproj-qp[meshes]'``:
  trimesh and pycollada) and handed to MuJoCo's spec as vertex and face arrays
  (:func:`load_meshes`). Without trimesh, such a mesh is dropped where the plant does not
  need it (a visual mesh, or a collision mesh of a fixed-base robot, whose plant has
  contacts off) with a note, and is an error where it does (a floating base's collision
  mesh), naming the file and the fix.
* **Sibling order**: Pinocchio numbers the children of a link by their joints' names,
  MuJoCo's importer in the file's order; the MuJoCo text gets its joints sorted when the
  two would differ.
* **Continuous joints** (unbounded revolute) are revolute joints without position limits
  in both models (Pinocchio would give them two coordinates, cos and sin).
* **Inertias** that MuJoCo refuses (not positive definite, or principal moments that
  break ``A + B >= C``, often on massless sensor links) are made physical, with the
  smallest raise of the principal moments, in the text both parsers read; a note names
  the links.
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._lazy import mujoco
from .errors import ModelError

__all__ = [
    "MESH_EXTRA",
    "PACKAGE_PATH_ENV",
    "PreparedUrdf",
    "find_package",
    "load_meshes",
    "prepare_urdf",
]

logger = logging.getLogger(__name__)

#: the environment variable of ROS's package folders (``os.pathsep``-separated)
PACKAGE_PATH_ENV = "ROS_PACKAGE_PATH"
#: the pip extra that reads meshes MuJoCo cannot
MESH_EXTRA = "pip install 'gproj-qp[meshes]' (trimesh and pycollada)"
_MUJOCO_SUFFIXES = (".stl", ".obj", ".msh")
_TRIMESH_SUFFIXES = (".dae", ".ply", ".off", ".glb", ".gltf", ".3mf", ".stl", ".obj")
_STL_MAX_FACES = 200_000  # MuJoCo's STL decoder refuses more
_MIN_MOMENT = 1e-15  # [kg m^2] MuJoCo's mjMINVAL: the smallest principal moment it accepts
_CONTINUOUS_RANGE = 1e6  # [rad] Pinocchio's range for a continuous joint (MuJoCo's is unlimited)


@dataclass
class PreparedUrdf:
    """The two texts of one URDF and what was done to them."""

    pinocchio_text: str
    mujoco_text: str
    notes: list[str] = field(default_factory=list)
    #: the continuous joints (unlimited in the plant)
    continuous: tuple[str, ...] = ()
    #: mesh files (absolute) -> the URDF element that uses them ("visual"/"collision" of link ...)
    meshes: dict[str, str] = field(default_factory=dict)


def _package_xml_name(folder: Path) -> str | None:
    manifest = folder / "package.xml"
    if not manifest.is_file():
        return None
    try:
        name = ET.parse(manifest).getroot().findtext("name")
    except (ET.ParseError, OSError):
        return None
    return name.strip() if name else None


def _env_dirs() -> tuple[Path, ...]:
    text = os.environ.get(PACKAGE_PATH_ENV, "")
    return tuple(Path(p).expanduser() for p in text.split(os.pathsep) if p.strip())


def find_package(pkg: str, urdf_path: Path, package_dirs: tuple[Path, ...] = ()) -> Path | None:
    """The folder of ROS package ``pkg``: in ``package_dirs`` (each holds the package's
    folder or is it), then ``ROS_PACKAGE_PATH``, then upward from ``urdf_path``; None if
    nowhere."""
    for root in (*package_dirs, *_env_dirs()):
        if (root / pkg).is_dir():
            return root / pkg
        if root.is_dir() and (root.name == pkg or _package_xml_name(root) == pkg):
            return root
    for folder in urdf_path.resolve().parents:
        if folder.name == pkg or _package_xml_name(folder) == pkg:
            return folder
        if (folder / pkg).is_dir():
            return folder / pkg
    return None


def _how_to_name(side_path: Path) -> str:
    return (
        "name the folder that holds it (or the package's folder itself) with --package-dir DIR (gproj-qp, "
        "repeatable), package_dirs=[DIR] (Robot.from_urdf, load_robot), the environment variable "
        f'{PACKAGE_PATH_ENV}=DIR, or package_dirs = ["DIR"] under [robot] in the side file {side_path}'
    )


def _resolve_mesh(name: str, urdf_path: Path, package_dirs: tuple[Path, ...], where: str) -> Path:
    """The absolute path of a URDF mesh file name (see the module)."""
    src = urdf_path.name
    side = urdf_path.with_suffix(".toml")
    if name.startswith("package://"):
        rel = name[len("package://") :].lstrip("/")  # package:///pkg/...: a stray slash
        pkg, _, rest = rel.partition("/")
        for root in package_dirs:  # a folder given may be the package itself, named otherwise
            for cand in (root / rel, root / rest):
                if cand.is_file():
                    return cand.resolve()
        folder = find_package(pkg, urdf_path, package_dirs)
        if folder is None:
            searched = [str(p) for p in (*package_dirs, *_env_dirs())]
            raise ModelError(
                f"{src}: cannot find package {pkg!r} of mesh {name!r} ({where}): not in the folders given "
                f"{searched or '(none)'}, {PACKAGE_PATH_ENV} or above the URDF; {_how_to_name(side)}"
            )
        cand = folder / rest
        if not cand.is_file():
            raise ModelError(
                f"{src}: mesh {name!r} ({where}) not found: package {pkg!r} is {folder}, which has no {rest!r}; "
                f"if another folder holds the right {pkg!r}, {_how_to_name(side)}"
            )
        return cand.resolve()
    if name.startswith("file://"):
        name = name[len("file://") :]
    p = Path(name)
    p = p if p.is_absolute() else urdf_path.parent / p
    if not p.is_file():
        raise ModelError(f"{src}: mesh file {p} ({where}) does not exist (relative names are relative to the URDF)")
    return p.resolve()


def _predicted_order(root: ET.Element, *, sort: bool) -> list[str]:
    """The moving joints in depth-first order from the root links, a link's children in
    the file's order of their joints (MuJoCo's importer) or by joint name (Pinocchio)."""
    children: dict[str, list[ET.Element]] = {}
    has_parent: set[str] = set()
    for j in root:
        parent, child = j.find("parent"), j.find("child")
        if j.tag != "joint" or parent is None or child is None:
            continue
        children.setdefault(parent.get("link", ""), []).append(j)
        has_parent.add(child.get("link", ""))
    roots = [e.get("name", "") for e in root if e.tag == "link" and e.get("name", "") not in has_parent]
    order: list[str] = []
    stack: list[tuple[str, ET.Element | None]] = [(r, None) for r in reversed(roots)]
    seen: set[str] = set()
    while stack:
        link, via = stack.pop()
        if link in seen:
            continue
        seen.add(link)
        if via is not None and via.get("type", "") != "fixed":
            order.append(via.get("name", ""))
        kids = children.get(link, [])
        if sort:
            kids = sorted(kids, key=lambda e: e.get("name", ""))
        for j in reversed(kids):
            child = j.find("child")
            stack.append((child.get("link", "") if child is not None else "", j))
    return order


def _physical_inertia(values: np.ndarray, mass: float = 0.0) -> tuple[np.ndarray, float] | None:
    """A physical inertia near ``values`` (ixx ixy ixz iyy iyz izz), and the largest raise
    of a principal moment; None if MuJoCo accepts it as it is. A point mass (``mass`` > 0,
    no inertia: the iCub's hips) gets a 2 mm ball's, ``mass * 1e-6``."""
    ixx, ixy, ixz, iyy, iyz, izz = values
    if not np.any(values):
        if mass > 0.0:  # MuJoCo refuses a moving body without inertia
            moment = max(1e-6 * mass, 100.0 * _MIN_MOMENT)  # above MuJoCo's floor (SO-101's 1e-9 kg frame)
            return np.array([moment, 0.0, 0.0, moment, 0.0, moment]), moment
        return None  # a massless link's (MuJoCo accepts no inertia at all)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    lam, vec = np.linalg.eigh(inertia)
    top = float(max(lam[2], 0.0))
    tol = 1e-12 * max(top, 1e-12)
    # MuJoCo's importer gives every URDF inertia as a full matrix: positive eigenvalues
    if lam[0] > _MIN_MOMENT and lam[0] + lam[1] >= lam[2] - tol:
        return None
    floor = max(1e-9 * top, 1e-12)
    new = np.maximum(lam, floor)
    gap = new[2] - new[0] - new[1]
    if gap > 0.0:
        new[:2] += 0.5 * gap * (1.0 + 1e-9) + 1e-15
    fixed = vec @ np.diag(new) @ vec.T
    return np.array([fixed[0, 0], fixed[0, 1], fixed[0, 2], fixed[1, 1], fixed[1, 2], fixed[2, 2]]), float(
        np.max(new - lam)
    )


def prepare_urdf(
    urdf_path: Path, text: str, *, package_dirs: tuple[Path, ...] = (), floating: bool = False
) -> PreparedUrdf:
    """The Pinocchio and MuJoCo texts of one URDF (see the module); ``package_dirs``
    are searched first for ``package://`` meshes."""
    src = urdf_path.name
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{src} is not valid XML: {exc}") from exc
    if root.tag != "robot":
        raise ModelError(f"{src}: a URDF's root element is <robot>, got <{root.tag}>")
    notes: list[str] = []
    meshes: dict[str, str] = {}
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for elem in link.findall(kind):
                for mesh in elem.iter("mesh"):
                    name = mesh.get("filename")
                    if not name:
                        continue
                    if kind == "visual" and not floating:
                        continue  # a fixed base's plant draws its collision geometry only
                    where = f"{kind} of link {link.get('name')!r}"
                    path = _resolve_mesh(name, urdf_path, package_dirs, where)
                    mesh.set("filename", str(path))
                    meshes.setdefault(str(path), where)
    # inertias MuJoCo refuses, made physical in both texts
    repaired: list[str] = []
    worst = 0.0
    for link in root.iter("link"):
        inertia = link.find("inertial/inertia")
        if inertia is None:
            continue
        try:
            values = np.array([float(inertia.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")])
        except ValueError as exc:
            raise ModelError(f"{src}: link {link.get('name')!r}: inertia values must be numbers: {exc}") from exc
        if not np.all(np.isfinite(values)):
            raise ModelError(f"{src}: link {link.get('name')!r}: inertia values must be finite, got {values.tolist()}")
        mass_el = link.find("inertial/mass")
        try:
            mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
        except ValueError as exc:
            raise ModelError(f"{src}: link {link.get('name')!r}: mass must be a number: {exc}") from exc
        fix = _physical_inertia(values, mass)
        if fix is None:
            continue
        for k, v in zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), fix[0]):
            inertia.set(k, repr(float(v)))
        repaired.append(str(link.get("name")))
        worst = max(worst, fix[1])
    if repaired:
        notes.append(
            f"inertias of links {repaired} were not physical (MuJoCo refuses them: not positive definite, or "
            f"principal moments breaking A + B >= C): principal moments raised by at most {worst:.3g} kg m^2, "
            "in both models"
        )
    # continuous joints: revolute without position limits (Pinocchio's text; MuJoCo's hinge is unlimited)
    continuous = tuple(str(j.get("name")) for j in root if j.tag == "joint" and j.get("type") == "continuous")
    mj_root = ET.fromstring(ET.tostring(root, encoding="unicode"))  # a copy, before the Pinocchio-only changes
    for j in root:
        if j.tag == "joint" and j.get("type") == "continuous":
            j.set("type", "revolute")
            limit = j.find("limit")
            if limit is None:
                limit = ET.SubElement(j, "limit")
            limit.set("lower", repr(-_CONTINUOUS_RANGE))
            limit.set("upper", repr(_CONTINUOUS_RANGE))
    if continuous:
        notes.append(f"continuous joints {list(continuous)}: revolute, without position limits")
    # MuJoCo numbers siblings in the file's order, Pinocchio by joint name
    if _predicted_order(mj_root, sort=False) != _predicted_order(mj_root, sort=True):
        joints = [e for e in mj_root if e.tag == "joint"]
        for j in joints:
            mj_root.remove(j)
        for j in sorted(joints, key=lambda e: e.get("name", "")):
            mj_root.append(j)
    for old in mj_root.findall("mujoco"):
        mj_root.remove(old)
    mj_tag = ET.Element("mujoco")
    ET.SubElement(
        mj_tag,
        "compiler",
        strippath="false",
        discardvisual="false" if floating else "true",
        fusestatic="false",
        balanceinertia="false",
        inertiafromgeom="false",
    )  # fmt: skip: a link without <inertial> is massless in both (MuJoCo would give it its geoms' mass)
    mj_root.insert(0, mj_tag)
    return PreparedUrdf(
        ET.tostring(root, encoding="unicode"),
        ET.tostring(mj_root, encoding="unicode"),
        notes,
        continuous,
        meshes,
    )


def _mujoco_reads(path: Path) -> str | None:
    """None if MuJoCo's own decoders read the mesh file, else why not."""
    suffix = path.suffix.lower()
    if suffix not in _MUJOCO_SUFFIXES:
        return f"MuJoCo has no decoder for {suffix or 'files without a suffix'}"
    if suffix == ".stl":
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(84)
        faces = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
        if faces < 0 or size != 84 + 50 * faces:
            return "an ASCII STL (MuJoCo reads binary STL only)"
        if faces > _STL_MAX_FACES:
            return f"an STL of {faces:,} faces (MuJoCo reads at most {_STL_MAX_FACES:,})"
    return None


def _trimesh_available() -> str | None:
    """None if trimesh (and pycollada, for COLLADA) can be imported, else what is missing."""
    try:
        import trimesh  # noqa: F401
    except ImportError:
        return "trimesh is not installed"
    return None


def _read_with_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if path.suffix.lower() == ".dae":
        try:
            import collada  # noqa: F401
        except ImportError as exc:
            raise ModelError(f"reading the COLLADA mesh {path} needs pycollada: {MESH_EXTRA}") from exc
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds; each is a file it cannot read
        raise ModelError(f"trimesh cannot read the mesh {path}: {exc}") from exc
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if verts.shape[0] < 4 or faces.shape[0] < 1:
        raise ModelError(f"the mesh {path} holds no triangles ({verts.shape[0]} vertices, {faces.shape[0]} faces)")
    return verts, faces


def _drop(spec: Any, mesh: Any) -> None:
    """Delete a mesh of the spec and the geoms that use it."""
    for geom in list(spec.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.meshname == mesh.name:
            spec.delete(geom)
    spec.delete(mesh)


def load_meshes(spec: Any, prepared: PreparedUrdf, source: str, *, floating: bool, notes: list[str]) -> None:
    """Hand MuJoCo's spec the meshes its decoders cannot read, as vertex and face arrays
    (read by trimesh), or drop them where the plant does not need them (see the module)."""
    converted: dict[str, list[str]] = {}
    dropped: list[str] = []
    unreadable: list[tuple[str, str]] = []  # (file, why): read by nothing, and not needed
    for mesh in list(spec.meshes):
        path = Path(mesh.file)
        if not mesh.file or not path.is_absolute():
            continue
        why = _mujoco_reads(path)
        if why is None:
            continue
        where = prepared.meshes.get(str(path), "")
        missing = _trimesh_available()
        if missing is None:
            if path.suffix.lower() not in _TRIMESH_SUFFIXES:
                raise ModelError(
                    f"{source}: mesh {path} ({where}) cannot be read: {why}, nor by trimesh; convert it to STL or "
                    "OBJ (trimesh, Blender, MeshLab) and point the URDF at the new file"
                    + ("" if floating else ", or delete its <collision> element (a fixed base needs no collision)")
                )
            try:
                verts, faces = _read_with_trimesh(path)
            except ModelError as exc:  # a broken file (anymal_foot.dae: its scene instances nothing)
                if floating and where.startswith("collision"):
                    raise ModelError(
                        f"{source}: the collision mesh {path} ({where}) of a floating-base robot: {exc}"
                    ) from exc
                _drop(spec, mesh)
                unreadable.append((path.name, str(exc)))
                continue
            mesh.file = ""
            mesh.uservert = verts.ravel().tolist()
            mesh.userface = faces.ravel().tolist()
            converted.setdefault(why, []).append(path.name)
            continue
        needed = floating and where.startswith("collision")
        if needed:
            raise ModelError(
                f"{source}: the collision mesh {path} ({where}) of a floating-base robot cannot be read: {why}, "
                f"and {missing}; {MESH_EXTRA} to convert it at load"
            )
        _drop(spec, mesh)
        dropped.append(path.name)
    for why, names in converted.items():
        shown = ", ".join(sorted(set(names))[:6]) + (", ..." if len(set(names)) > 6 else "")
        notes.append(f"{len(names)} meshes read by trimesh at load, in memory ({why}: {shown})")
    if unreadable:
        names = sorted({n for n, _ in unreadable})
        notes.append(
            f"{len(unreadable)} meshes nothing could read dropped ({', '.join(names[:6])}"
            + (", ..." if len(names) > 6 else "")
            + "): "
            + ("visual only" if floating else "a fixed base's plant has contacts off and needs none")
            + f"; the first: {unreadable[0][1]}"
        )
    if dropped:
        shown = ", ".join(sorted(set(dropped))[:6]) + (", ..." if len(set(dropped)) > 6 else "")
        notes.append(
            f"{len(dropped)} meshes MuJoCo cannot decode dropped ({shown}): "
            + ("visual only" if floating else "a fixed base's plant has contacts off and needs none")
            + f"; {MESH_EXTRA} to see them"
        )
