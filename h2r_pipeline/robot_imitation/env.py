"""The robot imitation world of Sec. 3.3: a UR5e with suction at a cluttered table.

State (Table 1), action (Eq. 6), rewards and penalties (Table 2, Eq. 7) and the termination
rules of the paper; the simulation constants follow the authors' code. ``UR5eSuctionEnv`` is
registered as ``h2r/UR5eSuction-v0`` on import of ``h2r_pipeline.robot_imitation``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p

from h2r_pipeline import shapes, vocabulary
from h2r_pipeline.robot_imitation import cartesian_control as cc
from h2r_pipeline.robot_imitation import rewards as rw
from h2r_pipeline.robot_imitation.robot import HOME_JOINTS, UR5eSuction
from h2r_pipeline.robot_imitation.scene import Layout, Scene, SceneConfig, grasp_offset

TASKS: tuple[str, ...] = vocabulary.PRIMITIVES
TERMINATION_REASONS: tuple[str, ...] = (
    "success", "collision_ground", "collision_self", "joint_limit", "workspace", "timeout")
OBS_SIZE = 37

#: the learnable variant's env options (docstring "Deviations"): not the paper's env
LEARNABLE_ENV_KWARGS: dict[str, object] = {"reward_config": "goal",
                                           "terminate_on_success": False}
#: the learnable variant with Cartesian tip actions (docstring "Deviations"): the env of the
#: from-scratch reach runs and of tier 1 of the DRL comparison
LEARNABLE_CARTESIAN_ENV_KWARGS: dict[str, object] = {**LEARNABLE_ENV_KWARGS,
                                                     "action_mode": "cartesian"}
#: it with each tip step starting from the measured tip (docstring "Deviations"), so that the
#: next joint targets depend only on the observed state and the action
LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS: dict[str, object] = {
    **LEARNABLE_CARTESIAN_ENV_KWARGS, "cartesian_reference": "measured"}
#: it with reach's suction signal ignored (docstring "Deviations"): reach is done by touching,
#: and a grab at the first touch froze the task error wherever the cup had landed
LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS: dict[str, object] = {
    **LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS, "reach_suction": False}
#: named training envs (``--env`` of the benchmarks, ``env_variant`` of the DRL comparison)
ENV_VARIANTS: dict[str, dict[str, object]] = {
    "paper": {}, "learnable": LEARNABLE_ENV_KWARGS,
    "learnable_cartesian": LEARNABLE_CARTESIAN_ENV_KWARGS,
    "learnable_cartesian_measured": LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS,
    "learnable_cartesian_measured_nosuction": LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS}
#: env options that change the policy's interface (its action), so that evaluation and
#: execution must rebuild the env with them (``interface_kwargs``)
INTERFACE_OPTIONS: tuple[str, ...] = ("action_mode", "cartesian_reference", "reach_suction")


def interface_kwargs(env_kwargs: dict[str, object] | None) -> dict[str, object]:
    """The options of a training env that its policy needs wherever it runs (evaluation,
    execution): the action mode; the reward and termination options are training's own."""
    return {k: v for k, v in (env_kwargs or {}).items() if k in INTERFACE_OPTIONS}

#: (name, first index, size) of each block of the observation, in order (Table 1)
OBS_LAYOUT: tuple[tuple[str, int, int], ...] = (
    ("joint_positions", 0, 6),
    ("joint_velocities", 6, 6),
    ("suction_contact", 12, 2),
    ("p_eo", 14, 3),
    ("R_o", 17, 4),
    ("p_og", 21, 3),
    ("p_o", 24, 3),
    ("p_g", 27, 3),
    ("previous_action", 30, 7),
)


@dataclass(frozen=True)
class EnvConfig:
    """Simulation, control and task constants (defaults: the paper, else the authors' code)."""

    #: physics time step (s) and simulation steps per env step (authors: 1/400 s, 5 + 5)
    sim_dt: float = 1.0 / 400.0
    substeps: int = 10
    #: constraint solver iterations (the authors' env effectively runs PyBullet's 50)
    solver_iterations: int = 50
    #: joint target change per step at action 1 (rad), Eq. (6) with dt folded in
    action_scale: float = 0.03
    #: "joint" (Eq. 6, the paper) or "cartesian": tip xyz steps + suction, cup kept pointing
    #: down by inverse kinematics (``cartesian_control``; not the paper's, see "Deviations")
    action_mode: str = "joint"
    #: where a cartesian step starts: "commanded" (the joint targets' tip; the first version)
    #: or "measured" (the measured joints' tip: the next targets depend only on the observed
    #: state and the action; ``cartesian_control.step_reference``, see "Deviations")
    cartesian_reference: str = "commanded"
    #: tip step (m) per step at action 1 in the cartesian mode (within ``action_scale``)
    cartesian_step: float = 0.02
    #: suction turns on when the 7th action value exceeds this
    suction_threshold: float = 0.04
    #: False: in reach the suction signal is ignored and suction stays off (reach is done by
    #: touching; not the paper's, see "Deviations"); other tasks always use it
    reach_suction: bool = True
    #: PD gains of PyBullet's position controller
    position_gain: float = 1.0
    velocity_gain: float = 1.0
    #: episode length T_max
    max_steps: int = 100
    #: success threshold tau_d (m)
    tau_d: float = 0.02
    #: consecutive success steps that end an episode (paper 1; authors 10)
    success_hold_steps: int = 1
    #: success ends the episode (the paper). False (with ``reward_config="goal"``): the
    #: episode goes on to T_max or a failure, paying for every step the goal is held (the
    #: learnable variant; not the paper's, see "Deviations" in the class docstring)
    terminate_on_success: bool = True
    #: put counts as done only once the object is released (the authors require suction on)
    put_requires_release: bool = False
    #: uniform observation noise half-widths (Table 1); ``obs_noise=False`` turns them off
    obs_noise: bool = True
    noise_joint_position: float = 0.005
    noise_joint_velocity: float = 0.05
    noise_other: float = 0.005
    #: uniform noise on the home joints at reset (rad)
    init_joint_noise: float = 0.02
    #: start joints (None: the UR5e home pose)
    home_joints: tuple[float, ...] | None = None
    #: joints must stay this far (rad) inside their limits
    joint_limit_margin: float = 0.005
    #: workspace height range above the table top (m); x-y is the table
    workspace_z: tuple[float, float] = (-0.05, 0.7)
    #: goal heights: pick lifts the object, move holds it above the place (object bottom, m)
    pick_height: float = 0.15
    move_height: float = 0.15
    #: put: object bottom this far above the place's support surface (m)
    put_clearance: float = 0.015
    #: a contact counts when the bodies are this close (m)
    contact_tolerance: float = 0.002
    #: simulation steps after a reset (objects are posed at rest, so one is enough)
    settle_steps: int = 1
    #: camera image size for ``render_mode="rgb_array"``
    render_width: int = 640
    render_height: int = 480


class UR5eSuctionEnv(gym.Env):
    """UR5e + suction imitation of one primitive (reach, pick, move, put) at a cluttered table.

    ## Description
    A UR5e arm with a suction cup (base at the origin, facing -y) and a square table in front
    of it (``SceneConfig``: 60 x 60 cm centred at (0, -0.5), top at z = 0) with 19 objects
    from the training object set. The task names a target object and, for move and put, a
    placeable: reach touches the target's top; pick lifts it 15 cm; move carries it 15 cm above
    the place; put lowers it to 1.5 cm above the place's support surface (bowl floor, plate).
    ``command="put red block into yellow bowl"`` sets task, target and place.

    ## Action Space
    ``Box(-1, 1, (7,), float32)``. Entries 0-5 are joint velocities: the position target moves
    by ``action * action_scale`` (0.03 rad) per step (Eq. 6), clipped to the joint limits and
    tracked by PyBullet's PD position controller. Entry 6 is the suction signal: on when above
    ``suction_threshold`` (0.04). Suction grabs a movable object only while the cup touches it.

    ## Observation Space
    ``Box(-inf, inf, (37,), float32)``; positions are relative to the table centre at table
    height and, like the vectors, divided by the table size. Noise is uniform (Table 1).

    | index | meaning                                   | min  | max | unit        | noise  |
    |-------|-------------------------------------------|------|-----|-------------|--------|
    | 0-5   | joint positions j_t                       | -2pi | 2pi | rad         | 0.005  |
    | 6-11  | joint velocities j'_t                     | -pi  | pi  | rad/s       | 0.05   |
    | 12    | suction on                                | 0    | 1   | flag        | 0.005  |
    | 13    | cup in contact with (or holding) target   | 0    | 1   | flag        | 0.005  |
    | 14-16 | p_eo = p_o - p_e                          | -2   | 2   | table sizes | 0.005 m|
    | 17-20 | R_o object quaternion (x, y, z, w)        | -1   | 1   |             | 0.005  |
    | 21-23 | p_og = p_g - p_o                          | -2   | 2   | table sizes | 0.005 m|
    | 24-26 | p_o object position                       | -2   | 2   | table sizes | 0.005 m|
    | 27-29 | p_g goal position                         | -2   | 2   | table sizes | 0.005 m|
    | 30-36 | previous action a_{t-1}                   | -1   | 1   |             | none   |

    p_o is the target's centre; p_g is where that centre must go (for reach: the target's grasp
    point, its top). ``WelfordNormalize`` standardises observations (Eqs. 4-5).

    ## Rewards
    Table 2 and Eq. (7) (``rewards.compute_reward``), total divided by 10; every term is in
    ``info`` under its name (``rewards.TERM_NAMES``). ``reward_config`` picks the paper's
    constants (default), ``"authors"`` or a ``RewardConfig``.

    ## Starting State
    The home pose (pi/2, -pi/2, pi/2, -pi/2, 3pi/2, 0) plus uniform joint noise, suction off;
    objects drawn, coloured and placed upright at random yaw at least 1 cm apart, over the
    whole 60 x 60 cm table. The task objects (target and place) are restricted, unlike the
    paper, which randomises them over the whole workspace (``SceneConfig``; together they
    leave about 69% of the table to the target):

    * 0.30-0.72 m from the base axis: nearer, a top-down suction grasp puts the wrist over
      the base (the UR5e's shoulder singularity); farther, the 0.85 m arm minus the suction
      cup and the object's height cannot point the cup straight down at the object's top;
    * bearings -130 to -50 degrees (the table spans about -146 to -34): the table's near
      corners lie beside the base, where the same two limits bite first;
    * the place within 60 degrees of base rotation from the target: at the 0.03 rad/step joint
      speed cap, 60 degrees of base rotation alone take 35 of the 100 steps (T_max), and
      approach, grasp, lift and lowering need most of the rest.

    These keep every task solvable within T_max by the scripted planner, which generates the
    demonstrations; the distractors, and the rest of the scene, use the whole table. ``reset(seed=...)`` reproduces the scene; ``options``
    may give ``joint_positions`` to start elsewhere. Each reset starts from a freshly built
    physics world (``_build_world``), so the same seed and actions replay the same episode.

    ## Episode End
    Termination: success (the task error ``distance`` <= tau_d with the target touched (reach)
    or held by suction (pick, move, put), for ``success_hold_steps`` steps); the robot touches
    the table/ground or itself; a joint reaches its limit; the end-effector or target leaves the
    workspace (the table in x-y, ``workspace_z`` in height). Truncation: ``max_steps`` (100)
    steps, with the step-limit penalty. ``info["termination_reason"]`` names the cause.

    ## Arguments
    ``task``, ``n_objects``, ``command``, ``target_object`` (a phrase such as "red block"),
    ``goal`` (a place phrase or an (x, y, z) centre goal), ``obs_noise``, ``tau_d``,
    ``render_mode`` (None or "rgb_array", 640 x 480), ``reward_config``, ``max_steps``,
    ``object_set``, ``scene_config``, ``config`` (``EnvConfig``), ``terminate_on_success``.

    ## Deviations for learning (named options; the defaults are the paper's)
    ``LEARNABLE_ENV_KWARGS`` = ``reward_config="goal"``, ``terminate_on_success=False``. Why:
    with Table 2 the per-step reward is positive near the target (about 0.5-0.7 while
    touching it) and success ends the episode, so hovering in contact just outside tau_d
    pays more than succeeding; and a success rule of "held 10 steps" is not Markov in a state
    without the hold count. The goal reward (``rewards.goal_reward``, per step in [0, 3]) pays
    most for every step the goal is held, and the episode runs to T_max, so holding needs no
    hidden counter. Failures (collisions with the ground or the robot, joint limits,
    workspace) still end an episode and forfeit its remaining reward. Evaluation (Table 7)
    is unchanged: the paper's env, success held 10 steps. Observation, action, T_max and
    control period are the paper's. Measured (benchmarks/rl_time_to_success.py --env
    learnable, SAC [64, 64], gamma 0.95, from scratch): over 20k steps the training return
    rose from about 41 to 65 per episode, failures gave way to timeouts and the final
    distance fell from 46 to 22 cm, but no held-out scene was solved at 2 cm (0/30 at 10k
    and 20k steps); 200k steps did not fit this session's shared 2 cores.

    ``LEARNABLE_CARTESIAN_ENV_KWARGS`` adds ``action_mode="cartesian"`` (``cartesian_control``):
    the action is ``Box(-1, 1, (4,))``, a tip step of up to ``cartesian_step`` (2 cm) in x, y, z
    and the suction signal; inverse kinematics on the DH model turns the step into joint
    targets with the cup pointing straight down, and no joint moves more than Eq. (6)'s cap
    (0.03 rad) a step, so the arm is no faster. The commanded tip stays 1.2 cm above the
    table, 2 cm inside its edges and 0.28-0.73 m from the base axis, and brakes near the
    table. Why: with joint velocities a learner must find the arm's kinematics before it can
    move the cup toward a point, and the paper-faithful and learnable joint-action runs never
    got there (above); the floor, ring and brake remove the failures that ended most of the
    first Cartesian learner's episodes (cup on the table, tip out of the workspace). The
    observation keeps Table 1's layout: a_{t-1} is stored as 7 values (tip step, three zeros,
    suction). A policy trained in this mode records it in ``policy.json`` (``env_kwargs``);
    evaluation and execution rebuild its env with ``interface_kwargs`` of those options (the
    action mode only: the reward and termination stay the paper's, success held 10 steps).
    Measured (SAC [64, 64], gamma 0.95, from scratch, README "Status"): over 10k steps the
    training return rose from 64 to 78.5 and the median final distance fell from 32 to 11 cm,
    but 0/30 held-out scenes were solved at 2 cm; the issue's bar (>= 90% within 200k steps)
    was not reached in this session.

    ``LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS`` (variant ``learnable_cartesian_measured``) adds
    ``cartesian_reference="measured"``: a tip step starts from the tip of the measured joints
    instead of that of the joint targets (``cartesian_control.step_reference``), and the
    joint change is capped from them. Why: from the commanded tip the steps run ahead of the
    arm, which lags and overshoots by up to 6-9 cm when the action flips, and the joint
    targets are not in the observation, so one observation could mean the arm still has
    several cm to travel: the state was not Markov. From the measured joints (observed, up to
    Table 1's noise) the next targets are a function of the observation and the action. A
    zero action still holds the tip (no creep under gravity; tested). The option is part of
    the policy's interface (``INTERFACE_OPTIONS``): evaluation and execution rebuild it.
    Measured (``benchmarks/cartesian_reach_controller.py``, 20 held-out scenes, held 10 steps
    at 2 cm): gain 1 straight at the target 0.55 -> 0.75, real tip behind its target 90th
    percentile 4.1 -> 1.0 cm (max 9.0 -> 4.1); gain 0.3 from 5 cm above 0.90 -> 1.00.

    ``LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS`` (variant
    ``learnable_cartesian_measured_nosuction``) adds ``reach_suction=False``: in reach the
    suction signal is ignored, so the cup can touch the target but never grab it (the action
    keeps its size; a_{t-1} keeps the value sent). Why: reach is done by touching the target's
    top, and the success rule counts a held target as touched, so a policy whose suction
    output hovers near the 0.04 threshold grabbed the target at its first touch wherever the
    cup had landed; the target then moved with the cup and the task error froze (SAC at 20k
    steps, ``progress_funnel_touch``: 7 of 12 held-out episodes grabbed it, 3 of them frozen
    2-7 cm off; with ``progress_funnel``, 26 of 30 ended holding it). Part of the policy's
    interface (``INTERFACE_OPTIONS``), so evaluation and execution rebuild it.

    ## Version History
    * v0: first version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(self, task: str = "pick", n_objects: int | None = None,
                 command: str | None = None, target_object: str | None = None,
                 goal: str | Sequence[float] | None = None, obs_noise: bool | None = None,
                 tau_d: float | None = None, render_mode: str | None = None,
                 reward_config: rw.RewardConfig | str | None = None,
                 max_steps: int | None = None, object_set: str | None = None,
                 scene_config: SceneConfig | None = None,
                 config: EnvConfig | None = None,
                 terminate_on_success: bool | None = None,
                 action_mode: str | None = None,
                 cartesian_reference: str | None = None,
                 reach_suction: bool | None = None) -> None:
        super().__init__()
        cfg = config or EnvConfig()
        overrides = {k: v for k, v in (("obs_noise", obs_noise), ("tau_d", tau_d),
                                       ("max_steps", max_steps),
                                       ("terminate_on_success", terminate_on_success),
                                       ("action_mode", action_mode),
                                       ("cartesian_reference", cartesian_reference),
                                       ("reach_suction", reach_suction))
                     if v is not None}
        self.config = replace(cfg, **overrides)
        if self.config.action_mode not in cc.ACTION_MODES:
            raise ValueError(f"action_mode must be one of {', '.join(cc.ACTION_MODES)}, got "
                             f"{self.config.action_mode!r}")
        if self.config.cartesian_reference not in cc.CARTESIAN_REFERENCES:
            raise ValueError("cartesian_reference must be one of "
                             f"{', '.join(cc.CARTESIAN_REFERENCES)}, got "
                             f"{self.config.cartesian_reference!r}")
        scfg = scene_config or SceneConfig()
        scene_over = {k: v for k, v in (("n_objects", n_objects), ("object_set", object_set))
                      if v is not None}
        self.scene_config = replace(scfg, **scene_over)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if isinstance(reward_config, str) or reward_config is None:
            reward_config = rw.RewardConfig.named(reward_config or "paper")
        self.reward_config: rw.RewardConfig = reward_config
        self.reward_progress = 0.0

        self.command = command
        self.target_spec: tuple[str, str] | None = None
        self.place_spec: tuple[str, str] | None = None
        self.goal_position: np.ndarray | None = None
        if command is not None:
            parsed = vocabulary.parse_command(command)
            if parsed.primitive == "none":
                raise ValueError(f"command {command!r} ({parsed.action}) is not a robot "
                                 "primitive")
            if target_object is not None or goal is not None:
                raise ValueError("give either command or target_object/goal, not both")
            task = parsed.primitive
            target_object, goal = parsed.object, parsed.target
        if task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
        self.task = task
        if target_object is not None:
            self.target_spec = _phrase(target_object)
        if goal is not None:
            if task not in ("move", "put"):
                raise ValueError(f"task {task!r} takes no goal, got {goal!r}")
            if isinstance(goal, str):
                self.place_spec = _phrase(goal)
            else:
                g = np.asarray(goal, dtype=float)
                if g.shape != (3,):
                    raise ValueError(f"goal position must be (x, y, z), got {goal!r}")
                self.goal_position = g

        c = self.config
        self.client = p.connect(p.DIRECT)
        self._build_world()
        self.home = np.array(c.home_joints if c.home_joints is not None else HOME_JOINTS)
        lo, hi = self.scene.table_bounds
        th = self.scene_config.table_height
        self.ws_low = np.array([lo[0], lo[1], th + c.workspace_z[0]])
        self.ws_high = np.array([hi[0], hi[1], th + c.workspace_z[1]])
        self.ws_centre = np.array([*self.scene_config.table_centre, th])
        self.obs_scale = self.scene_config.table_size

        self.action_space = gym.spaces.Box(
            -1.0, 1.0, (cc.ACTION_SIZES[self.config.action_mode],), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), dtype=np.float32)

        self.layout = Layout()
        self.joint_targets = self.home.copy()
        self._reset_episode_state()
        #: why the current episode ended (a termination reason), None while it runs
        self._episode_over: str | None = None

    def _build_world(self) -> None:
        """Empty the physics world and build table, object pool and robot afresh.

        Every used world is rebuilt before a reset: re-posing bodies in a world that has run
        left Bullet's contact manifolds, pair caches and solver warm starts of earlier episodes
        behind, so two resets with one seed differed by ~1e-5 m and outcomes depended on the
        order of episodes. A rebuilt world makes an episode a function of its seed and actions.
        """
        c, cl = self.config, self.client
        p.resetSimulation(physicsClientId=cl)
        p.setTimeStep(c.sim_dt, physicsClientId=cl)
        p.setPhysicsEngineParameter(numSolverIterations=c.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=cl)
        p.setGravity(0, 0, -9.81, physicsClientId=cl)
        self.scene = Scene(cl, self.scene_config)
        self.robot = UR5eSuction(cl, position_gain=c.position_gain,
                                 velocity_gain=c.velocity_gain)
        for link in (-1, self.robot.link_ids["shoulder_link"]):
            p.setCollisionFilterPair(self.robot.body, self.scene.plane, link, -1, 0,
                                     physicsClientId=cl)
        self._world_used = False

    # -- episode state -----------------------------------------------------------------------
    def _reset_episode_state(self) -> None:
        self.steps = 0
        self.success_count = 0
        self.prev_actions = [np.zeros(7), np.zeros(7)]  # a_{t-1}, a_{t-2}
        self.prev_r_interaction = 0.0
        self.best_distance = math.inf
        self.ready_distance = math.inf
        self._contacts: list[tuple] = []
        self.goal = np.zeros(3)
        self.pick_goal: np.ndarray | None = None

    @property
    def target(self) -> int:
        """Body id of the target object."""
        return self.layout.objects[self.layout.target].body

    @property
    def target_object(self):
        return self.layout.objects[self.layout.target]

    @property
    def place_object(self):
        return None if self.layout.place is None else self.layout.objects[self.layout.place]

    def set_reward_progress(self, progress: float) -> None:
        """Training progress in [0, 1]: anneals the approach weights of Table 2."""
        self.reward_progress = float(np.clip(progress, 0.0, 1.0))

    # -- gym API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open("reset")
        super().reset(seed=seed)
        options = options or {}
        c = self.config
        self._reset_episode_state()
        self._episode_over = None
        if self._world_used:
            self._build_world()
        self._world_used = True
        self.robot.reset_suction()
        # draw the start noise even when the start is given, so a seed gives one layout
        q = self.home + self.np_random.uniform(-c.init_joint_noise, c.init_joint_noise, 6)
        if "joint_positions" in options:
            q = np.asarray(options["joint_positions"], dtype=float).reshape(6)
        self.robot.reset_joints(q)
        self.joint_targets = q.copy()
        draw_place = self.task in ("move", "put") and self.goal_position is None
        self.layout = self.scene.sample_layout(
            self.np_random, self.task, self.target_spec,
            self.place_spec if draw_place else None, draw_place=draw_place)
        self.scene.settle(c.settle_steps)
        if self.task == "pick":
            pos, _ = p.getBasePositionAndOrientation(self.target, physicsClientId=self.client)
            self.pick_goal = np.array(pos) + np.array([0.0, 0.0, c.pick_height])
        self._contacts = p.getContactPoints(bodyA=self.robot.body, physicsClientId=self.client)
        state = self._task_state()
        self.best_distance = math.inf
        return self._observation(state), self._info(state, None, {}, False)

    def step(self, action):
        """One control step. A non-finite action (inf or NaN) raises ValueError, before any
        clipping; stepping an episode that ended (terminated or truncated) raises RuntimeError
        until ``reset`` (gymnasium leaves that undefined; here it is an error, so a loop that
        forgot to reset fails instead of scoring steps past the end)."""
        self._check_open("step")
        if self._episode_over:
            raise RuntimeError(f"step() after the episode ended ({self._episode_over}); call "
                               "reset() first")
        c = self.config
        size = self.action_space.shape[0]
        raw = np.asarray(action, dtype=np.float64).reshape(size)
        if not np.all(np.isfinite(raw)):
            raise ValueError(f"action has non-finite values (inf or NaN): {raw}; an action is "
                             f"{size} finite numbers in [-1, 1]")
        a = np.clip(raw, -1.0, 1.0)
        if c.action_mode == "cartesian":
            targets = cc.joint_targets_for_step(self, a[:3] * c.cartesian_step)
            # kept as 7 values (tip step, three zeros, suction): a_{t-1} in the observation
            a = np.concatenate([a[:3], np.zeros(3), a[3:]])
        else:
            targets = self.joint_targets + a[:6] * c.action_scale
        self.joint_targets = np.clip(targets, self.robot.lower, self.robot.upper)
        self.robot.command_joints(self.joint_targets)
        half = c.substeps // 2
        for _ in range(half):
            p.stepSimulation(physicsClientId=self.client)
        suction_on = bool(a[6] > c.suction_threshold) and (c.reach_suction
                                                            or self.task != "reach")
        touching = self.robot.cup_contacts(tolerance=c.contact_tolerance) if (
            suction_on and self.robot.suction.held_body is None) else set()
        self.robot.set_suction(suction_on, touching, self.scene.movable_bodies())
        for _ in range(c.substeps - half):
            p.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        self._contacts = p.getContactPoints(bodyA=self.robot.body, physicsClientId=self.client)

        state = self._task_state()
        collision = self._collision()
        success = self._check_success(state)
        reason = None
        if collision in ("ground", "self"):
            reason = f"collision_{collision}"
        elif self._joint_limit_violated(state["q"]):
            reason = "joint_limit"
        elif (rw.outside_xy(state["p_e"], self.ws_low, self.ws_high)
              or rw.outside_xy(state["p_o"], self.ws_low, self.ws_high)
              or not self.ws_low[2] <= state["p_e"][2] <= self.ws_high[2]):
            reason = "workspace"
        elif success and c.terminate_on_success:
            reason = "success"
        timeout = reason is None and self.steps >= c.max_steps
        if timeout:
            reason = "timeout"
        inputs = rw.RewardInputs(
            p_e=state["p_e"], p_grasp=state["p_grasp"], p_o=state["p_o"], p_g=state["p_g"],
            distance=state["distance"], ee_roll=state["ee_rpy"][0], ee_pitch=state["ee_rpy"][1],
            obj_roll=state["obj_rpy"][0], obj_pitch=state["obj_rpy"][1], v_o=state["v_o"],
            contact=state["contact"], suction_on=suction_on, collision=collision,
            timeout=timeout, a_t=a, a_t1=self.prev_actions[0], a_t2=self.prev_actions[1],
            ws_low=self.ws_low, ws_high=self.ws_high, ws_centre=self.ws_centre,
            tau_d=c.tau_d, success=success, prev_r_interaction=self.prev_r_interaction,
            progress=self.reward_progress, transport=self.task != "reach")
        reward, terms = rw.compute_reward(self.reward_config, inputs)
        self.prev_r_interaction = terms["r_interaction"]
        self.prev_actions = [a, self.prev_actions[0]]
        terminated = reason is not None and reason != "timeout"
        truncated = reason == "timeout"
        self._episode_over = reason
        obs = self._observation(state)
        info = self._info(state, reason, terms, success, collision)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        c = self.config
        cx, cy = self.scene_config.table_centre
        th = self.scene_config.table_height
        view = p.computeViewMatrix([cx + 0.0, cy - 0.75, th + 0.75], [cx, cy, th],
                                   [0, 0, 1], physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(55.0, c.render_width / c.render_height, 0.05, 5.0,
                                            physicsClientId=self.client)
        img = p.getCameraImage(c.render_width, c.render_height, view, proj,
                               renderer=p.ER_TINY_RENDERER, physicsClientId=self.client)
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8),
                          (c.render_height, c.render_width, 4))
        return rgba[:, :, :3].copy()

    def _check_open(self, call: str) -> None:
        if getattr(self, "client", None) is None:
            raise RuntimeError(f"{call}() on a closed UR5eSuctionEnv: close() disconnected its "
                               "physics server; make a new env")

    def close(self):
        if getattr(self, "client", None) is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None
        super().close()

    # -- state ---------------------------------------------------------------------------------
    def _task_state(self) -> dict[str, Any]:
        """Robot, target and goal quantities of the current simulation state."""
        cl = self.client
        q, dq = self.robot.joint_states()
        p_e, q_e = self.robot.tip_pose()
        pos, orn = p.getBasePositionAndOrientation(self.target, physicsClientId=cl)
        p_o, q_o = np.array(pos), np.array(orn)
        v_o = np.array(p.getBaseVelocity(self.target, physicsClientId=cl)[0])
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        p_grasp = p_o + rot @ grasp_offset(self.target_object.category)
        held = self.robot.suction.held_body == self.target
        touching = self.target in self.robot.cup_contacts(self._contacts,
                                                          self.config.contact_tolerance)
        p_g = self._goal(p_grasp)
        if self.task == "reach":
            distance = float(np.linalg.norm(p_e - p_grasp))
        else:
            distance = float(np.linalg.norm(p_o - p_g))
        self.goal = p_g
        return {"q": q, "dq": dq, "p_e": p_e, "q_e": q_e, "ee_rpy": p.getEulerFromQuaternion(q_e),
                "p_o": p_o, "q_o": q_o, "obj_rpy": p.getEulerFromQuaternion(orn), "v_o": v_o,
                "p_grasp": p_grasp, "p_g": p_g, "held": held, "touching": touching,
                "contact": held or touching, "distance": distance}

    def _goal(self, p_grasp: np.ndarray) -> np.ndarray:
        """Where the target's centre must go (the grasp point itself for reach)."""
        c = self.config
        if self.task == "reach":
            return p_grasp
        if self.task == "pick":
            assert self.pick_goal is not None
            return self.pick_goal
        if self.goal_position is not None:
            return self.goal_position
        place = self.place_object
        assert place is not None
        pos, _ = p.getBasePositionAndOrientation(place.body, physicsClientId=self.client)
        bottom = pos[2] - place.half_height
        half = self.target_object.half_height
        if self.task == "move":
            z = bottom + c.move_height + half
        else:
            z = bottom + shapes.support_height(place.category) + c.put_clearance + half
        return np.array([pos[0], pos[1], z])

    def _check_success(self, state: dict[str, Any]) -> bool:
        c = self.config
        if self.task == "reach":
            ready = state["touching"] or state["held"]
        elif self.task == "put" and c.put_requires_release:
            ready = not state["held"] and self.robot.suction.held_body is None
        else:
            ready = state["held"]
        if ready:
            self.best_distance = min(self.best_distance, state["distance"])
        #: the task error while the sub-goals are complete (inf otherwise): what success tests
        self.ready_distance = state["distance"] if ready else math.inf
        ok = ready and state["distance"] <= c.tau_d
        self.success_count = self.success_count + 1 if ok else 0
        return self.success_count >= c.success_hold_steps

    def _collision(self) -> rw.Collision:
        """The worst collision of the latest step: ground or self, else other objects."""
        robot, tol = self.robot.body, self.config.contact_tolerance
        exempt = {self.target, self.robot.suction.held_body}
        movable = set(self.scene.movable_bodies())
        hit_object = False
        for ct in self._contacts:
            if ct[8] > tol:
                continue
            other = ct[2]
            if other == robot:
                return "self"
            if other == self.scene.plane:
                return "ground"
            if other in movable and other not in exempt:
                hit_object = True
        return "object" if hit_object else None

    def _joint_limit_violated(self, q: np.ndarray) -> bool:
        m = self.config.joint_limit_margin
        return bool(np.any(q <= self.robot.lower + m) or np.any(q >= self.robot.upper - m))

    def _observation(self, state: dict[str, Any]) -> np.ndarray:
        c, rng = self.config, self.np_random
        s = self.obs_scale

        def noise(size: int, half: float) -> np.ndarray:
            return rng.uniform(-half, half, size) if c.obs_noise else np.zeros(size)

        p_e = state["p_e"] + noise(3, c.noise_other)
        p_o = state["p_o"] + noise(3, c.noise_other)
        p_g = state["p_g"] + noise(3, c.noise_other)
        flags = np.array([float(self.robot.suction.on), float(state["contact"])])
        obs = np.concatenate([
            state["q"] + noise(6, c.noise_joint_position),
            state["dq"] + noise(6, c.noise_joint_velocity),
            flags + noise(2, c.noise_other),
            (p_o - p_e) / s,
            state["q_o"] + noise(4, c.noise_other),
            (p_g - p_o) / s,
            (p_o - self.ws_centre) / s,
            (p_g - self.ws_centre) / s,
            self.prev_actions[0],
        ])
        return obs.astype(np.float32)

    def _info(self, state: dict[str, Any], reason: str | None, terms: dict[str, float],
              success: bool, collision: rw.Collision = None) -> dict[str, Any]:
        info: dict[str, Any] = {name: float(terms.get(name, 0.0)) for name in rw.TERM_NAMES}
        place = self.place_object
        info.update({
            "is_success": bool(success),
            "termination_reason": reason,
            "distance": state["distance"],
            "final_distance": state["distance"],
            "best_distance": self.best_distance,
            "ready_distance": getattr(self, "ready_distance", math.inf),
            "contact": bool(state["contact"]),
            "suction": bool(self.robot.suction.on),
            "held": bool(state["held"]),
            "collision": collision,
            "step": self.steps,
            "task": self.task,
            "target": self.target_object.phrase,
            "place": None if place is None else place.phrase,
            "goal": state["p_g"].copy(),
            "tip": state["p_e"].copy(),
        })
        return info


def _phrase(text: str) -> tuple[str, str]:
    """'red block' -> ('red', 'block'), validated against the vocabulary."""
    parts = text.lower().split()
    if len(parts) != 2 or parts[0] not in vocabulary.COLOURS or parts[1] not in \
            vocabulary.CATEGORIES:
        raise ValueError(f"object phrase {text!r} must be '<colour> <category>' from the "
                         "vocabulary")
    return parts[0], parts[1]
