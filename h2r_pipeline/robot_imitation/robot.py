"""The UR5e arm with a suction cup: kinematic constants, DH forward kinematics and a PyBullet wrapper.

Frames: the robot base frame is the world frame (origin at the base, z up); the arm faces -y at
its home pose. The DH table is the ros-industrial ``ur5e`` default kinematics; ``robots/ur5e.urdf``
is generated from it by ``robots/make_urdf.py``, so the URDF's ``tool0`` link is the DH flange
frame and ``suction_tip`` lies ``SUCTION_LENGTH`` further along the flange z-axis.

Suction follows ravens: switching it on while the cup touches a movable object creates a
``JOINT_FIXED`` constraint at the current relative pose; switching it off removes it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

URDF_PATH = Path(__file__).resolve().parent / "robots" / "ur5e.urdf"

# --- UR5e DH table (metres, radians): T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) ----------------
DH_D: tuple[float, ...] = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A: tuple[float, ...] = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA: tuple[float, ...] = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
#: position limits: +-2 pi except the elbow, +-pi
JOINT_LOWER: tuple[float, ...] = (-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi,
                                  -2 * math.pi)
JOINT_UPPER: tuple[float, ...] = tuple(-v for v in JOINT_LOWER)
MAX_VELOCITY: tuple[float, ...] = (math.pi,) * 6
MAX_TORQUE: tuple[float, ...] = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
#: the authors' home pose: tool pointing straight down above the middle of the table
HOME_JOINTS: tuple[float, ...] = (math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2,
                                  3 * math.pi / 2, 0.0)
#: nominal link masses (kg) of base, shoulder, upper arm, forearm, wrist 1, 2, 3
LINK_MASSES: tuple[float, ...] = (4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365)

#: suction tool: a stem and a cup below the flange; the tip is the end-effector point p_e
SUCTION_STEM_LENGTH = 0.08
SUCTION_CUP_LENGTH = 0.02
SUCTION_LENGTH = SUCTION_STEM_LENGTH + SUCTION_CUP_LENGTH
SUCTION_STEM_RADIUS = 0.012
SUCTION_CUP_RADIUS = 0.018


def dh_transform(q: float, d: float, a: float, alpha: float) -> np.ndarray:
    """One standard DH link transform Rz(q) Tz(d) Tx(a) Rx(alpha) as a 4x4 matrix."""
    cq, sq = math.cos(q), math.sin(q)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [cq, -sq * ca, sq * sa, a * cq],
            [sq, cq * ca, -cq * sa, a * sq],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_forward_kinematics(q: Sequence[float], tool_length: float = 0.0) -> np.ndarray:
    """Base-to-flange (or, with ``tool_length``, base-to-tip) 4x4 pose from the DH table."""
    if len(q) != 6:
        raise ValueError(f"expected 6 joint angles, got {len(q)}")
    t = np.eye(4)
    for qi, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        t = t @ dh_transform(float(qi), d, a, alpha)
    if tool_length:
        tool = np.eye(4)
        tool[2, 3] = tool_length
        t = t @ tool
    return t


@dataclass
class SuctionState:
    """Suction actuation and the constraint holding an object (``None`` when nothing is held)."""

    on: bool = False
    held_body: int | None = None
    constraint: int | None = None


class UR5eSuction:
    """A UR5e with a suction cup loaded into one PyBullet client.

    Joint targets are tracked by PyBullet's position (PD) controller with the UR5e torque and
    speed limits. ``link_ids`` maps link names to PyBullet link indices (-1 is the base).
    """

    def __init__(self, client: int, base_position: Sequence[float] = (0.0, 0.0, 0.0),
                 position_gain: float = 1.0, velocity_gain: float = 1.0) -> None:
        if not URDF_PATH.exists():
            raise FileNotFoundError(f"{URDF_PATH}: UR5e URDF missing; run robots/make_urdf.py")
        self.client = client
        self.position_gain = position_gain
        self.velocity_gain = velocity_gain
        flags = p.URDF_USE_SELF_COLLISION | p.URDF_USE_INERTIA_FROM_FILE
        self.body = p.loadURDF(str(URDF_PATH), basePosition=list(base_position), useFixedBase=True,
                               flags=flags, physicsClientId=client)
        self.link_ids: dict[str, int] = {"base_link": -1}
        joint_ids: dict[str, int] = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=client)):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            joint_ids[info[1].decode()] = j
            self.link_ids[info[12].decode()] = j
        self.joint_ids: list[int] = [joint_ids[n] for n in JOINT_NAMES]
        self.tip_link = self.link_ids["suction_tip"]
        self.cup_link = self.link_ids["suction_cup"]
        self.flange_link = self.link_ids["tool0"]
        self.lower = np.array(JOINT_LOWER)
        self.upper = np.array(JOINT_UPPER)
        self._forces = list(MAX_TORQUE)
        self.suction = SuctionState()
        self._disable_structural_self_collisions()
        for j in range(-1, p.getNumJoints(self.body, physicsClientId=client)):
            p.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0,
                             physicsClientId=client)

    # -- set-up ----------------------------------------------------------------------------
    def _disable_structural_self_collisions(self) -> None:
        """Turn off collision between links that touch by construction (one joint apart);
        every other pair of links can self-collide."""
        chain = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
                 "wrist_2_link", "wrist_3_link", "suction_cup"]
        ids = [self.link_ids[n] for n in chain]
        for a, b in zip(ids[:-1], ids[1:], strict=True):
            p.setCollisionFilterPair(self.body, self.body, a, b, 0, physicsClientId=self.client)

    @property
    def collision_links(self) -> list[int]:
        """Links with collision geometry (base, six arm links, suction cup)."""
        names = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
                 "wrist_2_link", "wrist_3_link", "suction_cup"]
        return [self.link_ids[n] for n in names]

    # -- joints ----------------------------------------------------------------------------
    def reset_joints(self, q: Sequence[float]) -> None:
        """Teleport the joints to ``q`` at rest and hold them there."""
        for j, qi in zip(self.joint_ids, q, strict=True):
            p.resetJointState(self.body, j, float(qi), 0.0, physicsClientId=self.client)
        self.command_joints(q)

    def command_joints(self, targets: Sequence[float]) -> None:
        """Send position targets to the PD controller (clipped to the joint limits)."""
        t = np.clip(np.asarray(targets, dtype=float), self.lower, self.upper)
        for j, tj, f, vmax in zip(self.joint_ids, t, self._forces, MAX_VELOCITY,
                                  strict=True):
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=float(tj),
                                    force=f, maxVelocity=vmax, positionGain=self.position_gain,
                                    velocityGain=self.velocity_gain, physicsClientId=self.client)

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities (6 each)."""
        states = p.getJointStates(self.body, self.joint_ids, physicsClientId=self.client)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]))

    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion (x, y, z, w) of a link's URDF frame."""
        st = p.getLinkState(self.body, link, computeForwardKinematics=True,
                            physicsClientId=self.client)
        return np.array(st[4]), np.array(st[5])

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the suction tip, the end-effector point p_e."""
        return self.link_pose(self.tip_link)

    # -- suction ---------------------------------------------------------------------------
    def cup_contacts(self, contacts: Iterable[tuple] | None = None,
                     tolerance: float = 0.002) -> set[int]:
        """Bodies touching the suction cup (within ``tolerance`` metres)."""
        if contacts is None:
            contacts = p.getContactPoints(bodyA=self.body, linkIndexA=self.cup_link,
                                          physicsClientId=self.client)
        return {c[2] for c in contacts if c[3] == self.cup_link and c[8] <= tolerance
                and c[2] != self.body}

    def set_suction(self, on: bool, touching: Iterable[int] = (),
                    movable: Iterable[int] | None = None) -> None:
        """Switch suction on or off; while on and free, grab a movable body the cup touches.

        No body is ever attached without contact: ``touching`` must come from the contacts of
        the latest simulation step (see ``cup_contacts``).
        """
        s = self.suction
        s.on = bool(on)
        if not s.on:
            self.release()
            return
        if s.held_body is not None:
            return
        allowed = None if movable is None else set(movable)
        for body in sorted(touching):
            if allowed is None or body in allowed:
                self._attach(body)
                return

    def _attach(self, body: int) -> None:
        c = self.client
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=c)
        # constraint frames are relative to the links' centre-of-mass frames
        st = p.getLinkState(self.body, self.cup_link, computeForwardKinematics=True,
                            physicsClientId=c)
        com_pos, com_orn = st[0], st[1]
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        inv_pos, inv_orn = p.invertTransform(com_pos, com_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        cid = p.createConstraint(self.body, self.cup_link, body, -1, p.JOINT_FIXED, (0, 0, 0),
                                 parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
                                 parentFrameOrientation=rel_orn,
                                 childFrameOrientation=(0, 0, 0, 1), physicsClientId=c)
        p.changeConstraint(cid, maxForce=100.0, physicsClientId=c)
        # the cup and the held body would otherwise push each other apart against the
        # constraint (the cup touches, often slightly inside, the object when it grabs)
        p.setCollisionFilterPair(self.body, body, self.cup_link, -1, 0, physicsClientId=c)
        self.suction.held_body = body
        self.suction.constraint = cid

    def release(self) -> None:
        """Drop whatever is held (no-op when nothing is)."""
        s = self.suction
        if s.constraint is not None:
            p.removeConstraint(s.constraint, physicsClientId=self.client)
        if s.held_body is not None:
            p.setCollisionFilterPair(self.body, s.held_body, self.cup_link, -1, 1,
                                     physicsClientId=self.client)
        s.constraint = None
        s.held_body = None

    def reset_suction(self) -> None:
        """Suction off and nothing held (used on episode reset)."""
        self.release()
        self.suction.on = False
