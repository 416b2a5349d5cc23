"""Command execution: every template parses into a scene and runs; the rest is reported."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from h2r_pipeline import vocabulary
from h2r_pipeline.robot_imitation.execution import NOT_A_PRIMITIVE, execute_command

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


def test_unparseable_command_raises_a_clear_error_or_is_reported():
    with pytest.raises(ValueError, match="'fly red block to the moon' matches no command"):
        execute_command("fly red block to the moon", lambda p: None)
    with pytest.raises(ValueError, match="unknown object 'red dragon'"):
        execute_command("reach red dragon", lambda p: None)
    result = execute_command("fly red block to the moon", lambda p: None, strict=False)
    assert result["success"] is False and result["reason"].startswith("unparseable")
    assert execute_command("none", lambda p: None)["reason"] == NOT_A_PRIMITIVE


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
