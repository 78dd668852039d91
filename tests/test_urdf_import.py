"""URDFs as the ecosystem ships them: package:// meshes found (given folders, the side file,
ROS_PACKAGE_PATH, upward), meshes MuJoCo cannot decode (COLLADA, ASCII STL) read at load,
siblings in Pinocchio's order, continuous joints, inertias MuJoCo refuses, links without
<inertial>, and a floating base placed on the floor from its feet."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

import gproj_qp as g
from gproj_qp import urdf_import

_ARM = """<robot name="arm">
  <link name="base"/>
  <joint name="j1" type="{j1_type}"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="7" velocity="3"/></joint>
  <link name="l1"><inertial><origin xyz="0.1 0 0"/><mass value="1"/>
    <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><mesh filename="{mesh}"/></geometry></collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="5" velocity="4"/></joint>
  <link name="l2"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial></link>
</robot>"""


def _arm(folder: Path, mesh: str, *, j1_type: str = "revolute", ixx: str = "0.01", name: str = "arm") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.urdf"
    p.write_text(_ARM.format(mesh=mesh, j1_type=j1_type, ixx=ixx))
    return p


def _box(path: Path, kind: str = "stl") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.creation.box(extents=[0.2, 0.05, 0.05])
    mesh.apply_translation([0.1, 0.0, 0.0])
    if kind == "ascii":
        path.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
    else:
        path.write_bytes(mesh.export(file_type=kind))
    return path


@pytest.fixture(autouse=True)
def _no_ros_path(monkeypatch):
    monkeypatch.delenv(urdf_import.PACKAGE_PATH_ENV, raising=False)


# ------------------------------------------------------------------ package:// meshes
def test_a_package_is_found_in_the_folders_given_the_side_file_the_environment_and_upward(tmp_path, monkeypatch):
    _box(tmp_path / "share" / "my_pkg" / "meshes" / "l1.stl")
    urdf = _arm(tmp_path / "robots", "package://my_pkg/meshes/l1.stl")
    with pytest.raises(g.ModelError) as err:
        g.Robot.from_urdf(urdf)
    msg = str(err.value)
    assert "cannot find package 'my_pkg' of mesh 'package://my_pkg/meshes/l1.stl' (collision of link 'l1')" in msg
    fixes = ("--package-dir DIR", "package_dirs=[DIR]", "ROS_PACKAGE_PATH=DIR", 'package_dirs = ["DIR"] under [robot]')
    for fix in fixes:
        assert fix in msg
    assert str(urdf.with_suffix(".toml")) in msg
    # 1. the folder given (the one holding the package, or the package itself)
    assert g.Robot.from_urdf(urdf, package_dirs=[tmp_path / "share"]).nv == 2
    assert g.Robot.from_urdf(urdf, package_dirs=tmp_path / "share" / "my_pkg").nv == 2
    # 2. the environment variable
    monkeypatch.setenv(urdf_import.PACKAGE_PATH_ENV, f"/nonexistent:{tmp_path / 'share'}")
    assert g.Robot.from_urdf(urdf).nv == 2
    monkeypatch.delenv(urdf_import.PACKAGE_PATH_ENV)
    # 3. the side file, relative to it
    urdf.with_suffix(".toml").write_text('[robot]\npackage_dirs = ["../share"]\n')
    assert g.Robot.from_urdf(urdf).nv == 2
    urdf.with_suffix(".toml").write_text("[robot]\npackage_dirs = 3\n")
    with pytest.raises(g.ModelError, match="package_dirs must be a list of folders"):
        g.Robot.from_urdf(urdf)
    urdf.with_suffix(".toml").unlink()
    # 4. upward from the URDF: a folder named like the package (a ROS package's urdf/ folder)
    inside = _arm(tmp_path / "share" / "my_pkg" / "urdf", "package://my_pkg/meshes/l1.stl")
    assert g.Robot.from_urdf(inside).nv == 2
    # ... or whose package.xml names it
    (tmp_path / "share" / "my_pkg").rename(tmp_path / "share" / "checkout")
    (tmp_path / "share" / "checkout" / "package.xml").write_text("<package><name>my_pkg</name></package>")
    assert g.Robot.from_urdf(tmp_path / "share" / "checkout" / "urdf" / "arm.urdf").nv == 2
    # a package found without the file
    (tmp_path / "share" / "checkout" / "meshes" / "l1.stl").unlink()
    with pytest.raises(g.ModelError, match=r"package 'my_pkg' is .*checkout, which has no 'meshes/l1.stl'"):
        g.Robot.from_urdf(tmp_path / "share" / "checkout" / "urdf" / "arm.urdf")


def test_a_missing_relative_mesh_is_named(tmp_path):
    urdf = _arm(tmp_path, "meshes/none.stl")
    with pytest.raises(g.ModelError, match=r"mesh file .*meshes/none.stl \(collision of link 'l1'\) does not exist"):
        g.Robot.from_urdf(urdf)


def test_a_stray_slash_after_package_is_accepted(tmp_path):
    _box(tmp_path / "my_pkg" / "meshes" / "l1.stl")
    urdf = _arm(tmp_path / "my_pkg" / "urdf", "package:///my_pkg/meshes/l1.stl")
    assert g.Robot.from_urdf(urdf).nv == 2


# ------------------------------------------------------------------ meshes MuJoCo cannot decode
@pytest.mark.parametrize(
    ("kind", "suffix", "why"), [("dae", ".dae", "no decoder for .dae"), ("ascii", ".stl", "ASCII")]
)
def test_meshes_mujoco_cannot_decode_are_read_by_trimesh_in_memory(tmp_path, kind, suffix, why):
    mesh = _box(tmp_path / "meshes" / f"l1{suffix}", kind)
    before = {p.name for p in tmp_path.rglob("*")}
    r = g.Robot.from_urdf(_arm(tmp_path, f"meshes/l1{suffix}"))
    assert {p.name for p in tmp_path.rglob("*")} - before == {"arm.urdf"}  # nothing written but the test's URDF
    note = next(n for n in r.notes if "read by trimesh" in n)
    assert why in note and mesh.name in note
    m = r.mj_model
    geoms = [k for k in range(m.ngeom) if m.geom_type[k] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(geoms) == 1
    vert = m.mesh_vert[m.mesh_vertadr[0] : m.mesh_vertadr[0] + m.mesh_vertnum[0]]
    extent = vert.max(axis=0) - vert.min(axis=0)  # the box's (MuJoCo centres the mesh)
    np.testing.assert_allclose(np.sort(extent), [0.05, 0.05, 0.2], atol=1e-9)


def test_without_trimesh_a_fixed_base_drops_what_it_cannot_read_and_a_floating_base_says_how(tmp_path, monkeypatch):
    _box(tmp_path / "meshes" / "l1.dae", "dae")
    urdf = _arm(tmp_path, "meshes/l1.dae")
    monkeypatch.setattr(urdf_import, "_trimesh_available", lambda: "trimesh is not installed")
    r = g.Robot.from_urdf(urdf)
    note = next(n for n in r.notes if "dropped" in n)
    assert "l1.dae" in note and "fixed base" in note and "gproj-qp[meshes]" in note
    assert not any(r.mj_model.geom_type[k] == mujoco.mjtGeom.mjGEOM_MESH for k in range(r.mj_model.ngeom))
    with pytest.raises(g.ModelError) as err:
        g.Robot.from_urdf(urdf, floating_base=True)
    msg = str(err.value)
    assert "collision mesh" in msg and "l1.dae" in msg and "(collision of link 'l1')" in msg
    assert "trimesh is not installed" in msg and "pip install 'gproj-qp[meshes]'" in msg


def test_a_mesh_nothing_can_read_is_a_model_error_naming_the_file_and_the_fix(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "l1.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    with pytest.raises(g.ModelError) as err:
        g.Robot.from_urdf(_arm(tmp_path, "meshes/l1.fbx"))
    msg = str(err.value)
    assert "l1.fbx" in msg and "(collision of link 'l1')" in msg and "no decoder for .fbx" in msg
    assert "convert it to STL or OBJ" in msg and "delete its <collision> element" in msg


def test_a_broken_collada_file_is_dropped_where_not_needed_else_a_model_error(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "l1.dae").write_text("<COLLADA>not a mesh</COLLADA>")
    robot = g.Robot.from_urdf(_arm(tmp_path, "meshes/l1.dae"))  # a fixed base's collision: not needed
    note = next(n for n in robot.notes if "nothing could read dropped" in n)
    assert "(l1.dae)" in note and "a fixed base's plant has contacts off" in note
    assert re.search(r"trimesh cannot read the mesh .*l1.dae|holds no triangles", note)
    with pytest.raises(g.ModelError, match=r"the collision mesh .*l1.dae .* of a floating-base robot: "):
        g.Robot.from_urdf(_arm(tmp_path, "meshes/l1.dae"), floating_base=True)


# ------------------------------------------------------------------ what Pinocchio and MuJoCo read differently
_TREE = """<robot name="tree">
  <link name="base"><inertial><mass value="2"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
  </inertial></link>
  {joints}
  <link name="a"><inertial><origin xyz="0 0 -0.1"/><mass value="1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="b"><inertial><origin xyz="0 0 -0.1"/><mass value="0.7"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.03"/></geometry></collision></link>
  <link name="c"><inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/>
    <inertia ixx="{c_ixx}" ixy="{c_ixy}" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <collision><origin xyz="0 0 -0.25"/><geometry><box size="0.04 0.04 0.04"/></geometry></collision></link>
  <link name="sensor"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
</robot>"""
_J = (
    '<joint name="{n}" type="{t}"><parent link="base"/><child link="{c}"/><origin xyz="{x} 0 0"/><axis xyz="0 1 0"/>'
    '<limit lower="-1.5" upper="1.5" effort="20" velocity="5"/></joint>'
)


def _tree(folder: Path, *, c_ixx="0.001", c_ixy="0", c_type="revolute") -> Path:
    joints = "\n  ".join(
        [
            _J.format(n="z_joint", t="revolute", c="a", x=0.1),  # first in the file, last by name
            _J.format(n="b_joint", t="revolute", c="b", x=-0.1),
            _J.format(n="c_joint", t=c_type, c="c", x=0.0),
            _J.format(n="sensor_joint", t="fixed", c="sensor", x=0.0),
        ]
    )
    p = folder / "tree.urdf"
    p.write_text(_TREE.format(joints=joints, c_ixx=c_ixx, c_ixy=c_ixy))
    return p


def test_a_tree_as_the_ecosystem_writes_it_loads_fixed_and_floating(tmp_path):
    urdf = _tree(tmp_path, c_ixx="0.0025", c_type="continuous")  # 0.0025 > 0.001 + 0.001: not physical
    for floating in (False, True):
        r = g.Robot.from_urdf(urdf, floating_base=floating)
        # siblings in Pinocchio's order (by joint name), MuJoCo's plant likewise
        assert r.joint_names == ("b_joint", "c_joint", "z_joint")
        # the continuous joint: unlimited, one coordinate
        assert r.n_joints == 3 and np.isinf(r.q_min[1]) and np.isinf(r.q_max[1])
        # a link without <inertial> ('sensor', a collision box on the base) is massless in both
        assert r.mass == pytest.approx(4.0)
        assert float(r.mj_model.body_mass.sum()) == pytest.approx(4.0)
        note = next(n for n in r.notes if "were not physical" in n)
        assert "['c']" in note and "in both models" in note
        assert any("continuous joints ['c_joint']" in n for n in r.notes)
        assert r.agreement.mass_matrix < 1e-12
        ci = r.model.inertias[r.model.getJointId("c_joint")].inertia
        lam = np.linalg.eigvalsh(ci)
        assert lam[0] + lam[1] >= lam[2] and lam[2] == pytest.approx(0.0025)


def test_a_point_mass_gets_the_inertia_of_a_small_ball(tmp_path):
    urdf = _arm(tmp_path, "meshes/none.stl")
    text = urdf.read_text().replace(
        'ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"', 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"'
    )
    text = re.sub(r"<collision>.*?</collision>", "", text)  # the iCub's hips: 0.754 kg, no inertia
    urdf.write_text(text)
    r = g.Robot.from_urdf(urdf)  # MuJoCo refused it: "mass and inertia of moving bodies must be larger"
    assert any("['l1']" in n and "not physical" in n for n in r.notes)
    inertia = r.model.inertias[r.model.getJointId("j1")]
    assert inertia.mass == pytest.approx(1.0)
    np.testing.assert_allclose(inertia.inertia, 1e-6 * np.eye(3), atol=1e-18)  # a 1.6 mm ball's, in both models
    tiny = urdf_import._physical_inertia(np.zeros(6), 1e-9)  # the SO-101's 1e-9 kg gripper frame
    assert tiny is not None and tiny[0][0] > 10 * urdf_import._MIN_MOMENT  # MuJoCo refused 1e-15
    assert urdf_import._physical_inertia(np.zeros(6), 0.0) is None  # a massless link stays massless


def test_an_inertia_without_positive_eigenvalues_is_made_physical(tmp_path):
    r = g.Robot.from_urdf(_tree(tmp_path, c_ixx="0.001", c_ixy="0.001"))  # [[1, 1], [1, 1]] e-3: singular
    assert any("['c']" in n and "not physical" in n for n in r.notes)
    assert np.linalg.eigvalsh(r.model.inertias[r.model.getJointId("c_joint")].inertia)[0] > 0.0


# ------------------------------------------------------------------ a floating base on the floor
def test_a_floating_base_without_base_position_starts_with_its_lowest_geometry_on_the_floor(tmp_path):
    urdf = _tree(tmp_path)
    urdf.with_suffix(".toml").write_text("[robot]\nfloating_base = true\nhome = { b_joint = 0.5 }\n")
    r = g.Robot.from_urdf(urdf)
    assert r.q0[7:].tolist() == [0.5, 0.0, 0.0]  # named joints; the others at 0 inside their ranges
    # the lowest geometry at home: c's box (0.25 m + 0.02 m below the base) or b's sphere, tilted by 0.5 rad
    sphere_low = 0.2 * np.cos(0.5) + 0.03
    box_low = 0.25 + 0.02
    assert r.q0[2] == pytest.approx(max(sphere_low, box_low), abs=1e-9)
    note = next(n for n in r.notes if "no base_position" in n)
    assert f"z = {r.q0[2]:.4f} m" in note and "link 'c'" in note and "touches the floor (z = 0)" in note
    m = r.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], _ = r.plant_state(r.q0, np.zeros(r.nv))
    d.qpos[2] -= 1e-3  # 1 mm lower: the box, and only it, 1 mm into the floor
    mujoco.mj_forward(m, d)
    assert d.ncon >= 1 and float(min(d.contact[k].dist for k in range(d.ncon))) == pytest.approx(-1e-3, abs=1e-9)
    # the side file's base_position wins
    urdf.with_suffix(".toml").write_text("[robot]\nfloating_base = true\nbase_position = [0, 0, 0.5]\n")
    r = g.Robot.from_urdf(urdf)
    assert r.q0[:3].tolist() == [0.0, 0.0, 0.5] and not any("no base_position" in n for n in r.notes)
    urdf.with_suffix(".toml").write_text("[robot]\nfloating_base = true\nhome = { nope = 0.5 }\n")
    with pytest.raises(g.ModelError, match=r"home: unknown joint\(s\) \['nope'\]; the joints are"):
        g.Robot.from_urdf(urdf)


def test_a_floating_base_without_collision_geometry_cannot_stand(tmp_path):
    text = re.sub(r"<collision>.*?</collision>", "", _tree(tmp_path).read_text(), flags=re.S)
    (tmp_path / "bare.urdf").write_text(text)
    with pytest.raises(g.ModelError, match="without collision geometry cannot stand: give its feet <collision>"):
        g.Robot.from_urdf(tmp_path / "bare.urdf", floating_base=True)
