"""Neutral-pose geometry of `robotctl.core.geometry` and its URDF export (`robotctl.sim.urdf`)."""

from __future__ import annotations

import math
import textwrap
from functools import cache
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robotctl.core.body import (
    BRICK,
    CORE,
    HINGE,
    SUITE,
    BodyError,
    load_body,
    parse_body,
)
from robotctl.core.geometry import (
    OVERLAP_TOLERANCE,
    Box,
    Geometry,
    _check_overlaps,
    build_geometry,
)
from robotctl.core.modules import load_module_set, module_set_names
from robotctl.sim.urdf import to_urdf

SETS = ("v1", "revolve2019")


@cache
def geometry(name: str, module_set: str) -> Geometry:
    return build_geometry(load_body(name), load_module_set(module_set))


def world_pose(geo: Geometry, link_name: str) -> tuple[np.ndarray, np.ndarray]:
    link = next(link for link in geo.links if link.name == link_name)
    return link.rotation, link.position


def joint_world_position(geo: Geometry, hinge_id: str) -> np.ndarray:
    joint = next(j for j in geo.joints if j.hinge_id == hinge_id)
    rotation, position = world_pose(geo, joint.parent)
    return position + rotation @ joint.position


def joint_world_axis(geo: Geometry, hinge_id: str) -> np.ndarray:
    joint = next(j for j in geo.joints if j.hinge_id == hinge_id)
    rotation, _ = world_pose(geo, joint.parent)
    return rotation @ joint.rotation @ np.array([1.0, 0.0, 0.0])


def test_both_module_sets_exist():
    assert set(SETS) <= set(module_set_names())
    assert load_module_set(None).name == "v1"


# --- masses and links ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name, mass, links", [("spider9", 0.2572, 9), ("spider17", 0.4244, 17)])
def test_paper_era_masses(name, mass, links):
    geo = geometry(name, "revolve2019")
    assert geo.mass == pytest.approx(mass, abs=1e-4)
    assert len(geo.links) == links


@pytest.mark.parametrize("name", SUITE)
@pytest.mark.parametrize("module_set", SETS)
def test_mass_is_the_sum_of_the_modules(name, module_set):
    body = load_body(name)
    spec = load_module_set(module_set)
    geo = geometry(name, module_set)
    expected = spec.core.mass + len(body.bricks) * spec.brick.mass + len(body.hinges) * spec.hinge.mass
    assert geo.mass == pytest.approx(expected, rel=1e-12)
    assert len(geo.links) == 1 + len(body.hinges)
    assert len(geo.joints) == len(body.hinges)
    assert [j.hinge_id for j in geo.joints] == [h.id for h in body.hinges]


# --- joint positions and kinds -------------------------------------------------------------------------


def test_spider9_joint_spacing_in_the_paper_era_set():
    geo = geometry("spider9", "revolve2019")
    for leg in "0123":
        hip = joint_world_position(geo, f"Leg{leg}0Joint")
        knee = joint_world_position(geo, f"Leg{leg}1Joint")
        assert np.linalg.norm(hip) == pytest.approx(0.06015, abs=1e-9)
        assert np.linalg.norm(knee) == pytest.approx(0.06015 + 0.076775, abs=1e-9)
        assert np.linalg.norm(knee - hip) == pytest.approx(0.076775, abs=1e-9)
        # straight out from the core, at core-centre height, along one horizontal axis
        assert hip[2] == pytest.approx(0.0, abs=1e-12) and knee[2] == pytest.approx(0.0, abs=1e-12)
        assert np.cross(hip, knee) == pytest.approx(np.zeros(3), abs=1e-12)
        assert np.dot(hip, knee) > 0


def test_spider9_hip_directions_follow_the_slots():
    geo = geometry("spider9", "revolve2019")
    directions = {  # core slot 0 = -y, 1 = +y, 2 = +x, 3 = -x
        "Leg00Joint": (0, -1, 0),
        "Leg10Joint": (0, 1, 0),
        "Leg20Joint": (1, 0, 0),
        "Leg30Joint": (-1, 0, 0),
    }
    for hinge_id, direction in directions.items():
        assert joint_world_position(geo, hinge_id) == pytest.approx(0.06015 * np.array(direction), abs=1e-12)


def test_joint_position_is_the_child_link_origin():
    geo = geometry("gecko12", "v1")
    for joint in geo.joints:
        _, child_position = world_pose(geo, joint.child)
        assert joint_world_position(geo, joint.hinge_id) == pytest.approx(child_position, abs=1e-12)


@pytest.mark.parametrize("module_set", SETS)
def test_spider9_hips_yaw_knees_pitch(module_set):
    geo = geometry("spider9", module_set)
    kinds = geo.joint_kinds()
    assert sorted(kinds.values()) == ["pitch"] * 4 + ["yaw"] * 4
    for leg in "0123":
        assert kinds[f"Leg{leg}0Joint"] == "yaw"
        assert kinds[f"Leg{leg}1Joint"] == "pitch"
        yaw_axis = joint_world_axis(geo, f"Leg{leg}0Joint")
        pitch_axis = joint_world_axis(geo, f"Leg{leg}1Joint")
        assert abs(yaw_axis[2]) == pytest.approx(1.0, abs=1e-12)
        assert pitch_axis[2] == pytest.approx(0.0, abs=1e-12)
        # a pitch axis is horizontal and across the leg
        knee = joint_world_position(geo, f"Leg{leg}1Joint")
        assert np.dot(pitch_axis, knee) == pytest.approx(0.0, abs=1e-12)


def test_joint_limits_and_servo_from_the_module_set():
    geo = geometry("spider9", "revolve2019")
    for joint in geo.joints:
        assert joint.lower == pytest.approx(-math.radians(45))
        assert joint.upper == pytest.approx(math.radians(45))
        assert joint.torque == pytest.approx(0.17658)
        assert joint.speed == pytest.approx(5.236)
    for joint in geometry("spider9", "v1").joints:
        assert joint.upper == pytest.approx(math.radians(60))


# --- every suite robot ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SUITE)
@pytest.mark.parametrize("module_set", SETS)
def test_suite_builds_and_rests_on_the_core(name, module_set):
    geo = build_geometry(load_body(name), load_module_set(module_set))  # raises BodyError on overlap
    core_height = load_module_set(module_set).core.size[2]
    assert geo.lowest_point == pytest.approx(-core_height / 2, abs=1e-12)
    # every module centre is at core-centre height in the neutral pose
    assert all(abs(b.position[2]) < 1e-12 for b in geo.boxes)
    assert {b.module_id for b in geo.boxes} == {m.id for m in load_body(name).modules}


@pytest.mark.parametrize("name", SUITE)
@pytest.mark.parametrize("module_set", SETS)
def test_link_inertia_is_symmetric_positive_definite(name, module_set):
    for link in geometry(name, module_set).links:
        inertia = link.inertia()
        assert inertia.shape == (3, 3)
        assert np.allclose(inertia, inertia.T, atol=1e-15)
        principal = np.linalg.eigvalsh(inertia)
        assert principal.min() > 0
        # physically realisable: every principal moment is at most the sum of the other two
        assert principal.max() <= principal.sum() - principal.max() + 1e-15


@pytest.mark.parametrize("name", ["spider9", "babyC"])
@pytest.mark.parametrize("module_set", SETS)
def test_link_inertia_matches_point_quadrature(name, module_set):
    """A solid box's second moments are reproduced exactly by 8 point masses at +-size/(2 sqrt 3)."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    for link in geometry(name, module_set).links:
        points, masses = [], []
        for box in link.boxes:
            offsets = signs * box.size / (2 * math.sqrt(3))
            points += [box.position + box.rotation @ o for o in offsets]
            masses += [box.mass / 8] * 8
        points, masses = np.array(points), np.array(masses)
        com = masses @ points / masses.sum()
        assert link.com() == pytest.approx(com, abs=1e-12)
        expected = np.zeros((3, 3))
        for m, p in zip(masses, points - com):
            expected += m * (p @ p * np.eye(3) - np.outer(p, p))
        assert link.inertia() == pytest.approx(expected, rel=1e-9, abs=1e-14)


# --- the hinge's boxes against Revolve2's V1 hinge ---------------------------------------------------------

# Revolve2's V1 active hinge (ci-group/revolve2 at 8156a66: body/v1/_active_hinge_v1.py), placed as its builder
# (modular_robot_simulation/.../_active_hinge_builder.py) places it, written out here independently of modules.toml:
# the frame box at frame.x / 2 from the slot face, the servo body at frame_offset / 2 + servo_offset, the plate
# beside it, the joint at frame_offset / 2 + joint_offset, the child at the servo body + child_offset.
R2_FRAME, R2_SERVO1, R2_SERVO2 = (0.018, 0.053, 0.0165891), (0.0583, 0.0512, 0.020), (0.002, 0.053, 0.053)
R2_FRAME_OFFSET, R2_SERVO_OFFSET, R2_JOINT_OFFSET = 0.04525, 0.0299, 0.0119
R2_SERVO1_AT = R2_FRAME_OFFSET / 2 + R2_SERVO_OFFSET


def test_v1_hinge_is_revolve2s():
    hinge = load_module_set("v1").hinge
    frame, servo, plate = hinge.boxes
    assert (frame.side, servo.side, plate.side) == ("frame", "servo", "servo")
    assert (frame.size, servo.size, plate.size) == (R2_FRAME, R2_SERVO1, R2_SERVO2)
    assert frame.center == pytest.approx(R2_FRAME[0] / 2, abs=1e-12)
    assert servo.center == pytest.approx(R2_SERVO1_AT, abs=1e-12)
    assert plate.center == pytest.approx(R2_SERVO1_AT + (R2_SERVO1[0] + R2_SERVO2[0]) / 2, abs=1e-12)
    assert hinge.axis_offset == pytest.approx(R2_FRAME_OFFSET / 2 + R2_JOINT_OFFSET, abs=1e-12)
    assert hinge.child_offset == pytest.approx(R2_SERVO1_AT + R2_SERVO1[0] / 2 + 0.002, abs=1e-12)


def _extent(box) -> tuple[float, float]:
    return box.center - box.size[0] / 2, box.center + box.size[0] / 2


@pytest.mark.parametrize("module_set", SETS)
def test_hinge_boxes_close_the_chain(module_set):
    """Along the chain the frame starts on the parent's face, the servo side's boxes follow one another without
    a gap and the last one ends on the child's face; the joint axis passes through the servo body."""
    hinge = load_module_set(module_set).hinge
    frames = [b for b in hinge.boxes if b.side == "frame"]
    servos = sorted((b for b in hinge.boxes if b.side == "servo"), key=lambda b: b.center)
    assert [_extent(b)[0] for b in frames] == [pytest.approx(0.0, abs=1e-12)]
    for near, far in zip(servos, servos[1:]):
        assert _extent(far)[0] == pytest.approx(_extent(near)[1], abs=1e-12)
    assert _extent(servos[-1])[1] == pytest.approx(hinge.child_offset, abs=1e-12)
    assert _extent(servos[0])[0] < hinge.axis_offset < _extent(servos[0])[1]
    # the servo body starts where the frame ends (revolve2019) or 5.4 mm further, where the frame's arms reach
    # to the axis and Revolve2 has no box (v1)
    gap = _extent(servos[0])[0] - _extent(frames[0])[1]
    assert gap == pytest.approx({"v1": 0.005375, "revolve2019": -0.007725}[module_set], abs=1e-12)


@pytest.mark.parametrize("name", ["spider9", "gecko12", "babyC"])
@pytest.mark.parametrize("module_set", SETS)
def test_built_hinges_touch_parent_and_child(name, module_set):
    """In a built body every hinge's frame box touches its parent's box, and its child's box its last box (in
    the paper-era set a brick reaches 1.5 mm past its slot face, by design: they overlap by that much)."""
    geo = geometry(name, module_set)
    body = geo.body
    boxes: dict[str, list[Box]] = {}
    for box in geo.boxes:
        boxes.setdefault(box.module_id, []).append(box)

    def gap(a: Box, b: Box) -> float:
        """The largest separation of two axis-aligned boxes along any axis (negative: they overlap)."""
        (a_low, a_high), (b_low, b_high) = a.aabb(), b.aabb()
        return float(np.max(np.maximum(b_low - a_high, a_low - b_high)))

    spec = load_module_set(module_set)
    reach = {BRICK: spec.brick.size[1] / 2 - spec.brick.slot_distance, CORE: 0.0, HINGE: 0.0}  # past the slot face
    for hinge in body.hinges:
        frame, *_, last = boxes[hinge.id]
        parent = body.module(hinge.parent)
        assert gap(boxes[parent.id][-1], frame) == pytest.approx(-reach[parent.kind], abs=1e-12), (
            hinge.id
        )  # a hinge: its plate
        for child in (m for m in body.modules if m.parent == hinge.id):
            assert gap(last, boxes[child.id][0]) == pytest.approx(-reach[child.kind], abs=1e-12), child.id


def test_spider9_base_inertia_from_the_boxes_by_hand():
    """spider9's base link is the core and the four hip frames (the hips yaw: each frame box stands on its
    axis side, 0.053 m tall, 0.018 m along its leg, 0.0166 m across), at 0.0445 + 0.009 m from the centre."""
    spec = load_module_set("v1")
    (cx, cy, cz), core_mass = spec.core.size, spec.core.mass
    along, tall, across = R2_FRAME[0], R2_FRAME[1], R2_FRAME[2]
    mass, r = 0.011, 0.0445 + R2_FRAME[0] / 2
    core = core_mass / 12 * np.array([cy**2 + cz**2, cx**2 + cz**2, cx**2 + cy**2])
    # two frames on the y axis (along = y, across = x), two on the x axis (along = x, across = y)
    on_y = mass / 12 * np.array([along**2 + tall**2, across**2 + tall**2, along**2 + across**2])
    on_x = mass / 12 * np.array([across**2 + tall**2, along**2 + tall**2, along**2 + across**2])
    shift = mass * r**2 * np.array([[1, 0, 1], [0, 1, 1]])  # parallel axes: y-axis frames, x-axis frames
    expected = core + 2 * (on_y + on_x) + 2 * shift.sum(axis=0)
    base = geometry("spider9", "v1").links[0]
    assert base.com() == pytest.approx(np.zeros(3), abs=1e-15)
    assert np.diag(base.inertia()) == pytest.approx(expected, rel=1e-12)
    assert base.inertia() - np.diag(np.diag(base.inertia())) == pytest.approx(np.zeros((3, 3)), abs=1e-15)
    assert expected * 1e6 == pytest.approx(
        [315.14, 315.14, 458.18], abs=0.01
    )  # was 351/351/530 with the frame at 22.6 mm


# --- overlaps ------------------------------------------------------------------------------------------

# The grid gives every module one cell, but a core is bigger than a brick: a brick on the core's front that
# turns twice to the right comes back beside (0, 0) on the grid, at cell (0, 1), yet physically sits
# inside the core.
LOOP_OF_THREE = """
body:
  id: Core
  type: Core
  children:
    0: {id: H, type: ActiveHinge}
    1:
      id: B1
      type: FixedBrick
      children:
        2:
          id: B2
          type: FixedBrick
          children:
            2: {id: B3, type: FixedBrick}
"""

# Two chains on neighbouring core slots that bend towards each other: the front chain is stretched by two
# hinges (longer than a brick) and turns east, the east chain of bricks goes round and turns west one row
# further north. On the grid ASide is at (3, 1) and E7 at (4, 1); physically they are in the same place.
TWO_CHAINS = """
body:
  id: Core
  type: Core
  children:
    1:
      id: A1
      type: ActiveHinge
      children:
        1:
          id: A2
          type: ActiveHinge
          children:
            1:
              id: ABrick
              type: FixedBrick
              children:
                2: {id: ASide, type: FixedBrick}
    2:
      id: E1
      type: FixedBrick
      children:
        1:
          id: E2
          type: FixedBrick
          children:
            3:
              id: E3
              type: FixedBrick
              children:
                1:
                  id: E4
                  type: FixedBrick
                  children:
                    1:
                      id: E5
                      type: FixedBrick
                      children:
                        1:
                          id: E6
                          type: FixedBrick
                          children:
                            3: {id: E7, type: FixedBrick}
"""


def test_physical_overlap_off_the_grid_loop():
    body = parse_body(textwrap.dedent(LOOP_OF_THREE), source="loop.yaml")  # the grid check passes
    assert body.module("B3").cell == (0, 1)
    with pytest.raises(BodyError) as info:
        build_geometry(body, load_module_set("v1"))
    message = str(info.value)
    assert "loop.yaml" in message
    assert "'B3'" in message and "'Core'" in message
    assert "v1" in message


@pytest.mark.parametrize("module_set", SETS)
def test_physical_overlap_off_the_grid_two_chains(module_set):
    body = parse_body(textwrap.dedent(TWO_CHAINS), source="chains.yaml")
    assert body.module("ASide").cell == (3, 1) and body.module("E7").cell == (4, 1)
    with pytest.raises(BodyError) as info:
        build_geometry(body, load_module_set(module_set))
    message = str(info.value)
    assert "chains.yaml" in message
    assert "'ASide'" in message and "'E7'" in message


def test_check_overlaps_on_a_hand_built_geometry():
    good = build_geometry(load_body("spider9"), load_module_set("v1"))
    _check_overlaps(good)  # a clean geometry passes
    core_box = good.boxes[0]
    assert core_box.module_id == "Core"
    intruder = Box("Leg21", core_box.size / 2, np.eye(3), core_box.position + np.array([0.01, 0.0, 0.0]), 0.01)
    bad = Geometry(good.body, good.modules, good.links, good.joints, good.boxes + [intruder])
    with pytest.raises(BodyError) as info:
        _check_overlaps(bad)
    assert "'Leg21'" in str(info.value) and "'Core'" in str(info.value)


def test_overlap_tolerance():
    good = build_geometry(load_body("spider9"), load_module_set("v1"))
    core_box = good.boxes[0]
    height = core_box.size[2]

    def with_box_on_top(depth):
        lid = Box("Leg31", core_box.size.copy(), np.eye(3), np.array([0.0, 0.0, height - depth]), 0.01)
        return Geometry(good.body, good.modules, good.links, good.joints, good.boxes + [lid])

    _check_overlaps(with_box_on_top(0.0))  # resting on the core
    _check_overlaps(with_box_on_top(OVERLAP_TOLERANCE / 2))  # within the tolerance
    with pytest.raises(BodyError, match="Leg31"):
        _check_overlaps(with_box_on_top(OVERLAP_TOLERANCE * 2))


# A brick with a brick straight on and another on its side, and a side brick beside a brick on the core:
# ordinary Revolve bodies (Revolve placed bricks 0.038 m apart with 0.041 m collision boxes, so neighbouring
# bricks interpenetrate by 1.5 mm per face by design). They lie on distinct grid cells and build in the V1
# set; the paper-era set must accept them too.
T_BRICK = """
body:
  id: Core
  type: Core
  children:
    1:
      id: H
      type: ActiveHinge
      children:
        1:
          id: Spine
          type: FixedBrick
          children:
            1: {id: Straight, type: FixedBrick}
            2: {id: Side, type: FixedBrick}
"""
SIDE_BRICK_ON_CORE_BRICK = """
body:
  id: Core
  type: Core
  children:
    0: {id: H, type: ActiveHinge}
    1:
      id: Front
      type: FixedBrick
      children:
        2: {id: Side, type: FixedBrick}
"""


@pytest.mark.parametrize("text", [T_BRICK, SIDE_BRICK_ON_CORE_BRICK], ids=["t-brick", "side-brick"])
@pytest.mark.parametrize("module_set", SETS)
def test_legal_brick_junctions_build(text, module_set):
    body = parse_body(textwrap.dedent(text), source="junction.yaml")
    geo = build_geometry(body, load_module_set(module_set))
    assert len(geo.links) == 2


# --- URDF ----------------------------------------------------------------------------------------------


def transform(origin: ET.Element) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in origin.get("rpy").split()]).as_matrix()
    matrix[:3, 3] = [float(v) for v in origin.get("xyz").split()]
    return matrix


@pytest.mark.parametrize("name", ["spider9", "gecko17", "babyC"])
@pytest.mark.parametrize("module_set", SETS)
def test_urdf_structure(name, module_set):
    geo = geometry(name, module_set)
    robot = ET.fromstring(to_urdf(geo))
    assert robot.tag == "robot" and robot.get("name") == name
    links = robot.findall("link")
    joints = robot.findall("joint")
    assert [link.get("name") for link in links] == [link.name for link in geo.links]
    assert [j.get("name") for j in joints] == [h.id for h in geo.body.hinges]
    assert all(j.get("type") == "revolute" for j in joints)
    names = {link.get("name") for link in links}
    children = [j.find("child").get("link") for j in joints]
    assert len(set(children)) == len(children)
    assert names - set(children) == {geo.links[0].name}  # one root: the core link
    spec = load_module_set(module_set)
    for j, joint in zip(joints, geo.joints):
        assert j.find("parent").get("link") == joint.parent in names
        assert j.find("child").get("link") == joint.child
        assert j.find("axis").get("xyz").split() == ["1", "0", "0"]
        limit = j.find("limit")
        assert float(limit.get("lower")) == pytest.approx(-spec.hinge.range_rad, rel=1e-8)
        assert float(limit.get("upper")) == pytest.approx(spec.hinge.range_rad, rel=1e-8)
        assert float(limit.get("effort")) == pytest.approx(spec.hinge.torque, rel=1e-8)
        assert float(limit.get("velocity")) == pytest.approx(spec.hinge.speed, rel=1e-8)
    total = sum(float(link.find("inertial/mass").get("value")) for link in links)
    assert total == pytest.approx(geo.mass, abs=1e-8)


@pytest.mark.parametrize("name", SUITE)
def test_urdf_kinematics_reproduce_the_geometry(name):
    """Chaining the URDF joint origins gives back every link pose and every box of the neutral pose."""
    geo = geometry(name, "v1")
    robot = ET.fromstring(to_urdf(geo))
    world = {geo.links[0].name: np.eye(4)}
    for j in robot.findall("joint"):
        world[j.find("child").get("link")] = world[j.find("parent").get("link")] @ transform(j.find("origin"))
    for link in geo.links:
        assert world[link.name][:3, :3] == pytest.approx(link.rotation, abs=1e-8)
        assert world[link.name][:3, 3] == pytest.approx(link.position, abs=1e-8)
    placed = []
    for element in robot.findall("link"):
        for visual in element.findall("visual"):
            pose = world[element.get("name")] @ transform(visual.find("origin"))
            size = np.array([float(v) for v in visual.find("geometry/box").get("size").split()])
            half = np.abs(pose[:3, :3]) @ size / 2
            placed.append((visual.get("name"), np.concatenate([pose[:3, 3] - half, pose[:3, 3] + half])))
    assert len(placed) == len(geo.boxes)
    for box in geo.boxes:
        bounds = np.concatenate(box.aabb())
        matches = [p for module_id, p in placed if module_id == box.module_id and np.allclose(p, bounds, atol=1e-8)]
        assert len(matches) == 1, box.module_id


def test_urdf_inertia_matches_the_links():
    geo = geometry("spider9", "revolve2019")
    robot = ET.fromstring(to_urdf(geo))
    for element, link in zip(robot.findall("link"), geo.links):
        inertia = element.find("inertial/inertia")
        tensor = link.inertia()
        for key, (r, c) in {
            "ixx": (0, 0),
            "iyy": (1, 1),
            "izz": (2, 2),
            "ixy": (0, 1),
            "ixz": (0, 2),
            "iyz": (1, 2),
        }.items():
            assert float(inertia.get(key)) == pytest.approx(tensor[r, c], rel=1e-6, abs=1e-15)
        com = [float(v) for v in element.find("inertial/origin").get("xyz").split()]
        assert com == pytest.approx(link.com(), abs=1e-9)
