"""A scripted reference executor: the paper's "simple motion planning interface".

It drives the env through the same 7-D action space a policy uses, from PyBullet inverse
kinematics: approach above the target, descend with suction on until it holds, lift, carry,
lower and (when the task asks for it) release. It proves that every task is solvable and that
success detection works, and its episodes seed a replay buffer (``collect_demonstrations``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p

from h2r_pipeline.robot_imitation.robot import (
    SUCTION_CUP_RADIUS,
    SUCTION_LENGTH,
    dh_forward_kinematics,
)

#: suction on / off values of the 7th action entry
SUCTION_ON = 1.0
SUCTION_OFF = -1.0

#: a demonstration (or DAgger) episode goes on until the goal has been held this many
#: consecutive steps (the authors' success rule), so the cloned actor sees how to stay there
DEMO_HOLD_STEPS = 10


@dataclass(frozen=True)
class PlannerConfig:
    """Heights and speeds of the scripted motion (metres, per env step)."""

    #: the descent to the grasp point starts this far above it
    hover: float = 0.03
    #: tip travel per step on straight segments (the joint-speed cap slows it where needed)
    step_length: float = 0.04
    #: slower final approach to contact
    contact_step: float = 0.012
    #: how far below the grasp point the descent aims (presses the cup onto the object) ...
    press_depth: float = 0.01
    #: ... but never closer to the table than this (m)
    table_margin: float = 0.006
    #: the held object's bottom passes this far above objects near its path ...
    clearance_margin: float = 0.02
    #: ... where "near" means footprints closer than this to the path (m)
    corridor_margin: float = 0.03
    #: and never lower than this above the table
    min_carry_height: float = 0.04
    #: put: the final straight descent onto the goal starts this far above it
    lower_height: float = 0.04
    #: a waypoint counts as reached within this distance (m)
    tolerance: float = 0.004
    #: joint-space moves slow down linearly within this distance of their waypoint (m) ...
    brake_distance: float = 0.06
    #: ... to no less than this fraction of full speed
    min_speed: float = 0.3
    #: the descent waits until the real tip is this close to the hover point (m)
    settle_tolerance: float = 0.006
    #: suction is switched on only with the tip this close (m, horizontally) to the grasp point
    suction_radius: float = 0.012


def _down_orientation(yaw: float) -> list[float]:
    """Tool frame pointing straight down, rotated by ``yaw`` about the vertical."""
    return list(p.getQuaternionFromEuler((math.pi, 0.0, yaw)))


class ScriptedPlanner:
    """Phase machine producing actions for one episode of ``UR5eSuctionEnv``."""

    def __init__(self, env: gym.Env, config: PlannerConfig = PlannerConfig()) -> None:
        self.env = env.unwrapped
        self.config = config
        home = dh_forward_kinematics(self.env.home, SUCTION_LENGTH)
        self._home_bearing = math.atan2(home[1, 3], home[0, 3])
        self._home_yaw = math.atan2(home[1, 0], home[0, 0])
        self.reset()

    def reset(self) -> None:
        """Start a new episode (call after ``env.reset``)."""
        self.phase = "approach"
        self.hold_offset: np.ndarray | None = None
        self.lift_point: np.ndarray | None = None
        self.clear_bottom: float | None = None
        self.hover_point: np.ndarray | None = None
        self.release_steps = 0

    # -- kinematics ----------------------------------------------------------------------------
    def _commanded_tip(self) -> np.ndarray:
        return dh_forward_kinematics(self.env.joint_targets, SUCTION_LENGTH)[:3, 3]

    def _ik(self, position: np.ndarray) -> np.ndarray:
        env = self.env
        robot = env.robot
        # keep the wrist's home yaw relative to the direction of the target from the base
        yaw = self._home_yaw + math.atan2(position[1], position[0]) - self._home_bearing
        orn = _down_orientation(yaw)
        rest = list(env.joint_targets)
        lower, upper = list(robot.lower), list(robot.upper)
        ranges = [u - lo for lo, u in zip(lower, upper, strict=True)]
        aim = np.asarray(position, dtype=float)
        best, best_err = np.asarray(rest), math.inf
        # PyBullet's IK starts from the simulated joint state; correct the aim point with
        # the DH forward kinematics of the answer until it lands within half a millimetre
        for _ in range(3):
            q = np.asarray(p.calculateInverseKinematics(
                robot.body, robot.tip_link, aim.tolist(), orn, lowerLimits=lower,
                upperLimits=upper, jointRanges=ranges, restPoses=rest, maxNumIterations=100,
                residualThreshold=1e-6, physicsClientId=env.client))[:6]
            miss = np.asarray(position) - dh_forward_kinematics(q, SUCTION_LENGTH)[:3, 3]
            err = float(np.linalg.norm(miss))
            if err < best_err:
                best, best_err = q, err
            if err < 5e-4:
                break
            aim = aim + miss
        return best

    def _joint_action(self, q_goal: np.ndarray, suction: float,
                      speed: float = 1.0) -> np.ndarray:
        """Velocity command moving the joint targets toward ``q_goal`` within the speed cap
        (``speed`` scales the cap down, e.g. to brake before a waypoint)."""
        scale = self.env.config.action_scale
        delta = np.asarray(q_goal) - self.env.joint_targets
        peak = float(np.max(np.abs(delta))) / (scale * speed)
        if peak > 1.0:
            delta = delta / peak
        return np.concatenate([delta / scale, [suction]]).astype(np.float32)

    def _toward(self, goal: np.ndarray, suction: float, step: float) -> tuple[np.ndarray, bool]:
        """One Cartesian step of the tip toward ``goal``; also whether it is there."""
        tip = self._commanded_tip()
        gap = goal - tip
        dist = float(np.linalg.norm(gap))
        waypoint = goal if dist <= step else tip + gap / dist * step
        return self._joint_action(self._ik(waypoint), suction), dist <= self.config.tolerance

    def _clearance(self, start: np.ndarray, goal: np.ndarray, radius: float,
                   floor: float) -> float:
        """Lowest height that clears, by ``clearance_margin``, every object (other than the
        target) whose footprint comes within ``radius`` + ``corridor_margin`` of the straight
        path from ``start`` to ``goal``; at least ``floor``."""
        env, cfg = self.env, self.config
        a, b = np.asarray(start[:2]), np.asarray(goal[:2])
        ab = b - a
        held = env.target_object
        top = floor
        for obj in env.layout.objects:
            if obj.body == held.body:
                continue
            aabb_lo, aabb_hi = p.getAABB(obj.body, physicsClientId=env.client)
            centre = (np.asarray(aabb_lo[:2]) + np.asarray(aabb_hi[:2])) / 2
            t = float(np.clip(np.dot(centre - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0, 1))
            gap = float(np.linalg.norm(centre - (a + t * ab)))
            if gap <= obj.radius + radius + cfg.corridor_margin:
                top = max(top, aabb_hi[2] + cfg.clearance_margin)
        return top

    def _joint_move(self, goal: np.ndarray, suction: float,
                    brake: bool = False) -> tuple[np.ndarray, bool]:
        """One step of a joint-space move to ``goal`` (all joints finish together, so the
        tool keeps pointing down and the tip path stays within millimetres of a line)."""
        cfg = self.config
        dist = float(np.linalg.norm(self._commanded_tip() - goal))
        # brake over the last few centimetres: the PD-tracked arm overshoots a hard stop
        speed = float(np.clip(dist / cfg.brake_distance, cfg.min_speed, 1.0)) if brake else 1.0
        return self._joint_action(self._ik(goal), suction, speed), dist <= cfg.tolerance

    # -- phases --------------------------------------------------------------------------------
    def _recover_phase(self, st: dict[str, Any]) -> None:
        """Move the phase to where the state is when someone else drives (DAgger labels):
        a held target skips to the lift, a target lost while carrying restarts the approach.
        On the planner's own trajectory neither happens before its own transitions."""
        env = self.env
        if env.task == "reach":
            return
        if st["held"] and self.phase in ("approach", "descend"):
            self.hold_offset = st["p_e"] - st["p_o"]
            self.phase = "lift"
        elif not st["held"] and self.phase in ("lift", "carry", "lower"):
            self.phase = "approach"
            self.hold_offset = self.lift_point = self.clear_bottom = self.hover_point = None

    def act(self) -> np.ndarray:
        """The action for the env's current state: its phase's, or the next phase's when that
        phase has just ended (approach, descend, touch for reach; lift, carry, lower, release)."""
        env = self.env
        st = env._task_state()
        self._recover_phase(st)
        if self.phase == "approach" and (action := self._approach(st)) is not None:
            return action
        if self.phase == "descend" and (action := self._descend(st)) is not None:
            return action
        if self.phase == "touch":  # reach: keep the tip on the grasp point
            return self._toward(st["p_grasp"] - np.array([0.0, 0.0, 0.002]), SUCTION_OFF,
                                self.config.contact_step)[0]
        offset = self.hold_offset if self.hold_offset is not None else np.zeros(3)
        goal_tip = st["p_g"] + offset
        if env.task == "pick":
            return self._joint_move(goal_tip, SUCTION_ON)[0]
        clear_z = self._carry_tip_height(st, offset)
        if self.phase == "lift" and (action := self._lift(clear_z)) is not None:
            return action
        if self.phase == "carry" and (action := self._carry(goal_tip, clear_z)) is not None:
            return action
        if self.phase == "lower" and (action := self._lower(goal_tip)) is not None:
            return action
        # release: suction off and keep still
        return self._joint_action(env.joint_targets, SUCTION_OFF)

    def _approach(self, st: dict[str, Any]) -> np.ndarray | None:
        """Hover above the target; None once settled there (the phase becomes descend)."""
        cfg, grasp = self.config, st["p_grasp"]
        if self.hover_point is None:
            # come down onto the target from above its tall neighbours
            z = self._clearance(grasp, grasp, SUCTION_CUP_RADIUS, grasp[2] + cfg.hover)
            self.hover_point = np.array([grasp[0], grasp[1], z])
        action, done = self._joint_move(self.hover_point, SUCTION_OFF, brake=True)
        # wait until the arm has caught up with its targets before going down
        # (another driver may have brought the tip below the hover point already)
        low = (st["p_e"][2] < self.hover_point[2] - 0.01
               and np.linalg.norm(st["p_e"][:2] - grasp[:2]) <= cfg.suction_radius)
        settled = done and np.linalg.norm(st["p_e"] - self.hover_point) <= cfg.settle_tolerance
        if not (settled or low):
            return action
        self.phase = "descend"
        return None

    def _descend(self, st: dict[str, Any]) -> np.ndarray | None:
        """Press onto the target; None once it is held (or touched, for reach)."""
        env, cfg, grasp = self.env, self.config, st["p_grasp"]
        held = env.robot.suction.held_body
        if held is not None and held != env.target:
            return self._joint_action(env.joint_targets, SUCTION_OFF)  # wrong object
        if st["held"] or (env.task == "reach" and st["touching"]):
            self.hold_offset = st["p_e"] - st["p_o"]
            self.phase = "touch" if env.task == "reach" else "lift"
            return None
        suction = SUCTION_OFF if env.task == "reach" else SUCTION_ON
        # suction only right above the target, so a neighbour is never grabbed
        aligned = np.linalg.norm(st["p_e"][:2] - grasp[:2]) <= cfg.suction_radius
        # press onto the object, but never the cup onto the table beside a thin one
        target = grasp - np.array([0.0, 0.0, cfg.press_depth])
        target[2] = max(target[2], env.scene_config.table_height + cfg.table_margin)
        high = self._commanded_tip()[2] - grasp[2] > cfg.hover + 0.01
        return self._toward(target, suction if aligned else SUCTION_OFF,
                            cfg.step_length if high else cfg.contact_step)[0]

    def _carry_tip_height(self, st: dict[str, Any], offset: np.ndarray) -> float:
        """Tip height at which the held object's bottom clears the objects along the way."""
        env = self.env
        if self.clear_bottom is None:
            floor = env.scene_config.table_height + self.config.min_carry_height
            self.clear_bottom = self._clearance(st["p_o"], st["p_g"], env.target_object.radius,
                                                floor)
        return self.clear_bottom + env.target_object.half_height + offset[2]

    def _lift(self, clear_z: float) -> np.ndarray | None:
        """Straight up from where the object was grabbed; None once high enough to carry."""
        if self.lift_point is None:
            tip = self._commanded_tip()
            self.lift_point = np.array([tip[0], tip[1], clear_z])
        action, done = self._joint_move(self.lift_point, SUCTION_ON)
        # the lift is about height: a tip that is high enough anywhere goes on to carry
        if not done and self._commanded_tip()[2] < clear_z - self.config.tolerance:
            return action
        self.phase = "carry"
        return None

    def _carry(self, goal_tip: np.ndarray, clear_z: float) -> np.ndarray | None:
        """Move: to the goal. Put: above the goal at the carry height; None once there."""
        if self.env.task == "move":
            return self._joint_move(goal_tip, SUCTION_ON)[0]
        carry_z = max(goal_tip[2] + self.config.lower_height, clear_z)
        action, done = self._joint_move(np.array([goal_tip[0], goal_tip[1], carry_z]),
                                        SUCTION_ON)
        # already above the goal, lower than the carry height: go straight down
        above = np.linalg.norm(self._commanded_tip()[:2] - goal_tip[:2]) <= self.config.tolerance
        if not (done or above):
            return action
        self.phase = "lower"
        return None

    def _lower(self, goal_tip: np.ndarray) -> np.ndarray | None:
        """Down onto the goal; None once there if the put needs a release."""
        action, done = self._toward(goal_tip, SUCTION_ON, self.config.step_length)
        if not done or not self.env.config.put_requires_release:
            return action
        self.phase = "release"
        return None

def run_planner_episode(env: gym.Env, seed: int, config: PlannerConfig = PlannerConfig(),
                        record: bool = False) -> dict[str, Any]:
    """Run one seeded episode with the scripted planner.

    Returns success, termination reason, steps, return, final and best distance, and with
    ``record`` the transitions (obs, action, reward, next_obs, done) as arrays.
    """
    obs, info = env.reset(seed=seed)
    planner = ScriptedPlanner(env, config)
    total, steps = 0.0, 0
    trans: dict[str, list] = {"obs": [], "action": [], "reward": [], "next_obs": [], "done": [],
                              "truncated": []}
    while True:
        action = planner.act()
        next_obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        if record:
            trans["obs"].append(obs)
            trans["action"].append(action)
            trans["reward"].append(reward)
            trans["next_obs"].append(next_obs)
            # 'done' marks true terminations only: a timeout is not a terminal state
            trans["done"].append(bool(terminated))
            trans["truncated"].append(bool(truncated))
        obs = next_obs
        if terminated or truncated:
            break
    result: dict[str, Any] = {
        "seed": seed, "task": env.unwrapped.task, "is_success": bool(info["is_success"]),
        "termination_reason": info["termination_reason"], "steps": steps, "return": total,
        "final_distance": info["final_distance"], "best_distance": info["best_distance"],
        "target": info["target"], "place": info["place"],
    }
    if record:
        result["transitions"] = {
            "obs": np.asarray(trans["obs"], dtype=np.float32),
            "action": np.asarray(trans["action"], dtype=np.float32),
            "reward": np.asarray(trans["reward"], dtype=np.float32),
            "next_obs": np.asarray(trans["next_obs"], dtype=np.float32),
            "done": np.asarray(trans["done"], dtype=bool),
            "terminated": np.asarray(trans["done"], dtype=bool),
            "truncated": np.asarray(trans["truncated"], dtype=bool),
        }
    return result


def collect_demonstrations(env: gym.Env, n_episodes: int, seed: int,
                           config: PlannerConfig = PlannerConfig()) -> list[dict[str, np.ndarray]]:
    """Planner episodes as transition arrays for replay-buffer seeding.

    Episode ``i`` uses seed ``seed + i``; each item has ``obs`` (T, 37), ``action`` (T, 7),
    ``reward`` (T,), ``next_obs`` (T, 37), ``done`` (T,: true terminations, the same as
    ``terminated``), ``truncated`` (T,: the timeout step) and ``is_success`` (a 0-d bool).
    Observations are whatever ``env`` returns (wrap it in ``WelfordNormalize`` to store
    normalised ones).
    """
    out = []
    for i in range(n_episodes):
        res = run_planner_episode(env, seed + i, config, record=True)
        item = dict(res["transitions"])
        item["is_success"] = np.asarray(res["is_success"])
        out.append(item)
    return out


class PlannerDriver:
    """The scripted planner as an observation-to-action policy for evaluation code that
    resets and steps the env itself (``evaluation.evaluate_policy_thresholds``).

    ``make_env`` builds the env through ``factory`` and remembers it; every reset of that env
    starts a fresh planner episode, so ``act`` always plans for the current episode.
    """

    algorithm = "scripted_planner"

    def __init__(self, factory: Any, config: PlannerConfig = PlannerConfig()) -> None:
        self.factory = factory
        self.config = config
        self.planner: ScriptedPlanner | None = None

    def make_env(self) -> gym.Env:
        driver = self

        class _Resetting(gym.Wrapper):
            def reset(self, **kwargs: Any):
                out = self.env.reset(**kwargs)
                driver.planner = ScriptedPlanner(self.env, driver.config)
                return out

        return _Resetting(self.factory())

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.planner is None:
            raise RuntimeError("reset the env made by make_env() before asking for an action")
        return self.planner.act()


def holding_env_kwargs(env_kwargs: dict[str, Any],
                       hold_steps: int = DEMO_HOLD_STEPS) -> dict[str, Any]:
    """``env_kwargs`` for demonstration and DAgger envs: episodes end only after the goal is
    held ``hold_steps`` consecutive steps (never fewer than the given config asks for).

    Demonstrations that stop at their first step within the threshold never show a goal being
    held, and an actor cloned from them crosses the goal and moves on.
    """
    from h2r_pipeline.robot_imitation.env import EnvConfig

    out = dict(env_kwargs)
    config = out.get("config") or EnvConfig()
    out["config"] = replace(config, success_hold_steps=max(config.success_hold_steps, hold_steps))
    return out
