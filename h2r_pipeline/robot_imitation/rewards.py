"""The reward and penalty table of the paper (Table 2) and the total of Eq. (7).

Each term is its own small function of plain arrays so it can be tested on constructed states.
``RewardConfig()`` holds the paper's weights and scale factors; ``RewardConfig.authors()`` the
constants of the authors' public code. Where the paper leaves a value open (lambda_5, sigma_1,
the tilt threshold) the authors' value or a stated choice is used.

Two sign choices: Table 2 writes the end-effector and object inclination penalties as
``|psi - pi| - |theta|``; as penalties of an inclination they must grow with both angles, so
both are implemented as sums (``|psi - pi| + |theta|``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

Collision = Literal["ground", "self", "object"] | None

#: names of the terms, in the order of Table 2 (the keys of ``info``)
TERM_NAMES: tuple[str, ...] = (
    "r_approach", "r_interaction", "r_alignment", "c_collision", "c_step_limit",
    "c_ee_inclination", "c_action_smoothness", "c_object_inclination", "c_workspace",
)


@dataclass(frozen=True)
class RewardConfig:
    """Weights (w_i), scale factors (lambda_i) and penalty constants of Table 2.

    Defaults are the paper's; ``authors()`` gives the constants of the authors' code.
    """

    #: approach weights (w0, w1, w2) at the start of training ...
    w_approach_initial: tuple[float, float, float] = (1.3, 0.2, 0.15)
    #: ... and at the end (the distance weight is annealed, Table 2's "initial -> final")
    w_approach_final: tuple[float, float, float] = (0.325, 0.2, 0.15)
    #: approach scale factors (lambda0 distance, lambda1 orientation, lambda2 height), m / rad
    lambda_approach: tuple[float, float, float] = (0.15, 0.1, 0.02)
    #: bonus for having suction on during the approach (authors: 0.1; not in the paper)
    w_suction_bonus: float = 0.0
    #: interaction weights (w3 coarse, w4 fine)
    w_interaction: tuple[float, float] = (2.0, 3.0)
    #: interaction scale factors (lambda3 >> lambda4); lambda4 None means tau_d
    lambda_interaction: tuple[float, float | None] = (0.15, 0.02)
    #: offset inside the fine interaction exponent (authors: +0.015), 0 in the paper
    interaction_fine_offset: float = 0.0
    #: alignment weight w5 and velocity scale lambda5 (m/s); the exponent is capped at 0
    w_alignment: float = 0.8
    lambda_alignment: float = 0.2
    #: r^a needs the object to move toward the goal faster than this (m/s): the formula gives
    #: w5 / e for any positive speed, so resting jitter must not count as motion
    alignment_min_speed: float = 0.01
    #: collision penalty with the ground or the robot itself / with other objects
    c_collision_ground_self: float = 3.0
    c_collision_object: float = 1.5
    #: penalty for reaching the step limit
    c_step_limit: float = 2.0
    #: end-effector inclination weight w6 (per rad)
    w_ee_inclination: float = 0.32
    #: jerk weight w7
    w_action_smoothness: float = 0.05
    #: object tilt threshold epsilon_t (rad) above which c_o applies
    object_tilt_threshold: float = math.radians(8.0)
    #: workspace penalty scale sigma_1 (m)
    sigma_workspace: float = 0.3
    #: outer weights of Eq. (7) for the penalties, in TERM_NAMES order from c_collision
    penalty_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    #: the total is divided by this (Eq. 7's normalisation)
    scale: float = 10.0
    #: on success r_a is set to this multiple of its maximum w5 ("triple maximum score")
    success_alignment_multiple: float = 3.0
    #: if set, the (already scaled) reward of a success step is this constant (authors: 1.1)
    success_reward: float | None = None
    #: "table2": the paper's Eq. (7); "goal": the learnable goal-reaching reward of
    #: ``goal_reward`` (not the paper's; ``RewardConfig.goal()``, see the env docstring)
    form: str = "table2"
    #: goal form: the linear distance term falls from 1 to 0 over this task error (m) ...
    goal_linear_range: float = 1.0
    #: ... the fine term is exp(-d / this) (m), and a step that meets the success rule this
    goal_fine_scale: float = 0.02
    goal_success_bonus: float = 1.0

    @classmethod
    def paper(cls) -> RewardConfig:
        return cls()

    @classmethod
    def authors(cls) -> RewardConfig:
        """The constants of the authors' public code (see notes/reference-facts.md)."""
        return replace(cls(), w_approach_initial=(1.3, 0.3, 0.15),
                       w_approach_final=(1.3, 0.3, 0.15), w_suction_bonus=0.1,
                       lambda_interaction=(0.15, None), interaction_fine_offset=0.015,
                       success_reward=1.1)

    @classmethod
    def goal(cls) -> RewardConfig:
        """The learnable goal-reaching reward (``goal_reward``): not the paper's Table 2."""
        return replace(cls(), form="goal", scale=1.0)

    @classmethod
    def named(cls, name: str) -> RewardConfig:
        if name == "paper":
            return cls.paper()
        if name == "authors":
            return cls.authors()
        if name == "goal":
            return cls.goal()
        raise ValueError(f"unknown reward config {name!r}; expected 'paper', 'authors' or "
                         "'goal'")

    def approach_weights(self, progress: float) -> np.ndarray:
        """(w0, w1, w2) linearly interpolated from initial to final as training progresses."""
        t = float(np.clip(progress, 0.0, 1.0))
        return (1 - t) * np.array(self.w_approach_initial) + t * np.array(self.w_approach_final)


def wrap_angle(x: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return float(math.atan2(math.sin(x), math.cos(x)))


def ee_inclination(roll: float, pitch: float) -> float:
    """|psi_e - pi| + |theta_e| with the roll difference wrapped: 0 when pointing straight down."""
    return abs(wrap_angle(roll - math.pi)) + abs(wrap_angle(pitch))


def r_approach(cfg: RewardConfig, p_e: np.ndarray, p_o: np.ndarray, ee_roll: float,
               ee_pitch: float, suction_on: bool = False, progress: float = 0.0) -> float:
    """r^e: safe end-effector approach to the object (distance, pointing down, height)."""
    w = cfg.approach_weights(progress)
    l0, l1, l2 = cfg.lambda_approach
    d = float(np.linalg.norm(np.asarray(p_e) - np.asarray(p_o)))
    dz = abs(float(p_e[2] - p_o[2]))
    r = (w[0] * math.exp(-d / l0) + w[1] * math.exp(-ee_inclination(ee_roll, ee_pitch) / l1)
         + w[2] * math.exp(-dz / l2))
    return r + (cfg.w_suction_bonus if suction_on else 0.0)


def r_interaction(cfg: RewardConfig, d_og: float, contact: bool, tau_d: float) -> float:
    """r^i: object moved toward the target, gated by contact (delta_c)."""
    if not contact:
        return 0.0
    w3, w4 = cfg.w_interaction
    l3, l4 = cfg.lambda_interaction
    l4 = tau_d if l4 is None else l4
    return w3 * math.exp(-d_og / l3) + w4 * math.exp(-d_og / l4 + cfg.interaction_fine_offset)


def r_alignment(cfg: RewardConfig, v_o: np.ndarray, p_og: np.ndarray) -> float:
    """r^a: object velocity along the unit object-to-goal direction, only when positive."""
    n = float(np.linalg.norm(p_og))
    if n < 1e-9:
        return 0.0
    along = float(np.dot(v_o, np.asarray(p_og) / n))
    if along <= cfg.alignment_min_speed:
        return 0.0
    return cfg.w_alignment * math.exp(min(along / cfg.lambda_alignment, 1.0) - 1.0)


def c_collision(cfg: RewardConfig, collision: Collision) -> float:
    """c_c: 3 for the ground or the robot itself, 1.5 for other objects, else 0."""
    if collision in ("ground", "self"):
        return cfg.c_collision_ground_self
    if collision == "object":
        return cfg.c_collision_object
    return 0.0


def c_step_limit(cfg: RewardConfig, timeout: bool) -> float:
    """c_s: applied once when the episode reaches its step limit."""
    return cfg.c_step_limit if timeout else 0.0


def c_ee_inclination(cfg: RewardConfig, ee_roll: float, ee_pitch: float) -> float:
    """c_e: w6 times the tilt of the end-effector away from pointing down."""
    return cfg.w_ee_inclination * ee_inclination(ee_roll, ee_pitch)


def c_action_smoothness(cfg: RewardConfig, a_t: np.ndarray, a_t1: np.ndarray,
                        a_t2: np.ndarray) -> float:
    """c_a: w7 ||a_t - 2 a_{t-1} + a_{t-2}||, the second difference of the actions."""
    jerk = np.asarray(a_t) - 2 * np.asarray(a_t1) + np.asarray(a_t2)
    return cfg.w_action_smoothness * float(np.linalg.norm(jerk))


def c_object_inclination(cfg: RewardConfig, obj_roll: float, obj_pitch: float,
                         roll_c: float = 0.0, pitch_c: float = 0.0) -> float:
    """c_o: the object's tilt from its constraint pose once roll or pitch exceeds epsilon_t."""
    d_roll = abs(wrap_angle(obj_roll - roll_c))
    d_pitch = abs(wrap_angle(obj_pitch - pitch_c))
    if max(d_roll, d_pitch) <= cfg.object_tilt_threshold:
        return 0.0
    return d_roll + d_pitch


def outside_xy(point: np.ndarray, low: np.ndarray, high: np.ndarray) -> bool:
    """Whether a point's (x, y) lies outside the workspace rectangle."""
    xy = np.asarray(point)[:2]
    return bool(np.any(xy < low[:2]) or np.any(xy > high[:2]))


def c_workspace(cfg: RewardConfig, p_o: np.ndarray, p_e: np.ndarray, low: np.ndarray,
                high: np.ndarray, centre: np.ndarray) -> float:
    """c_w: distances of object and end-effector from the workspace centre over sigma_1,
    applied when either leaves the workspace in x or y."""
    if not (outside_xy(p_o, low, high) or outside_xy(p_e, low, high)):
        return 0.0
    d = float(np.linalg.norm(np.asarray(p_o) - centre) + np.linalg.norm(np.asarray(p_e) - centre))
    return d / cfg.sigma_workspace


@dataclass
class RewardInputs:
    """Everything one step's reward depends on (constructed directly in tests)."""

    p_e: np.ndarray
    #: the point the end-effector approaches (the target's grasp point)
    p_grasp: np.ndarray
    p_o: np.ndarray
    p_g: np.ndarray
    #: task error: end-effector to grasp point (reach) or object to goal (others), m
    distance: float
    ee_roll: float
    ee_pitch: float
    obj_roll: float
    obj_pitch: float
    v_o: np.ndarray
    contact: bool
    suction_on: bool
    collision: Collision
    timeout: bool
    a_t: np.ndarray
    a_t1: np.ndarray
    a_t2: np.ndarray
    ws_low: np.ndarray
    ws_high: np.ndarray
    ws_centre: np.ndarray
    tau_d: float
    success: bool = False
    #: r^i of the previous step (kept on success: "no further movement is required")
    prev_r_interaction: float = 0.0
    obj_roll_c: float = 0.0
    obj_pitch_c: float = 0.0
    progress: float = 0.0
    #: whether the task moves the object to a goal (False for reach: no alignment term)
    transport: bool = True


def goal_reward(cfg: RewardConfig, s: RewardInputs) -> tuple[float, dict[str, float]]:
    """A goal-reaching reward that off-policy RL learns from scratch (not the paper's).

    Why Table 2 is not learnable as the paper's env uses it: its per-step reward is positive
    near the goal (about 0.5-0.7 after the /10 while touching the target), and success ends
    the episode, so a policy that hovers in contact just outside tau_d earns more than one
    that succeeds; no method learned reach from it here. This form keeps every step's reward
    in [0, 3] and is used with ``terminate_on_success=False``, so holding the goal is what
    pays most, every step, with no hidden hold counter:

    * ``r_approach``: for transport tasks before the target is held, 0.5 (1 - d_e / range),
      d_e the end-effector's distance to the grasp point;
    * ``r_interaction``: 1 - d / range, d the task error (reach: end-effector to grasp point;
      others: object to goal), counted for transport tasks only while held;
    * ``r_alignment``: exp(-d / goal_fine_scale) while the sub-goals are complete (the fine
      term), plus ``goal_success_bonus`` on a step that meets the success rule;
    * penalties: Table 2's collision terms over ``RewardConfig.scale`` of the paper (10), the
      rest 0. A failure termination forfeits the rest of the episode's positive rewards.
    """
    reach = not s.transport
    held_or_touch = s.contact
    d_e = float(np.linalg.norm(np.asarray(s.p_e) - np.asarray(s.p_grasp)))
    lin = max(0.0, 1.0 - s.distance / cfg.goal_linear_range)
    if reach:
        r_e, r_i = 0.0, lin
    else:
        r_e = 0.0 if held_or_touch else 0.5 * max(0.0, 1.0 - d_e / cfg.goal_linear_range)
        r_i = lin if held_or_touch else 0.0
    fine = math.exp(-s.distance / cfg.goal_fine_scale) if held_or_touch else 0.0
    r_a = fine + (cfg.goal_success_bonus if s.success else 0.0)
    c_c = c_collision(cfg, s.collision) / RewardConfig.scale
    terms = {name: 0.0 for name in TERM_NAMES}
    terms.update(r_approach=r_e, r_interaction=r_i, r_alignment=r_a, c_collision=c_c)
    return r_e + r_i + r_a - c_c, terms


def compute_reward(cfg: RewardConfig, s: RewardInputs) -> tuple[float, dict[str, float]]:
    """Eq. (7): sum of rewards minus weighted penalties, divided by ``cfg.scale``.

    On success the hierarchy of Sec. 3.3 applies: r^i keeps its previous value, r^e is 0 and
    r^a gets ``success_alignment_multiple`` times its maximum. Returns (total, terms). With
    ``cfg.form == "goal"`` it is ``goal_reward`` instead (not the paper's).
    """
    if cfg.form == "goal":
        return goal_reward(cfg, s)
    if s.success:
        r_e = 0.0
        r_i = s.prev_r_interaction
        r_a = cfg.success_alignment_multiple * cfg.w_alignment
    else:
        r_e = r_approach(cfg, s.p_e, s.p_grasp, s.ee_roll, s.ee_pitch, s.suction_on, s.progress)
        r_i = r_interaction(cfg, s.distance, s.contact, s.tau_d)
        r_a = (r_alignment(cfg, s.v_o, np.asarray(s.p_g) - np.asarray(s.p_o)) if s.transport
               else 0.0)
    terms = {
        "r_approach": r_e,
        "r_interaction": r_i,
        "r_alignment": r_a,
        "c_collision": c_collision(cfg, s.collision),
        "c_step_limit": c_step_limit(cfg, s.timeout),
        "c_ee_inclination": c_ee_inclination(cfg, s.ee_roll, s.ee_pitch),
        "c_action_smoothness": c_action_smoothness(cfg, s.a_t, s.a_t1, s.a_t2),
        "c_object_inclination": c_object_inclination(cfg, s.obj_roll, s.obj_pitch,
                                                     s.obj_roll_c, s.obj_pitch_c),
        "c_workspace": c_workspace(cfg, s.p_o, s.p_e, s.ws_low, s.ws_high, s.ws_centre),
    }
    penalties = sum(w * terms[n] for w, n in zip(cfg.penalty_weights, TERM_NAMES[3:],
                                                         strict=True))
    total = (r_e + r_i + r_a - penalties) / cfg.scale
    if s.success and cfg.success_reward is not None:
        total = cfg.success_reward
    return total, terms
