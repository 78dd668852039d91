"""Convert robot descriptions of the ``example-robot-data`` package into ``robots/<name>/``.

A development-time tool: the package (``pip install example-robot-data``, about 400 MB)
is not a dependency of gproj_qp; the converted files are committed. For each robot:

* the URDF is copied with its kinematics, inertials and limits untouched; visual meshes
  (COLLADA, several MB) are dropped and each link keeps its collision mesh (a light STL)
  as its only geometry, referenced relative to the URDF (``meshes/<file>.stl``);
* joints listed in ``fix`` (gripper fingers) become fixed joints, a root link ``world``
  and the joint to it are removed (the root is then the robot's base), and ROS-only
  elements (``gazebo``, ``transmission``) are dropped;
* a side file ``<name>.toml`` gives what a URDF cannot hold: the home posture, the plant
  step and the plant's joint damping (see :mod:`gproj_qp.robot`);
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
}


def _fmt(v: list[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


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
    used: dict[str, Path] = {}
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for col in link.findall("collision"):
            mesh = col.find("geometry/mesh")
            if mesh is None:
                continue
            fname = mesh.get("filename", "")
            rel = re.sub(r"^package://example-robot-data/robots/", "", fname)
            path = erd / "robots" / rel
            if not path.is_file():
                raise SystemExit(f"mesh {fname} not found at {path}")
            target = path.name
            if target in used and used[target] != path:
                target = f"{path.parent.parent.name}_{path.name}"
            used[target] = path
            mesh.set("filename", f"meshes/{target}")
    changes.append("dropped the visual (COLLADA) meshes; each link shows its collision mesh")
    for j in root.findall("joint"):
        if j.get("name") in spec["fix"]:
            j.set("type", "fixed")
            for tag in ("limit", "mimic", "dynamics", "axis", "safety_controller"):
                for el in j.findall(tag):
                    j.remove(el)
    if spec["fix"]:
        changes.append(f"made the joints {spec['fix']} fixed (the controller drives the arm)")
    for target, path in used.items():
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
        f"home = {_fmt(spec['home'])}          # [rad]",
        f"timestep = {spec['timestep']}                                # [s] plant step",
        f"damping = {_fmt(spec['damping'])}   # [N m s/rad] plant joint damping",
    ]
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
        f"  `robots/{spec['folder']}/{spec['urdf']}` and its collision meshes.",
        f"* Upstream: {spec['upstream']}.",
        f"* Licence: {spec['license']}"
        + (" (`LICENSE`)" if spec["license_file"] else "")
        + "; example-robot-data's own licence is in `LICENSE.example-robot-data`.",
        "* Changes made by `robots/convert_example_robot_data.py`: " + "; ".join(changes) + ".",
        f"* `{name}.toml` (written by the converter): the home posture, the plant step and the plant's joint damping.",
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
