"""A human-hand proxy for the synthetic demonstrations: palm, four fingers, thumb and forearm.

One static PyBullet multibody (so the segmentation mask gives the whole hand one id) posed
kinematically: ``resetBasePositionAndOrientation`` for the palm and ``resetJointState`` for
the finger joints. Nothing is simulated; a held object is moved rigidly with the palm by the
motion script.

Hand frame: origin at the palm centre, +x towards the fingers, +y towards the thumb, +z out of
the back of the hand (the palm faces -z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from h2r_pipeline.shapes import ellipsoid_obj_path

#: Palm half extents (m) along hand x, y, z.
PALM_HALF = (0.045, 0.04, 0.012)
#: Fingers: (y offset of the knuckle, proximal length, distal length), thumb side first.
FINGERS = ((0.027, 0.042, 0.032), (0.009, 0.046, 0.034), (-0.009, 0.043, 0.032),
           (-0.027, 0.034, 0.026))
FINGER_RADIUS = 0.0085
THUMB_LENGTH = 0.05
THUMB_RADIUS = 0.0095
FOREARM_LENGTH = 0.34
FOREARM_RADIUS = 0.028
#: Forearm rises backwards from the wrist by this angle (rad), so it leaves the image.
FOREARM_PITCH = math.radians(22.0)
#: Joint angles (rad) at closure 0 (open) and 1 (fist): proximal, distal, thumb.
OPEN_ANGLES = (0.12, 0.10, 0.0)
CLOSED_ANGLES = (1.25, 1.20, 1.0)

#: Skin tones (RGB in [0, 1]) and sleeve colours the proxy is drawn in.
SKIN_TONES = ((0.96, 0.80, 0.69), (0.89, 0.68, 0.55), (0.78, 0.57, 0.44), (0.60, 0.42, 0.30),
              (0.45, 0.30, 0.20), (0.92, 0.74, 0.62))
SLEEVES = ((0.15, 0.2, 0.45), (0.3, 0.3, 0.3), (0.6, 0.1, 0.1), (0.1, 0.4, 0.25),
           (0.85, 0.85, 0.85), (0.5, 0.4, 0.25))


def _quat_y_to(axis_angle_y: float) -> list[float]:
    return list(p.getQuaternionFromEuler((0.0, axis_angle_y, 0.0)))


@dataclass
class HandJoints:
    """Joint indices of the proxy's multibody."""

    forearm: int
    proximal: tuple[int, ...]
    distal: tuple[int, ...]
    thumb: int


class HandProxy:
    """The hand multibody in one PyBullet client; pose it with :meth:`set_pose`."""

    def __init__(self, client: int):
        self.client = client
        self.body, self.joints = self._build()

    def _build(self) -> tuple[int, HandJoints]:
        c = self.client
        cap_orn = _quat_y_to(math.pi / 2)  # capsule/cylinder axis (z) along link x
        palm_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(PALM_HALF),
                                          physicsClientId=c)
        palm_vis = p.createVisualShape(p.GEOM_MESH, fileName=ellipsoid_obj_path(),
                                       meshScale=[2 * h for h in PALM_HALF], physicsClientId=c)

        def capsule(radius: float, length: float, cylinder: bool = False) -> tuple[int, int]:
            geom = p.GEOM_CYLINDER if cylinder else p.GEOM_CAPSULE
            body_len = length if cylinder else max(length - 2 * radius, 1e-3)
            col = p.createCollisionShape(geom, radius=radius, height=body_len,
                                         collisionFramePosition=[length / 2, 0, 0],
                                         collisionFrameOrientation=cap_orn, physicsClientId=c)
            vis = p.createVisualShape(geom, radius=radius, length=body_len,
                                      visualFramePosition=[length / 2, 0, 0],
                                      visualFrameOrientation=cap_orn, physicsClientId=c)
            return col, vis

        cols, viss, poss, orns, parents, types, axes = [], [], [], [], [], [], []

        def add(shape: tuple[int, int], pos, orn, parent: int, jtype: int, axis) -> int:
            cols.append(shape[0])
            viss.append(shape[1])
            poss.append(list(pos))
            orns.append(list(orn))
            parents.append(parent)
            types.append(jtype)
            axes.append(list(axis))
            return len(cols) - 1  # joint index == link index

        # forearm: revolute about hand x so it can be counter-rolled to keep rising upwards
        forearm = add(capsule(FOREARM_RADIUS, FOREARM_LENGTH, cylinder=True),
                      (-PALM_HALF[0] * 0.8, 0, 0.002), _quat_y_to(math.pi + FOREARM_PITCH),
                      0, p.JOINT_REVOLUTE, (-1, 0, 0))
        proximal, distal = [], []
        for y, l1, l2 in FINGERS:
            j1 = add(capsule(FINGER_RADIUS, l1), (PALM_HALF[0] * 0.85, y, 0.0), (0, 0, 0, 1),
                     0, p.JOINT_REVOLUTE, (0, 1, 0))
            j2 = add(capsule(FINGER_RADIUS * 0.92, l2), (l1 - FINGER_RADIUS * 0.5, 0, 0),
                     (0, 0, 0, 1), j1 + 1, p.JOINT_REVOLUTE, (0, 1, 0))
            proximal.append(j1)
            distal.append(j2)
        thumb_orn = p.getQuaternionFromEuler((0.0, math.radians(25), math.radians(60)))
        axis = np.array([0.0, 1.0, -0.8])
        thumb = add(capsule(THUMB_RADIUS, THUMB_LENGTH), (-0.012, PALM_HALF[1] * 0.8, -0.004),
                    thumb_orn, 0, p.JOINT_REVOLUTE, tuple(axis / np.linalg.norm(axis)))
        n = len(cols)
        body = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
            basePosition=[0, 0, 2.0], linkMasses=[0.0] * n, linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss, linkPositions=poss, linkOrientations=orns,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=parents,
            linkJointTypes=types, linkJointAxis=axes, physicsClientId=c)
        if body < 0:
            raise RuntimeError("PyBullet failed to build the hand proxy")
        return body, HandJoints(forearm, tuple(proximal), tuple(distal), thumb)

    def set_colours(self, skin: tuple[float, float, float],
                    sleeve: tuple[float, float, float]) -> None:
        """Colour the hand in ``skin`` and the forearm in ``sleeve``."""
        for link in range(-1, p.getNumJoints(self.body, physicsClientId=self.client)):
            rgb = sleeve if link == self.joints.forearm else skin
            p.changeVisualShape(self.body, link, rgbaColor=[*rgb, 1.0],
                                physicsClientId=self.client)

    def set_pose(self, position, orientation, closure: float, roll: float = 0.0) -> None:
        """Place the palm and curl the fingers: ``closure`` 0 = open hand, 1 = fist.

        ``roll`` is the hand's roll about its own x axis inside ``orientation``; the forearm
        is turned back by it so that it always rises away from the table.
        """
        c = self.client
        p.resetBasePositionAndOrientation(self.body, list(position), list(orientation),
                                          physicsClientId=c)
        a = [o + closure * (k - o) for o, k in zip(OPEN_ANGLES, CLOSED_ANGLES, strict=True)]
        for j in self.joints.proximal:
            p.resetJointState(self.body, j, a[0], physicsClientId=c)
        for j in self.joints.distal:
            p.resetJointState(self.body, j, a[1], physicsClientId=c)
        p.resetJointState(self.body, self.joints.thumb, a[2], physicsClientId=c)
        p.resetJointState(self.body, self.joints.forearm, -roll, physicsClientId=c)


def fingertip_drop(closure: float) -> float:
    """How far (m) below the palm centre the middle fingertip hangs at ``closure``."""
    _, l1, l2 = FINGERS[1]
    a1 = OPEN_ANGLES[0] + closure * (CLOSED_ANGLES[0] - OPEN_ANGLES[0])
    a2 = OPEN_ANGLES[1] + closure * (CLOSED_ANGLES[1] - OPEN_ANGLES[1])
    return (l1 - FINGER_RADIUS * 0.5) * math.sin(a1) + l2 * math.sin(a1 + a2) + FINGER_RADIUS


def fingertip_reach(closure: float) -> float:
    """How far (m) ahead of the palm centre the middle fingertip is at ``closure``."""
    _, l1, l2 = FINGERS[1]
    a1 = OPEN_ANGLES[0] + closure * (CLOSED_ANGLES[0] - OPEN_ANGLES[0])
    a2 = OPEN_ANGLES[1] + closure * (CLOSED_ANGLES[1] - OPEN_ANGLES[1])
    return PALM_HALF[0] * 0.85 + (l1 - FINGER_RADIUS * 0.5) * math.cos(a1) + l2 * math.cos(a1 + a2)


def closure_for_drop(drop: float) -> float:
    """The smallest closure whose fingertip drop reaches ``drop`` (in [0.2, 1]).

    The drop is not monotonic (a fist's tips curl back up), so search a grid from open.
    """
    for c in np.linspace(0.2, 1.0, 81):
        if fingertip_drop(float(c)) >= drop:
            return float(c)
    return 1.0
