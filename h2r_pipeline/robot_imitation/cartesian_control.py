"""Cartesian end-effector actions for ``UR5eSuctionEnv`` (``action_mode="cartesian"``, not the
paper's joint velocities): an action moves the suction tip by a bounded xyz step, and inverse
kinematics turns that into joint targets with the cup kept pointing straight down.

Why: with Eq. (6)'s joint-velocity actions, a policy trained from scratch must discover the
arm's kinematics before it can move the cup toward a point; with tip steps the task of reach is
a 3-D point-reaching problem, which off-policy RL learns in tens of thousands of steps (the
panda-gym tasks, whose actions are also end-effector steps).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from h2r_pipeline.robot_imitation.robot import (
    DH_A,
    DH_ALPHA,
    DH_D,
    HOME_JOINTS,
    SUCTION_LENGTH,
    dh_forward_kinematics,
    dh_transform,
)

#: names of the action modes: "joint" (Eq. 6, the paper) and "cartesian"
ACTION_MODES: tuple[str, ...] = ("joint", "cartesian")
#: size of the action in each mode: six joint velocities + suction, or tip xyz + suction
ACTION_SIZES: dict[str, int] = {"joint": 7, "cartesian": 4}

_HOME = dh_forward_kinematics(HOME_JOINTS, SUCTION_LENGTH)
_HOME_BEARING = math.atan2(_HOME[1, 3], _HOME[0, 3])
_HOME_YAW = math.atan2(_HOME[1, 0], _HOME[0, 0])


def commanded_tip(joint_targets: np.ndarray) -> np.ndarray:
    """Where the tip is going: the forward kinematics of the current joint targets."""
    return dh_forward_kinematics(joint_targets, SUCTION_LENGTH)[:3, 3]


def goal_rotation(position: np.ndarray) -> np.ndarray:
    """Tip frame (DH model) with its z-axis straight down and its x-axis keeping the home yaw
    relative to the bearing of ``position`` from the base, so that the wrist does not wind up
    as the cup moves across the table."""
    yaw = _HOME_YAW + math.atan2(position[1], position[0]) - _HOME_BEARING
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def _frames(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint axes and origins (standard DH: joint i turns about z_{i-1} at o_{i-1}) and the
    tip pose of ``q``."""
    t = np.eye(4)
    axes, origins = [], []
    for qi, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        axes.append(t[:3, 2].copy())
        origins.append(t[:3, 3].copy())
        t = t @ dh_transform(float(qi), d, a, alpha)
    tool = np.eye(4)
    tool[2, 3] = SUCTION_LENGTH
    return np.array(axes), np.array(origins), t @ tool


def inverse_kinematics(q_start: np.ndarray, position: np.ndarray, iterations: int = 8,
                       damping: float = 1e-3) -> np.ndarray:
    """Joint positions near ``q_start`` that put the tip at ``position`` with the cup pointing
    down (``goal_rotation``): damped least squares on the DH model's geometric Jacobian,
    stopping once within 0.1 mm and 1 mrad (a few iterations for a 2 cm step)."""
    q = np.asarray(q_start, dtype=float).copy()
    r_goal = goal_rotation(position)
    for _ in range(iterations):
        axes, origins, tip = _frames(q)
        e_pos = np.asarray(position) - tip[:3, 3]
        r_err = r_goal @ tip[:3, :3].T
        e_rot = 0.5 * np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0],
                                r_err[1, 0] - r_err[0, 1]])
        if np.linalg.norm(e_pos) < 1e-4 and np.linalg.norm(e_rot) < 1e-3:
            break
        jac = np.vstack([np.cross(axes, tip[:3, 3] - origins).T, axes.T])
        err = np.concatenate([e_pos, e_rot])
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
    return q


def joint_targets_for_step(env: Any, delta_xyz: np.ndarray) -> np.ndarray:
    """New joint targets for a tip step of ``delta_xyz`` (m) from the commanded tip.

    The goal point is kept inside the workspace (the table in x-y; from 5 mm above the table
    top to ``workspace_z``'s top), and the joint change is scaled down as a whole so that no
    joint moves more than Eq. (6)'s cap (``action_scale`` rad) in one step: the arm is no
    faster than in the paper's action mode.
    """
    c = env.config
    tip = commanded_tip(env.joint_targets)
    low = env.ws_low + np.array([0.0, 0.0, 0.005 - c.workspace_z[0]])
    goal = np.clip(tip + np.asarray(delta_xyz, dtype=float), low, env.ws_high)
    q = inverse_kinematics(env.joint_targets, goal)
    delta = q - env.joint_targets
    peak = float(np.max(np.abs(delta))) / c.action_scale
    if peak > 1.0:
        delta = delta / peak
    return env.joint_targets + delta
