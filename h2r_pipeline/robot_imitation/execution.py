"""Command execution in simulation: the end of Algorithm 1, a fused command run by the robot.

A grammar-free command (Eq. 3, e.g. ``put can onto black tray``) is parsed into its primitive
and objects, the objects are grounded onto the catalogue (``grounding``: ``put red can onto
black tray``), a scene containing them is built (the env's ``command=`` option), and the
primitive's trained policy acts until the episode ends. When no policy is available for the
primitive, the scripted planner (the paper's "simple motion planning interface") runs
instead, and the result says so. Every command gets one of ``OUTCOMES``; only
``executed_success`` counts as a success.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from h2r_pipeline import vocabulary
from h2r_pipeline.robot_imitation.grounding import GroundingError, ground_command
from h2r_pipeline.settings import N_OBJECTS
from h2r_pipeline.storage.atomic import atomic_path

NOT_A_PRIMITIVE = "not a robot primitive"
#: what became of a command, with its meaning (shown in the user guide)
OUTCOMES: dict[str, str] = {
    "executed_success": "grounded and run in simulation; the primitive's success condition "
    "was met",
    "executed_failure": "grounded and run in simulation; the episode ended without success "
    "(the reason is the env's termination)",
    "not_a_robot_primitive": "a look-alike action (push, lift and put back, pretend, take out) "
    "the robot does not imitate",
    "no_command": "Stage 1 gave the command 'none' for this video (e.g. no hand detected)",
    "cannot_ground": "a named object maps onto nothing the simulated scene can hold (the "
    "reason says which and why)",
    "unparseable": "the command does not fit the command grammar",
}

PolicyLookup = Callable[[str], Any]


#: the rollout camera: behind the table's near edge, high enough that the whole arm stays in
#: view (the env's own render camera cuts the UR5e off at the shoulder), looking at a point
#: between the table's centre and the robot's base
ROLLOUT_EYE = (0.25, -0.62, 0.78)      # offset from (table centre, table height), metres
ROLLOUT_LOOK = (0.0, 0.08, 0.28)
ROLLOUT_FOV = 58.0
TARGET_MARK = (255, 40, 40)            # RGB: a ring around the object the command names
GOAL_MARK = (40, 220, 255)             # RGB: a cross on the goal position


def _project(xyz: Sequence[float], view: Sequence[float], proj: Sequence[float],
             size: tuple[int, int]) -> tuple[int, int] | None:
    """Pixel of a world point in a PyBullet camera image (None when behind the camera)."""
    v = np.asarray(view, dtype=float).reshape(4, 4).T     # PyBullet's matrices: column-major
    pr = np.asarray(proj, dtype=float).reshape(4, 4).T
    clip = pr @ v @ np.array([*xyz, 1.0])
    if clip[3] <= 0:
        return None
    x, y = clip[0] / clip[3], clip[1] / clip[3]
    return round((x + 1) / 2 * size[0]), round((1 - y) / 2 * size[1])


def rollout_frame(env: Any, size: tuple[int, int]) -> np.ndarray:
    """One RGB frame of a rollout: the whole arm and the table, the target object ringed in
    red and the goal crossed in cyan, so that a filmstrip shows what the command was about."""
    import cv2
    import pybullet as p

    u = env.unwrapped
    cx, cy = u.scene_config.table_centre
    th = u.scene_config.table_height
    eye = [cx + ROLLOUT_EYE[0], cy + ROLLOUT_EYE[1], th + ROLLOUT_EYE[2]]
    look = [cx + ROLLOUT_LOOK[0], cy + ROLLOUT_LOOK[1], th + ROLLOUT_LOOK[2]]
    view = p.computeViewMatrix(eye, look, [0, 0, 1], physicsClientId=u.client)
    proj = p.computeProjectionMatrixFOV(ROLLOUT_FOV, size[0] / size[1], 0.05, 5.0,
                                        physicsClientId=u.client)
    img = p.getCameraImage(size[0], size[1], view, proj, renderer=p.ER_TINY_RENDERER,
                           physicsClientId=u.client)
    rgb = np.ascontiguousarray(np.reshape(np.asarray(img[2], np.uint8),
                                          (size[1], size[0], 4))[:, :, :3])
    pos, _ = p.getBasePositionAndOrientation(u.target, physicsClientId=u.client)
    if (px := _project(pos, view, proj, size)) is not None:
        cv2.circle(rgb, px, max(6, size[0] // 28), TARGET_MARK, 2, cv2.LINE_AA)
    goal = getattr(u, "goal", None)
    if goal is not None and np.any(goal) and (gx := _project(goal, view, proj, size)):
        cv2.drawMarker(rgb, gx, GOAL_MARK, cv2.MARKER_CROSS, max(8, size[0] // 22), 2)
    return rgb


def _write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """Write RGB frames to an mp4 (mp4v) atomically."""
    import cv2

    if not frames:
        raise ValueError(f"{path}: no frames to write")
    h, w = frames[0].shape[:2]
    with atomic_path(path) as tmp:  # keeps the .mp4 suffix OpenCV reads the format from
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot open an mp4v writer")
        for f in frames:
            writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
        writer.release()
    return path


def execute_command(command: str, policy_for_primitive: PolicyLookup, seed: int = 0,
                    record_video_path: str | Path | None = None, *, n_objects: int = N_OBJECTS,
                    tau_d: float = 0.02, max_steps: int = 100, strict: bool = True,
                    video_size: tuple[int, int] = (320, 240), video_fps: int = 20
                    ) -> dict[str, Any]:
    """Run one command in a fresh seeded scene and report how it went.

    Returns ``dict(outcome, success, final_error, steps, primitive, used, reason,
    grounded_command, ...)``: ``outcome`` is one of ``OUTCOMES``, ``used`` is "policy" or
    "planner" (the fallback when ``policy_for_primitive`` returns None) and ``reason`` the
    env's termination reason or why the command was not run. Commands whose action is no robot
    primitive (pushing, pretending, ...) return success False with reason "not a robot
    primitive". An unparseable or ungroundable command raises ValueError (with
    ``strict=False`` it is reported instead).
    """
    base: dict[str, Any] = {"command": command, "success": False, "final_error": math.nan,
                            "steps": 0, "primitive": "none", "used": None, "reason": None,
                            "action": None, "object": None, "target": None, "video": None,
                            "seed": seed, "grounded_command": None, "grounding": None}
    if " ".join(command.lower().split()) == vocabulary.NONE_COMMAND:
        return {**base, "outcome": "no_command", "reason": "Stage 1 gave no command"}
    try:
        parsed = vocabulary.parse_command(command)
    except ValueError as e:
        if strict:
            raise ValueError(f"cannot execute: {e}") from e
        return {**base, "outcome": "unparseable", "reason": f"unparseable: {e}"}
    base.update(action=parsed.action, primitive=parsed.primitive, object=parsed.object,
                target=parsed.target)
    if parsed.primitive == "none":
        return {**base, "outcome": "not_a_robot_primitive", "reason": NOT_A_PRIMITIVE}
    try:
        grounded = ground_command(parsed)
    except GroundingError as e:
        if strict:
            raise ValueError(f"cannot execute {command!r}: cannot ground {e}") from e
        return {**base, "outcome": "cannot_ground", "reason": f"cannot ground {e}"}
    base.update(grounded_command=grounded.command, grounding="; ".join(
        f"{g.phrase} -> {g.catalogue_phrase} ({g.how})"
        for g in (grounded.object, grounded.target) if g is not None))
    return {**base, **_run_in_simulation(grounded.command, parsed.primitive, policy_for_primitive,
                                         seed, record_video_path, n_objects=n_objects,
                                         tau_d=tau_d, max_steps=max_steps,
                                         video_size=video_size, video_fps=video_fps)}


def _run_in_simulation(command: str, primitive: str, policy_for_primitive: PolicyLookup,
                       seed: int, record_video_path: str | Path | None, *, n_objects: int,
                       tau_d: float, max_steps: int, video_size: tuple[int, int],
                       video_fps: int) -> dict[str, Any]:
    """Run a grounded command's primitive in a scene built for it, by its policy or (none
    available) the scripted planner, optionally recording the rollout; the outcome fields."""
    from h2r_pipeline.robot_imitation.env_factory import make_env
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

    record = record_video_path is not None
    from h2r_pipeline.robot_imitation.env import interface_kwargs

    env_kwargs: dict[str, Any] = {"command": command, "tau_d": tau_d, "max_steps": max_steps}
    from h2r_pipeline.robot_imitation.observations import env_for_policy

    policy = policy_for_primitive(primitive)
    # a policy trained in another action mode runs in it (its card's env options)
    meta = getattr(policy, "meta", None) or {}
    env = make_env(primitive, n_objects=n_objects, **env_kwargs,
                   **interface_kwargs(meta.get("env_kwargs")))
    try:
        env = env_for_policy(env, policy)  # the observation the policy was trained with
        obs, info = env.reset(seed=seed)
        if policy is None:
            planner = ScriptedPlanner(env)
            act: Callable[[np.ndarray], np.ndarray] = lambda _obs: planner.act()  # noqa: E731
            used = "planner"
        else:
            act = policy.act if hasattr(policy, "act") else policy
            used = "policy"
        frames = [rollout_frame(env, video_size)] if record else []
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            if record:
                frames.append(rollout_frame(env, video_size))
            if terminated or truncated:
                break
        video = _write_video(frames, Path(record_video_path), video_fps) if record else None
    finally:
        env.close()
    success = bool(info["is_success"])
    return {"outcome": "executed_success" if success else "executed_failure",
            "success": success,
            "final_error": float(info["final_distance"]), "steps": steps, "used": used,
            "reason": info["termination_reason"], "video": None if video is None else str(video),
            "placed_target": info.get("target"), "placed_place": info.get("place")}

EXECUTION_COLUMNS = ["video_id", "command", "outcome", "primitive", "grounded_command",
                     "grounding", "used", "success", "final_error", "steps", "reason",
                     "rollout_video", "ground_truth", "matches_ground_truth"]


def execute_batch(commands: pd.DataFrame, policy_for_primitive: PolicyLookup,
                  truth: dict[str, str], out_dir: Path, *, seed: int, n_objects: int = N_OBJECTS,
                  videos: int = 3, log: Callable[[str], None] = lambda _msg: None
                  ) -> tuple[pd.DataFrame, list[Path]]:
    """Run each (video_id, command) row of ``commands`` in its own scene (seeds ``seed``,
    ``seed + 1`` ... in video-id order), keeping rollout videos of the first ``videos`` into
    ``out_dir``. ``truth`` (video id -> labelled command) only scores: ``matches_ground_truth``
    says whether the command executed is the labelled one. Returns the ``EXECUTION_COLUMNS``
    table and the videos written."""
    rows, written = [], []
    for i, c in enumerate(commands.sort_values("video_id").itertuples()):
        video = out_dir / f"{c.video_id}.mp4" if len(written) < videos else None
        res = execute_command(c.command, policy_for_primitive, seed=seed + i,
                              record_video_path=video, n_objects=n_objects, strict=False)
        if res.get("video"):
            written.append(Path(res["video"]))
        gt = truth.get(c.video_id) or None
        rows.append({"video_id": c.video_id, "command": c.command, "outcome": res["outcome"],
                     "primitive": res["primitive"], "grounded_command": res["grounded_command"],
                     "grounding": res["grounding"], "used": res["used"],
                     "success": bool(res["success"]), "final_error": res["final_error"],
                     "steps": res["steps"], "reason": res["reason"],
                     "rollout_video": res.get("video"), "ground_truth": gt,
                     "matches_ground_truth": None if gt is None else c.command == gt})
        log(f"{c.video_id}: {c.command!r} -> {res['outcome']} ({res['reason']})")
    return pd.DataFrame(rows, columns=EXECUTION_COLUMNS), written


def execution_summary(table: pd.DataFrame) -> dict[str, Any]:
    """Commands, success rate over all of them, outcome counts and ground-truth matches."""
    scored = table.dropna(subset=["matches_ground_truth"])
    return {"commands": len(table),
            "success_rate": float(table["success"].mean()) if len(table) else float("nan"),
            "outcomes": {k: int((table["outcome"] == k).sum()) for k in OUTCOMES},
            "labelled_commands": len(scored),
            "matching_ground_truth": int(scored["matches_ground_truth"].sum()) if len(scored)
            else 0}
