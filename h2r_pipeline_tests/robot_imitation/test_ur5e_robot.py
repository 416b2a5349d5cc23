"""The UR5e URDF against its DH table, its limits, and suction grasping in PyBullet."""

from __future__ import annotations

import importlib.util
import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from h2r_pipeline import shapes, vocabulary
from h2r_pipeline.robot_imitation import robot as ur


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(1 / 400, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def _rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    cos = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


def _dh_fk_reference(q) -> np.ndarray:
    """Standard DH chain written out independently of robot.py's helper."""
    t = np.eye(4)
    d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
    a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
    alpha = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]
    for qi, di, ai, al in zip(q, d, a, alpha, strict=True):
        rz = np.array([[math.cos(qi), -math.sin(qi), 0, 0], [math.sin(qi), math.cos(qi), 0, 0],
                       [0, 0, 1, di], [0, 0, 0, 1]])
        rx = np.array([[1, 0, 0, ai], [0, math.cos(al), -math.sin(al), 0],
                       [0, math.sin(al), math.cos(al), 0], [0, 0, 0, 1]])
        t = t @ rz @ rx
    return t


def test_urdf_flange_and_tip_match_dh_forward_kinematics_at_100_random_configurations(client):
    robot = ur.UR5eSuction(client)
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(ur.JOINT_LOWER, ur.JOINT_UPPER)
        robot.reset_joints(q)
        ref = _dh_fk_reference(q)
        pos, orn = robot.link_pose(robot.flange_link)
        rot = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
        assert np.linalg.norm(pos - ref[:3, 3]) < 1e-3
        assert _rotation_angle_deg(rot, ref[:3, :3]) < 0.5
        tip, _ = robot.tip_pose()
        expected_tip = ref[:3, 3] + ref[:3, 2] * ur.SUCTION_LENGTH
        assert np.linalg.norm(tip - expected_tip) < 1e-3
        assert np.allclose(ur.dh_forward_kinematics(q), ref, atol=1e-9)


def test_committed_urdf_is_the_generator_output():
    spec = importlib.util.spec_from_file_location("make_urdf",
                                                  ur.URDF_PATH.parent / "make_urdf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert ur.URDF_PATH.read_text() == module.build_urdf()


def test_urdf_joint_limits_are_the_ur5e_facts():
    root = ET.parse(ur.URDF_PATH).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    for i, name in enumerate(ur.JOINT_NAMES):
        limit = joints[name].find("limit")
        bound = math.pi if name == "elbow_joint" else 2 * math.pi
        assert float(limit.get("lower")) == pytest.approx(-bound, abs=1e-5)
        assert float(limit.get("upper")) == pytest.approx(bound, abs=1e-5)
        assert float(limit.get("velocity")) == pytest.approx(math.pi, abs=1e-5)
        assert float(limit.get("effort")) == (150.0 if i < 3 else 28.0)


def test_home_pose_points_the_suction_tip_straight_down_above_the_table(client):
    robot = ur.UR5eSuction(client)
    robot.reset_joints(ur.HOME_JOINTS)
    tip, orn = robot.tip_pose()
    z_axis = np.array(p.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)[:, 2]
    assert np.allclose(z_axis, [0, 0, -1], atol=1e-4)
    assert tip[1] < -0.3 and 0.2 < tip[2] < 0.6


def test_home_pose_has_no_self_contact(client):
    robot = ur.UR5eSuction(client)
    robot.reset_joints(ur.HOME_JOINTS)
    p.stepSimulation(physicsClientId=client)
    assert p.getContactPoints(robot.body, robot.body, physicsClientId=client) == ()


def _block_under_tip(client, robot, gap: float) -> int:
    tip, _ = robot.tip_pose()
    cat = vocabulary.CATEGORIES["block"]
    centre = tip - np.array([0.0, 0.0, cat.size[2] / 2 + gap])
    return shapes.create_object_body(client, cat, vocabulary.COLOURS["red"], centre, mass=0.1)


def test_suction_does_not_attach_without_contact(client):
    robot = ur.UR5eSuction(client)
    robot.reset_joints(ur.HOME_JOINTS)
    block = _block_under_tip(client, robot, gap=0.03)
    p.stepSimulation(physicsClientId=client)
    touching = robot.cup_contacts()
    robot.set_suction(True, touching, [block])
    assert block not in touching
    assert robot.suction.on and robot.suction.held_body is None


def test_suction_attaches_a_touching_object_carries_it_and_releases_it(client):
    robot = ur.UR5eSuction(client)
    robot.reset_joints(ur.HOME_JOINTS)
    p.setGravity(0, 0, 0, physicsClientId=client)
    block = _block_under_tip(client, robot, gap=-0.001)
    p.stepSimulation(physicsClientId=client)
    robot.set_suction(True, robot.cup_contacts(), [block])
    assert robot.suction.held_body == block
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    start, _ = p.getBasePositionAndOrientation(block, physicsClientId=client)
    q = np.array(ur.HOME_JOINTS)
    q[1] -= 0.2  # shoulder up: the tip rises
    robot.command_joints(q)
    for _ in range(400):
        p.stepSimulation(physicsClientId=client)
    lifted, _ = p.getBasePositionAndOrientation(block, physicsClientId=client)
    tip, _ = robot.tip_pose()
    assert lifted[2] > start[2] + 0.03
    assert abs((tip[2] - lifted[2]) - (0.02 - 0.001)) < 0.005  # hangs where it was grabbed
    robot.set_suction(False)
    for _ in range(200):
        p.stepSimulation(physicsClientId=client)
    dropped, _ = p.getBasePositionAndOrientation(block, physicsClientId=client)
    assert robot.suction.held_body is None and dropped[2] < lifted[2] - 0.05
