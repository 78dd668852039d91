"""Convert robot descriptions of the ``example-robot-data`` package into ``robots/<name>/``.

A development-time tool: the package (``pip install example-robot-data``, about 400 MB)
is not a dependency of gproj_qp; the converted files are committed. For each robot:

* the URDF is copied with its kinematics, inertials and limits untouched; visual meshes
  (COLLADA, several MB) are dropped and each link keeps its collision mesh (a light STL)
  as its only geometry, referenced relative to the URDF (``meshes/<file>.stl``);
* joints listed in ``fix`` (gripper fingers) become fixed joints, a root link ``world``
  and the joint to it are removed (the root is then the robot's base), and ROS-only
  elements (``gazebo``, ``transmission``) are dropped;
* floating-base robots (the G1 humanoid, the Go2 quadruped) keep their looks instead: the
  visual meshes decimated by vertex clustering (G1) or the convex collision meshes (Go2,
  whose visuals are COLLADA) become the visuals, and the only collision geometry left is
  the feet's (the G1's four 5 mm spheres per sole, a 22 mm sphere per Go2 foot), the one
  thing a standing robot touches; massless sole frames are added where the contacts are;
* a side file ``<name>.toml`` gives what a URDF cannot hold: the home posture, the plant
  step and the plant's joint damping, and for floating-base robots the base pose standing
  on the floor and the feet's contact parameters (see :mod:`gproj_qp.robot`);
* the licence and a ``NOTICE.md`` (upstream, licence, the changes made) are written.

Usage (from the repository root)::

    pip download example-robot-data==6.0.0 --no-deps -d /tmp/erd && unzip -q /tmp/erd/*.whl -d /tmp/erd/x
    python robots/convert_example_robot_data.py /tmp/erd/x/cmeel.prefix/share/example-robot-data

then ``gproj-qp check-robot robots/panda/panda.urdf`` checks the result.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ERD_VERSION = "6.0.0"

#: what to convert: source paths inside example-robot-data/robots, and what to change
ROBOTS = {
    "panda": {
        "folder": "panda_description",
        "urdf": "urdf/panda.urdf",
        "license_file": "LICENSE",
        "license": "Apache-2.0",
        "upstream": "https://github.com/frankaemika/franka_ros/tree/noetic-devel/franka_description",
        "fix": ["panda_finger_joint1", "panda_finger_joint2"],
        "description": "Franka Emika Panda, 7 joints, hand with fixed fingers (example-robot-data, Apache-2.0)",
        # the SRDF's "default" group state
        "home": [0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398],
        "timestep": 0.001,
        # the URDF's joint damping is 0.003 N m s/rad; the plant gets a viscous friction of
        # the order identified on the real arm's joints (Gaz et al., RA-L 2019: 0.04-0.2)
        "damping": [0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.05],
    },
    "ur5": {
        "folder": "ur_description",
        "urdf": "urdf/ur5_robot.urdf",
        "license_file": None,  # the upstream package declares "BSD" in its package.xml
        "license": "BSD (upstream ur_description package.xml); example-robot-data BSD-2-Clause",
        "upstream": "https://github.com/ros-industrial/universal_robot/tree/kinetic-devel/ur_description",
        "fix": [],
        "description": "Universal Robots UR5, 6 joints (example-robot-data, BSD)",
        # elbow up, wrist down, away from the shoulder and wrist singularities
        "home": [0.0, -1.2, 1.6, -1.97, -1.5708, 0.0],
        "timestep": 0.001,
        "damping": [0.5, 0.5, 0.5, 0.1, 0.1, 0.1],
    },
    "g1": {
        "folder": "g1_description",
        "urdf": "urdf/g1_29dof_rev_1_0.urdf",
        "license_file": None,
        "license": "BSD-3-Clause (upstream unitree_ros; example-robot-data BSD-2-Clause)",
        "upstream": "https://github.com/unitreerobotics/unitree_ros/tree/master/robots/g1_description",
        "fix": [],
        "description": "Unitree G1 humanoid, 29 joints, floating base (example-robot-data, BSD-3-Clause)",
        "floating": True,
        "visuals": "decimate",
        "decimate_cell": 0.008,  # [m] vertex-clustering cell of the visual meshes
        "keep_collision": "sphere",  # the URDF's 4 sole spheres per foot
        # knees bent, feet flat (hip pitch + knee + ankle pitch = 0), arms slightly out
        "home": {
            "left_hip_pitch_joint": -0.25,
            "left_knee_joint": 0.5,
            "left_ankle_pitch_joint": -0.25,
            "right_hip_pitch_joint": -0.25,
            "right_knee_joint": 0.5,
            "right_ankle_pitch_joint": -0.25,
            "left_shoulder_pitch_joint": 0.2,
            "left_shoulder_roll_joint": 0.25,
            "left_elbow_joint": 0.6,
            "right_shoulder_pitch_joint": 0.2,
            "right_shoulder_roll_joint": -0.25,
            "right_elbow_joint": 0.6,
        },
        "frames": {  # massless fixed links: name -> (parent link, xyz)
            "left_sole": ("left_ankle_roll_link", [0.035, 0.0, -0.035]),
            "right_sole": ("right_ankle_roll_link", [0.035, 0.0, -0.035]),
            "right_hand_point": ("right_rubber_hand", [0.05, 0.0, 0.0]),
            "left_hand_point": ("left_rubber_hand", [0.05, 0.0, 0.0]),
        },
        "timestep": 0.001,
        "damping": 0.1,
        "armature": 0.01,
        "contact": {"solref": [0.005, 1.0], "solimp": [0.9, 0.95, 0.001, 0.5, 2.0], "friction": 1.0},
    },
    "go2": {
        "folder": "go2_description",
        "urdf": "urdf/go2.urdf",
        "license_file": None,
        "license": "MPL-2.0 (upstream unitree_ros; example-robot-data BSD-2-Clause)",
        "upstream": "https://github.com/unitreerobotics/unitree_ros/tree/master/robots/go2_description",
        "fix": [],
        "description": "Unitree Go2 quadruped, 12 joints, floating base (example-robot-data, MPL-2.0)",
        "floating": True,
        "visuals": "collision",  # the visuals are COLLADA: show the convex collision meshes
        "foot_spheres": {"FL_foot": 0.022, "FR_foot": 0.022, "RL_foot": 0.022, "RR_foot": 0.022},
        # the SRDF's "standing" group state
        "home": {
            "FL_hip_joint": 0.068,
            "FL_thigh_joint": 0.785,
            "FL_calf_joint": -1.44,
            "FR_hip_joint": -0.068,
            "FR_thigh_joint": 0.785,
            "FR_calf_joint": -1.44,
            "RL_hip_joint": 0.068,
            "RL_thigh_joint": 0.785,
            "RL_calf_joint": -1.44,
            "RR_hip_joint": -0.068,
            "RR_thigh_joint": 0.785,
            "RR_calf_joint": -1.44,
        },
        "frames": {},
        "timestep": 0.001,
        "damping": 0.1,
        "armature": 0.005,
        "contact": {"solref": [0.005, 1.0], "solimp": [0.9, 0.95, 0.001, 0.5, 2.0], "friction": 1.0},
    },
}


def read_stl(path: Path):
    """The triangles (k x 3 x 3) of a binary or ASCII STL file."""
    import struct

    import numpy as np

    b = path.read_bytes()
    n = struct.unpack("<I", b[80:84])[0] if len(b) >= 84 else 0
    if len(b) == 84 + 50 * n:
        rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
        return np.frombuffer(b[84:], dtype=rec, count=n)["v"].astype(float)
    rows = [line.split()[1:4] for line in b.decode(errors="ignore").splitlines() if line.strip().startswith("vertex")]
    return np.array(rows, dtype=float).reshape(-1, 3, 3)


def decimate(tris, cell: float):
    """Vertex clustering: vertices merged per cubic cell of ``cell`` [m] (the cell's mean),
    degenerate and duplicate triangles dropped. Returns (vertices, faces)."""
    import numpy as np

    v = tris.reshape(-1, 3)
    _, inv = np.unique(np.floor(v / cell).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    count = np.bincount(inv)
    verts = np.stack([np.bincount(inv, weights=v[:, k]) / count for k in range(3)], axis=1)
    f = inv.reshape(-1, 3)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return verts, f[np.sort(first)]


def write_stl(path: Path, verts, faces) -> None:
    """A binary STL of the triangles ``verts[faces]`` (normals from the winding)."""
    import numpy as np

    t = verts[faces].astype(np.float32)
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
    rec = np.zeros(len(t), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"], rec["v"] = nrm, t
    path.write_bytes(b"gproj_qp decimated mesh".ljust(80, b" ") + np.uint32(len(t)).tobytes() + rec.tobytes())


def _fmt(v: list[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def _floating_home(urdf_text: str, spec: dict) -> tuple[list[float], float]:
    """The home posture in the model's joint order, and the base height at which the lowest
    collision sphere of the feet touches z = 0 (base at the origin, upright)."""
    import numpy as np
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf_text, pin.JointModelFreeFlyer())
    names = list(model.names)[2:]
    unknown = sorted(set(spec["home"]) - set(names))
    if unknown:
        raise SystemExit(f"home names unknown joints {unknown}")
    home = [float(spec["home"].get(n, 0.0)) for n in names]
    geom = pin.buildGeomFromUrdfString(model, urdf_text, pin.GeometryType.COLLISION)
    data, gdata = model.createData(), geom.createData()
    q = pin.neutral(model)
    q[7:] = home
    pin.updateGeometryPlacements(model, data, geom, gdata, q)
    lowest = min(
        float(gdata.oMg[k].translation[2]) - float(go.geometry.radius)
        for k, go in enumerate(geom.geometryObjects)
        if hasattr(go.geometry, "radius") and not hasattr(go.geometry, "halfLength")
    )
    return home, float(np.round(-lowest, 6))


def convert(erd: Path, name: str, out_root: Path) -> Path:
    spec = ROBOTS[name]
    src = erd / "robots" / spec["folder"]
    urdf_path = src / spec["urdf"]
    if not urdf_path.is_file():
        raise SystemExit(f"{urdf_path} not found: give the example-robot-data share folder")
    out = out_root / name
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    tree = ET.parse(urdf_path)
    root = tree.getroot()
    changes: list[str] = []
    for tag in ("gazebo", "transmission"):
        for el in root.findall(tag):
            root.remove(el)
    changes.append("dropped the ROS-only <gazebo> and <transmission> elements")
    links = {link.get("name"): link for link in root.findall("link")}
    if "world" in links:
        root.remove(links["world"])
        for j in root.findall("joint"):
            if j.find("parent") is not None and j.find("parent").get("link") == "world":  # type: ignore[union-attr]
                root.remove(j)
        changes.append("removed the root link 'world' and its fixed joint (the base is the root)")

    def source_mesh(fname: str) -> Path:
        rel = re.sub(r"^package://example-robot-data/robots/", "", fname)
        path = erd / "robots" / rel
        if not path.is_file():
            raise SystemExit(f"mesh {fname} not found at {path}")
        return path

    used: dict[str, Path] = {}

    def ship(path: Path) -> str:
        target = path.stem + ".stl"
        if target in used and used[target] != path:
            target = f"{path.parent.parent.name}_{target}"
        used[target] = path
        return f"meshes/{target}"

    mode = spec.get("visuals", "none")
    for link in root.findall("link"):
        visuals, collisions = link.findall("visual"), link.findall("collision")
        for el in visuals + collisions:
            link.remove(el)
        if mode == "decimate":  # the visual meshes, decimated, as the looks
            for vis in visuals:
                mesh = vis.find("geometry/mesh")
                if mesh is not None:
                    mesh.set("filename", ship(source_mesh(mesh.get("filename", ""))))
                link.append(vis)
        elif mode == "collision":  # the collision meshes as the looks
            for col in collisions:
                mesh = col.find("geometry/mesh")
                if mesh is None:
                    continue
                mesh.set("filename", ship(source_mesh(mesh.get("filename", ""))))
                col.tag = "visual"
                link.append(col)
        if not spec.get("floating"):  # an arm: each link shows its collision mesh (contacts off)
            for col in collisions:
                mesh = col.find("geometry/mesh")
                if mesh is not None:
                    mesh.set("filename", ship(source_mesh(mesh.get("filename", ""))))
                link.append(col)
        elif spec.get("keep_collision") == "sphere":  # only the feet's spheres touch the floor
            for col in collisions:
                if col.find("geometry/sphere") is not None:
                    link.append(col)
        radius = spec.get("foot_spheres", {}).get(link.get("name"))
        if radius:
            col = ET.SubElement(link, "collision")
            ET.SubElement(ET.SubElement(col, "geometry"), "sphere", radius=repr(radius))
    if spec.get("floating"):
        what = {
            "decimate": "the visual meshes decimated by vertex clustering",
            "collision": "the convex collision meshes",
        }
        changes.append(
            f"the looks are {what[mode]}; the only collision geometry is the feet's (contact with the floor)"
        )
    else:
        changes.append("dropped the visual (COLLADA) meshes; each link shows its collision mesh")
    for fname, (parent, xyz) in spec.get("frames", {}).items():
        ET.SubElement(root, "link", name=fname)
        j = ET.SubElement(root, "joint", name=f"{fname}_joint", type="fixed")
        ET.SubElement(j, "origin", xyz=" ".join(repr(float(x)) for x in xyz), rpy="0 0 0")
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=fname)
    if spec.get("frames"):
        changes.append(f"added the massless frames {sorted(spec['frames'])}")
    for j in root.findall("joint"):
        if j.get("name") in spec["fix"]:
            j.set("type", "fixed")
            for tag in ("limit", "mimic", "dynamics", "axis", "safety_controller"):
                for el in j.findall(tag):
                    j.remove(el)
    if spec["fix"]:
        changes.append(f"made the joints {spec['fix']} fixed (the controller drives the arm)")
    for target, path in used.items():
        if mode == "decimate":
            verts, faces = decimate(read_stl(path), spec["decimate_cell"])
            write_stl(out / "meshes" / target, verts, faces)
        else:
            shutil.copyfile(path, out / "meshes" / target)
    ET.indent(tree, space="  ")
    header = (
        f"<!-- Converted by robots/convert_example_robot_data.py from example-robot-data {ERD_VERSION}, "
        f"robots/{spec['folder']}/{spec['urdf']}. Upstream: {spec['upstream']} ({spec['license']}). "
        "Changes: " + "; ".join(changes) + ". -->\n"
    )
    text = '<?xml version="1.0"?>\n' + header + ET.tostring(root, encoding="unicode") + "\n"
    (out / f"{name}.urdf").write_text(text)
    side = [
        "# What the URDF cannot hold (see gproj_qp/robot.py); written by robots/convert_example_robot_data.py",
        "[robot]",
        f'description = "{spec["description"]}"',
    ]
    if spec.get("floating"):
        home, base_z = _floating_home(text, spec)
        side += [
            "floating_base = true",
            f"home = {_fmt(home)}  # [rad], the actuated joints in the model's order",
            f"base_position = [0.0, 0.0, {base_z!r}]  # [m]: the lowest foot sphere touches z = 0",
            "base_quaternion_wxyz = [1.0, 0.0, 0.0, 0.0]",
            f"timestep = {spec['timestep']}  # [s] plant step",
            f"damping = {spec['damping']}  # [N m s/rad] plant joint damping",
            f"armature = {spec['armature']}  # [kg m^2] reflected rotor inertia of the plant and the model",
            "",
            "[robot.contact]  # the feet's contact with the floor, in the MuJoCo plant",
            f"solref = {_fmt(spec['contact']['solref'])}",
            f"solimp = {_fmt(spec['contact']['solimp'])}",
            f"friction = {spec['contact']['friction']}",
        ]
        changes_side = "the home posture and base pose, the plant step, joint damping and armature, the feet's contact"
    else:
        side += [
            f"home = {_fmt(spec['home'])}          # [rad]",
            f"timestep = {spec['timestep']}                                # [s] plant step",
            f"damping = {_fmt(spec['damping'])}   # [N m s/rad] plant joint damping",
        ]
        changes_side = "the home posture, the plant step and the plant's joint damping"
    (out / f"{name}.toml").write_text("\n".join(side) + "\n")
    if spec["license_file"]:
        shutil.copyfile(src / spec["license_file"], out / "LICENSE")
    erd_license = erd.parent.parent.parent / f"example_robot_data-{ERD_VERSION}.dist-info" / "licenses" / "LICENSE"
    if erd_license.is_file():
        shutil.copyfile(erd_license, out / "LICENSE.example-robot-data")
    notice = [
        f"# {name}",
        "",
        f"{spec['description']}.",
        "",
        f"* Source: the `example-robot-data` package {ERD_VERSION} (https://github.com/Gepetto/example-robot-data),",
        f"  `robots/{spec['folder']}/{spec['urdf']}` and its meshes.",
        f"* Upstream: {spec['upstream']}.",
        f"* Licence: {spec['license']}"
        + (" (`LICENSE`)" if spec["license_file"] else "")
        + "; example-robot-data's own licence is in `LICENSE.example-robot-data`.",
        "* Changes made by `robots/convert_example_robot_data.py`: " + "; ".join(changes) + ".",
        f"* `{name}.toml` (written by the converter): {changes_side}.",
        "",
    ]
    (out / "NOTICE.md").write_text("\n".join(notice))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("erd", type=Path, help="the share/example-robot-data folder of the unpacked wheel")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent, help="robots folder")
    ap.add_argument("--robot", choices=sorted(ROBOTS), action="append", help="only these (default all)")
    args = ap.parse_args(argv)
    for name in args.robot or sorted(ROBOTS):
        print(f"wrote {convert(args.erd, name, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
