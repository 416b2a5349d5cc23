"""Experts that label states for behaviour cloning and DAgger (``demonstrations``): the
scripted planner (the default) or, in the Cartesian action mode, a proportional tip
controller that reads only the observation (``tip_controller`` for reach,
``carry_controller`` for pick, move and put).

Why a second expert: the planner acts from the simulator's state and in joint velocities, so
a reach actor cloned from it in the Cartesian mode (``env.ENV_VARIANTS``,
``learnable_cartesian_measured``) would have no labels in its own action space. The tip
controller's action is a function of the observation alone, so every DAgger label is exactly
what it would do in the visited state; with ``cartesian_reference="measured"`` it holds 10
steps at 2 cm on 0.96 of the 100 held-out scenes (README "Status and measured figures",
``benchmarks/cartesian_reach_controller.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: the named experts (``CommonConfig.expert``)
EXPERTS: tuple[str, ...] = ("planner", "tip_controller")
#: the observation's positions are in table sizes (``UR5eSuctionEnv.obs_scale``)
TABLE_SIZE = 0.6
#: where the suction and contact flags, p_eo, p_og and p_o lie in the paper's observation
#: (``env.OBS_LAYOUT``)
SUCTION, CONTACT, P_EO, P_OG, P_O = 12, 13, slice(14, 17), slice(21, 24), slice(24, 27)
#: the controller's defaults: the measured best of gains 0.3 / 0.7 / 1 (README)
TIP_GAIN, TIP_HOVER_M = 0.3, 0.05
#: the tip aims above the target until it is this close in x-y (m), then straight at it
TIP_ALIGN_M = 0.015
#: a full action is a tip step of ``cartesian_control``'s 2 cm
TIP_STEP_M = 0.02

#: the carry controller's defaults: its gain, the height (m) above the object's top and
#: above the goal at which the tip travels until aligned in x-y, and the x-y error (m) at
#: which suction turns on while descending onto the object
CARRY_GAIN, CARRY_HOVER_M, CARRY_SUCTION_XY_M = 0.5, 0.05, 0.01
#: while the held object is still this far (m) below its travel height, its x-y motion is
#: scaled by ``CARRY_LIFT_XY``: it rises before it crosses the table (no dragging)
CARRY_LIFT_M, CARRY_LIFT_XY = 0.02, 0.25

Expert = Callable[[np.ndarray], np.ndarray]


def check_expert(name: str) -> str:
    """``name`` if it is an expert, else a ValueError listing them."""
    if name not in EXPERTS:
        raise ValueError(f"expert must be one of {', '.join(EXPERTS)}, got {name!r}")
    return name


def tip_controller(gain: float = TIP_GAIN, hover: float = TIP_HOVER_M) -> Expert:
    """The proportional tip controller on the observation: the tip-to-goal vector
    p_eo + p_og (entries 14-16 and 21-23, in table sizes), aimed ``hover`` m above the target
    until the tip is within ``TIP_ALIGN_M`` of it in x-y or touching it, a = clip(gain * d /
    2 cm), never pushing down while touching, suction off. It reads only the paper's 37
    entries, so any observation option that appends to them gives it the same input."""
    def act(obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        to_goal = (o[P_EO] + o[P_OG]) * TABLE_SIZE
        touching = o[CONTACT] > 0.5
        if hover > 0 and np.linalg.norm(to_goal[:2]) > TIP_ALIGN_M and not touching:
            to_goal = to_goal + np.array([0.0, 0.0, hover])
        a = np.clip(gain * to_goal / TIP_STEP_M, -1.0, 1.0)
        if touching:
            a[2] = min(a[2], 0.0)
        return np.array([*a, -1.0], dtype=np.float32)
    return act


def carry_controller(gain: float = CARRY_GAIN, hover: float = CARRY_HOVER_M,
                     suction_xy: float = CARRY_SUCTION_XY_M) -> Expert:
    """The tip controller for pick, move and put: a function of the paper's 37 entries, so
    it is Markov in them and every DAgger label is exactly its action in the visited state.

    Not holding (the suction and contact flags not both set): aim at the object's top, read
    from the observation as its centre p_eo plus its height above the table (the object
    rests on the table, so its top lies twice its centre's height up: entry 26 is that
    height in table sizes), ``hover`` m above it until aligned in x-y within
    ``TIP_ALIGN_M``; suction on once within ``suction_xy`` in x-y, and never pushing down
    while touching. Holding: the object must go to the goal, so the tip moves by p_og
    (object to goal), travelling ``hover`` above the goal until aligned in x-y and rising
    first (x-y scaled by ``CARRY_LIFT_XY`` while more than ``CARRY_LIFT_M`` below the travel
    height); suction stays on (success is judged while held unless the env asks for a
    release). a = clip(gain * d / 2 cm), as ``tip_controller``."""
    def act(obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        held = o[SUCTION] > 0.5 and o[CONTACT] > 0.5
        if held:
            d = o[P_OG] * TABLE_SIZE
            if np.linalg.norm(d[:2]) > TIP_ALIGN_M:
                d = d + np.array([0.0, 0.0, hover])
                if d[2] > CARRY_LIFT_M:
                    d[:2] *= CARRY_LIFT_XY
            suction = 1.0
        else:
            top = o[P_EO] * TABLE_SIZE + np.array([0.0, 0.0, o[P_O][2] * TABLE_SIZE])
            touching = o[CONTACT] > 0.5
            d = top
            if np.linalg.norm(top[:2]) > TIP_ALIGN_M and not touching:
                d = top + np.array([0.0, 0.0, hover])
            suction = 1.0 if np.linalg.norm(top[:2]) <= suction_xy or touching else -1.0
        a = np.clip(gain * d / TIP_STEP_M, -1.0, 1.0)
        if not held and o[CONTACT] > 0.5:
            a[2] = min(a[2], 0.0)
        return np.array([*a, suction], dtype=np.float32)
    return act


def expert_for_episode(name: str, env: Any) -> Expert:
    """The expert ``name`` for one episode of ``env``, called after its reset: the planner
    (which plans from the simulator's state, ignoring the observation) or the tip controller
    (which needs the Cartesian action mode): ``tip_controller`` for reach, else
    ``carry_controller``."""
    check_expert(name)
    if name == "planner":
        from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

        planner = ScriptedPlanner(env)
        return lambda _obs: np.asarray(planner.act(), dtype=np.float32)
    mode = getattr(env.unwrapped.config, "action_mode", "joint")
    if mode != "cartesian":
        raise ValueError(f"the tip controller acts in the Cartesian action mode; the env's is "
                         f"{mode!r}")
    return tip_controller() if env.unwrapped.task == "reach" else carry_controller()
