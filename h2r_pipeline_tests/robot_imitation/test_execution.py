"""Command execution: every template parses into a scene and runs; the rest is reported."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from h2r_pipeline import vocabulary
from h2r_pipeline.robot_imitation.execution import NOT_A_PRIMITIVE, OUTCOMES, execute_command

OBJECT, TARGET = "red block", "yellow bowl"


def _command(action: str) -> str:
    a = vocabulary.ACTIONS[action]
    return vocabulary.render_command(action, OBJECT, TARGET if a.needs_target else None)


@pytest.mark.parametrize("action", vocabulary.ACTION_NAMES)
def test_every_template_is_parsed_and_run_or_refused(action):
    command = _command(action)
    result = execute_command(command, lambda primitive: None, seed=2, max_steps=100)
    primitive = vocabulary.ACTIONS[action].primitive
    assert result["action"] == action and result["primitive"] == primitive
    assert result["object"] == OBJECT
    if primitive == "none":
        assert result == {**result, "success": False, "reason": NOT_A_PRIMITIVE, "steps": 0,
                          "used": None}
    else:
        # no policy: the scripted planner runs in a scene that holds the named objects
        assert result["used"] == "planner"
        assert result["placed_target"] == OBJECT
        assert result["placed_place"] == (TARGET if vocabulary.ACTIONS[action].needs_target
                                          else None)
        assert result["steps"] > 0 and result["reason"] is not None
        assert result["success"] == (result["reason"] == "success")
        if result["success"]:
            assert result["final_error"] <= 0.02


def test_unparseable_or_ungroundable_command_raises_a_clear_error_or_is_reported():
    with pytest.raises(ValueError, match="unknown action word 'fly'"):
        execute_command("fly red block to the moon", lambda p: None)
    with pytest.raises(ValueError, match="cannot ground 'red dragon'"):
        execute_command("reach red dragon", lambda p: None)
    result = execute_command("fly red block to the moon", lambda p: None, strict=False)
    assert result["success"] is False and result["reason"].startswith("unparseable")
    assert result["outcome"] == "unparseable"
    result = execute_command("put can onto red block", lambda p: None, strict=False)
    assert result["outcome"] == "cannot_ground" and result["steps"] == 0
    assert "'block', a pickable category, but the command needs a placeable one" in result["reason"]
    none = execute_command("none", lambda p: None)
    assert none["outcome"] == "no_command" and none["success"] is False
    assert set(OUTCOMES) == {"executed_success", "executed_failure", "not_a_robot_primitive",
                             "no_command", "cannot_ground", "unparseable"}


def test_open_vocabulary_command_runs_on_its_grounded_objects():
    result = execute_command("put can onto black tray", lambda p: None, seed=1, max_steps=100)
    assert result["grounded_command"] == "put red can onto black tray"
    assert result["grounding"] == ("can -> red can (exact category, default colour); "
                                   "black tray -> black tray (exact category)")
    assert result["placed_target"] == "red can" and result["placed_place"] == "black tray"
    assert result["outcome"] == ("executed_success" if result["success"] else "executed_failure")


class StillPolicy:
    def act(self, obs):
        return np.zeros(7, dtype=np.float32)


def test_available_policy_is_used_and_rollout_video_is_written(tmp_path):
    asked = []

    def lookup(primitive):
        asked.append(primitive)
        return StillPolicy()

    video = tmp_path / "rollout.mp4"
    result = execute_command("pick green ball up", lookup, seed=0, record_video_path=video,
                             max_steps=6, video_size=(96, 72))
    assert asked == ["pick"]
    assert result["used"] == "policy" and result["success"] is False
    assert result["steps"] == 6 and result["reason"] == "timeout"
    cap = cv2.VideoCapture(str(video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames == 7  # the reset frame and one per step


def test_a_rollout_frame_shows_the_whole_arm_and_rings_the_target(tmp_path):
    """The recorded camera marks the command's object (a red ring) in the frame."""
    import cv2

    from h2r_pipeline.robot_imitation.execution import GOAL_MARK, TARGET_MARK, execute_command
    from h2r_pipeline.visualization import video_frames

    res = execute_command("pick red block up", lambda _p: None, seed=5, n_objects=4,
                          record_video_path=tmp_path / "r.mp4", strict=False)
    assert res["video"]
    first = cv2.cvtColor(video_frames(res["video"], 1)[0], cv2.COLOR_BGR2RGB)
    ring = np.all(np.abs(first.astype(int) - TARGET_MARK) < 40, axis=-1)
    assert ring.sum() > 20  # the ring is drawn (mp4 colours drift a little)
    cross = np.all(np.abs(first.astype(int) - GOAL_MARK) < 40, axis=-1)
    assert cross.sum() > 10


def test_each_committed_primitive_runs_in_its_own_action_mode_in_one_chain():
    """Each command runs its primitive in an env of its own, rebuilt with that policy's
    interface (``env.interface_kwargs``): the committed reach and pick act with 4-d tip steps
    (trained in ``learnable_cartesian_measured``), and a joint-space policy in the same chain
    with the paper's 7 joint velocities (move's committed policy while it is a joint one, else
    its joint SAC baseline)."""
    from h2r_pipeline.model_store import committed_policy_dir
    from h2r_pipeline.robot_imitation.cartesian_control import ACTION_SIZES
    from h2r_pipeline.robot_imitation.env import interface_kwargs
    from h2r_pipeline.robot_imitation.policy import load_policy

    def mode(policy) -> str:
        return interface_kwargs(policy.meta.get("env_kwargs")).get("action_mode", "joint")

    policies = {p: load_policy(committed_policy_dir(p)) for p in ("reach", "pick", "move")}
    if mode(policies["move"]) != "joint":
        policies["move"] = load_policy(committed_policy_dir("move", "sac"))
    assert [mode(policies[p]) for p in ("reach", "pick", "move")] == [
        "cartesian", "cartesian", "joint"]
    seen: dict[str, list[int]] = {p: [] for p in policies}

    class Recording:
        def __init__(self, primitive):
            self.primitive, self.inner = primitive, policies[primitive]
            self.meta, self.actor = self.inner.meta, self.inner.actor

        def act(self, obs):
            a = self.inner.act(obs)
            seen[self.primitive].append(len(a))
            return a

    for command in ("reach red block", "pick red block up", _command("move")):
        result = execute_command(command, Recording, seed=3, max_steps=12)
        assert result["used"] == "policy" and result["steps"] > 0
    assert {p: set(v) for p, v in seen.items()} == {
        p: {ACTION_SIZES[mode(policies[p])]} for p in policies}
    assert set(seen["pick"]) == {4} and set(seen["move"]) == {7}
