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
#: where a Cartesian step starts (``EnvConfig.cartesian_reference``): "commanded", the forward
#: kinematics of the joint targets (the first version), or "measured", that of the measured
#: joint positions (``joint_targets_for_step``)
CARTESIAN_REFERENCES: tuple[str, ...] = ("commanded", "measured")
#: size of the action in each mode: six joint velocities + suction, or tip xyz + suction
ACTION_SIZES: dict[str, int] = {"joint": 7, "cartesian": 4}

#: the commanded tip stays this far inside the table's edges and above its top (m)
TABLE_MARGIN_XY = 0.02
TABLE_CLEARANCE = 0.012
#: ... and within this horizontal distance of the base axis (m): the task objects lie within
#: 0.72 m (``SceneConfig``); at the table's far corners (0.83 m) the stretched arm sagged 2 cm
#: below its commanded tip and the cup hit the table
MAX_RADIUS = 0.73
#: ... and no nearer than this (m): at 0.2 m the folded wrist touched the forearm
MIN_RADIUS = 0.28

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
    """New joint targets for a tip step of ``delta_xyz`` (m) from the commanded tip, or from
    the measured one (``step_reference``).

    The goal point is kept ``TABLE_MARGIN_XY`` inside the table's edges and from
    ``TABLE_CLEARANCE`` above its top up to ``workspace_z``'s top: the PD controller overshoots
    a commanded tip by a few mm, so at the table edge or 5 mm above the top the real tip left
    the workspace or the cup touched the table (also beyond ``MAX_RADIUS``; the wrist hit the forearm nearer than ``MIN_RADIUS``), both failures that end the episode (measured:
    17 and 11 of 50 held-out episodes of SAC after 5k steps with a 5 mm floor and no margin).
    Within a few cm of the floor a step goes at most half the way down, so the descent brakes
    instead of overshooting. The lowest reach goal, a spoon's top, is 15 mm up. The joint change is scaled down as a
    whole so that no joint moves more than Eq. (6)'s cap (``action_scale`` rad) in one step:
    the arm is no faster than in the paper's action mode.
    """
    c = env.config
    start = step_reference(env)
    tip = commanded_tip(start)
    margin = np.array([TABLE_MARGIN_XY, TABLE_MARGIN_XY, 0.0])
    low = env.ws_low + margin + np.array([0.0, 0.0, TABLE_CLEARANCE - c.workspace_z[0]])
    goal = np.clip(tip + np.asarray(delta_xyz, dtype=float), low, env.ws_high - margin)
    # brake near the table: one step covers at most half the height left above the floor
    floor = low[2]
    if goal[2] < tip[2]:
        goal[2] = max(goal[2], floor + 0.5 * (tip[2] - floor))
    radius = math.hypot(goal[0], goal[1])
    if radius > MAX_RADIUS:  # beyond it the stretched arm sags below its targets
        goal[:2] *= MAX_RADIUS / radius
    elif 0.0 < radius < MIN_RADIUS:  # nearer, the wrist folds into the arm
        goal[:2] *= MIN_RADIUS / radius
    q = inverse_kinematics(start, goal)
    delta = q - start
    peak = float(np.max(np.abs(delta))) / c.action_scale
    if peak > 1.0:
        delta = delta / peak
    return start + delta


def step_reference(env: Any) -> np.ndarray:
    """The joints a Cartesian step starts from: the joint targets (``"commanded"``) or the
    measured joint positions (``"measured"``), by ``env.config.cartesian_reference``.

    Why "measured": from the commanded tip, steps accumulate ahead of the real tip, which lags
    and overshoots it by up to 6-9 cm when the action flips (the controller benchmark), and
    the joint targets are not in the observation, so the same observation can mean the arm is
    about to travel several cm more: the state a learner sees is not Markov. From the measured
    joints (in the observation, up to its noise) the new joint targets are a function of the
    observation and the action, and the arm never runs more than one step ahead.
    """
    if env.config.cartesian_reference == "measured":
        return np.asarray(env.robot.joint_states()[0], dtype=float)
    return np.asarray(env.joint_targets, dtype=float)
