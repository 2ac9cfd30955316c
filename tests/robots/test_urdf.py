"""URDF loading: what the loader repairs, what it keeps, and how it fails."""

import numpy as np
import pytest
import trimesh

from manipgraph.errors import ModelError
from manipgraph.robots.assets import PANDA_URDF, ROBOTIQ_2F85_URDF, panda, robotiq_2f_85
from manipgraph.robots.urdf import Mimic, load_urdf, parse_urdf

TWO_LINKS = """<robot name="r"><link name="a"/><link name="b"/>
<joint name="j" type="{type}"><parent link="{parent}"/><child link="b"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1"/>{extra}</joint>{tail}</robot>"""


def urdf(type="revolute", parent="a", extra="", tail=""):
    return TWO_LINKS.format(type=type, parent=parent, extra=extra, tail=tail)


def test_robotiq_loads_with_drake_namespace_and_transmissions_stripped():
    text = ROBOTIQ_2F85_URDF.read_text()
    assert "drake:" in text and "<transmission" in text and "xmlns:drake" not in text
    d = load_urdf(ROBOTIQ_2F85_URDF)
    assert "transmission" not in d.skeleton and "drake" not in d.skeleton
    assert [j.name for j in d.actuated_joints] == ["finger_joint"]
    assert {m.joint for m in d.mimics} == {"left_inner_knuckle_joint", "left_inner_finger_joint",
                                           "right_outer_knuckle_joint", "right_inner_finger_joint",
                                           "right_inner_knuckle_joint"}


def test_package_paths_resolve_to_existing_meshes():
    d = load_urdf(PANDA_URDF)
    meshes = [v for v in d.visuals if v.kind == "mesh"]
    assert meshes and all(v.mesh_path.is_absolute() and v.mesh_path.is_file() for v in meshes)
    assert "package://" in PANDA_URDF.read_text()


def test_mesh_scale_is_applied_to_exposed_geometry():
    robot = robotiq_2f_85()
    visual = next(v for v in robot.description.visuals if v.link == "left_outer_finger")
    np.testing.assert_allclose(visual.scale, 1e-3)
    raw = trimesh.load(visual.mesh_path, force="mesh").extents
    scaled = robot.visual_mesh("left_outer_finger").extents
    np.testing.assert_allclose(scaled, raw * 1e-3, rtol=1e-9)
    assert 0.01 < scaled.max() < 0.1  # a finger link is centimetres long, in metres


def test_primitive_geometry_and_link_without_visual():
    pad = robotiq_2f_85().visual_mesh("left_inner_finger_pad")
    np.testing.assert_allclose(np.sort(pad.extents), np.sort([0.022, 0.00635, 0.0375]), atol=1e-9)
    with pytest.raises(ModelError, match="panda_grasptarget.*no <visual>"):
        panda().visual_mesh("panda_grasptarget")


def test_mimic_of_mimic_is_composed():
    text = """<robot name="r"><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
    <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1"/></joint>
    <joint name="j2" type="revolute"><parent link="b"/><child link="c"/><limit lower="-9" upper="9"/>
      <mimic joint="j1" multiplier="2" offset="0.1"/></joint>
    <joint name="j3" type="continuous"><parent link="c"/><child link="d"/>
      <mimic joint="j2" multiplier="-3" offset="0.5"/></joint></robot>"""
    d = parse_urdf(text)
    m3 = next(m for m in d.mimics if m.joint == "j3")
    assert (m3.driver, m3.multiplier, m3.offset) == ("j1", -6.0, pytest.approx(-3 * 0.1 + 0.5))
    assert np.allclose(d.joints[0].axis, [1, 0, 0])  # URDF default axis, not pytorch-kinematics' z


@pytest.mark.parametrize("text, match", [
    (urdf(parent="nowhere"), "joint 'j'.*parent link='nowhere'"),
    (urdf(type="floating"), "joint 'j' has type 'floating'"),
    (urdf(extra='<mimic joint="ghost"/>'), "driver 'ghost' of mimic 'j'"),
    (urdf(extra="<origin xyz='0 0'/>"), "joint 'j' <origin xyz>"),
    (urdf().replace('<link name="b"/>', "<link name='b'><visual><geometry><mesh filename='package://x/none.stl'/>"
                                          "</geometry></visual></link>"),
     "link 'b' <visual>: mesh 'package://x/none.stl' not found"),
    (urdf().replace("</robot>", ""), "malformed XML"),
])
def test_bad_urdf_raises_model_error_naming_the_element(text, match):
    with pytest.raises(ModelError, match=match):
        parse_urdf(text)


def test_mimic_cycle_and_missing_file():
    text = urdf(extra='<mimic joint="j"/>')
    with pytest.raises(ModelError, match="mimic cycle j → j"):
        parse_urdf(text)
    with pytest.raises(ModelError, match="does not exist"):
        load_urdf("/nonexistent/robot.urdf")
    with pytest.raises(ModelError, match="mimic joint 'k'"):
        parse_urdf(urdf(), extra_mimics=(Mimic("k", "j"),))
