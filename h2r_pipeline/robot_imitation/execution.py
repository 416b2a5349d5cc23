"""Command execution in simulation: the end of Algorithm 1, a fused command run by the robot.

A grammar-free command (Eq. 3, e.g. ``put red block into yellow bowl``) is parsed into its
primitive and objects, a scene containing those objects is built (the env's ``command=``
option), and the primitive's trained policy acts until the episode ends. When no policy is
available for the primitive, the scripted planner (the paper's "simple motion planning
interface") runs instead, and the result says so.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from h2r_pipeline import vocabulary

NOT_A_PRIMITIVE = "not a robot primitive"

PolicyLookup = Callable[[str], Any]


def _write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """Write RGB frames to an mp4 (mp4v) atomically."""
    import cv2

    if not frames:
        raise ValueError(f"{path}: no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".mp4")
    os.close(fd)
    try:
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot open an mp4v writer")
        for f in frames:
            writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
        writer.release()
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def execute_command(command: str, policy_for_primitive: PolicyLookup, seed: int = 0,
                    record_video_path: str | Path | None = None, *, n_objects: int = 19,
                    tau_d: float = 0.02, max_steps: int = 100, strict: bool = True,
                    video_size: tuple[int, int] = (320, 240), video_fps: int = 20
                    ) -> dict[str, Any]:
    """Run one command in a fresh seeded scene and report how it went.

    Returns ``dict(success, final_error, steps, primitive, used, reason, ...)``: ``used`` is
    "policy" or "planner" (the fallback when ``policy_for_primitive`` returns None) and
    ``reason`` the env's termination reason. Commands whose action is no robot primitive
    (pushing, pretending, ...) return success False with reason "not a robot primitive".
    An unparseable command raises ValueError (with ``strict=False`` it is reported instead).
    """
    base: dict[str, Any] = {"command": command, "success": False, "final_error": math.nan,
                            "steps": 0, "primitive": "none", "used": None, "reason": None,
                            "action": None, "object": None, "target": None, "video": None,
                            "seed": seed}
    if " ".join(command.lower().split()) == vocabulary.NONE_COMMAND:
        return {**base, "reason": NOT_A_PRIMITIVE}
    try:
        parsed = vocabulary.parse_command(command)
    except ValueError as e:
        if strict:
            raise ValueError(f"cannot execute: {e}") from e
        return {**base, "reason": f"unparseable: {e}"}
    base.update(action=parsed.action, primitive=parsed.primitive, object=parsed.object,
                target=parsed.target)
    if parsed.primitive == "none":
        return {**base, "reason": NOT_A_PRIMITIVE}

    from h2r_pipeline.robot_imitation.env import EnvConfig
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner
    from h2r_pipeline.robot_imitation.training import make_env

    record = record_video_path is not None
    env_kwargs: dict[str, Any] = {"command": command, "tau_d": tau_d, "max_steps": max_steps}
    if record:
        env_kwargs.update(render_mode="rgb_array",
                          config=replace(EnvConfig(), render_width=video_size[0],
                                         render_height=video_size[1]))
    env = make_env(parsed.primitive, n_objects=n_objects, **env_kwargs)
    try:
        obs, info = env.reset(seed=seed)
        policy = policy_for_primitive(parsed.primitive)
        if policy is None:
            planner = ScriptedPlanner(env)
            act: Callable[[np.ndarray], np.ndarray] = lambda _obs: planner.act()  # noqa: E731
            used = "planner"
        else:
            act = policy.act if hasattr(policy, "act") else policy
            used = "policy"
        frames = [env.render()] if record else []
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            if record:
                frames.append(env.render())
            if terminated or truncated:
                break
        video = _write_video(frames, Path(record_video_path), video_fps) if record else None
    finally:
        env.close()
    return {**base, "success": bool(info["is_success"]),
            "final_error": float(info["final_distance"]), "steps": steps, "used": used,
            "reason": info["termination_reason"], "video": None if video is None else str(video),
            "placed_target": info.get("target"), "placed_place": info.get("place")}
