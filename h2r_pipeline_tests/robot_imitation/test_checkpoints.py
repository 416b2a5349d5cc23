"""Step checkpoints: one complete folder per save, ``latest.json`` pointing at the newest, the
two newest kept, and a killed writer's hidden half-written folder cleaned up later."""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace

from tiny_rl import tiny_config

from h2r_pipeline.robot_imitation import checkpoints
from h2r_pipeline.robot_imitation.env_factory import build_vec_env
from h2r_pipeline.robot_imitation.paper_td3 import build_model
from h2r_pipeline.storage.atomic import STALE_AFTER_S, TMP_PREFIX


def test_step_checkpoints_are_complete_folders_and_the_pointer_names_the_newest(tmp_path):
    cfg = replace(tiny_config("td3"), normalize=True)
    venv = build_vec_env("reach", "td3", cfg, 0, {"n_objects": 1, "max_steps": 10}, None)
    model = build_model("td3", cfg, venv, 0)
    root = tmp_path / "checkpoints"
    root.mkdir()
    stale = root / f"{TMP_PREFIX}step_0000000005-killed"
    fresh = root / f"{TMP_PREFIX}step_0000000006-writing"
    for d in (stale, fresh):
        d.mkdir()
        (d / "model.zip").write_bytes(b"half")
    old = time.time() - STALE_AFTER_S - 10
    os.utime(stale, (old, old))
    try:
        curve = [{"episode": 1, "steps": 10, "seconds": 0.1, "return": -1.0,
                  "discounted_return": -0.9, "length": 10, "is_success": False,
                  "final_distance": 0.2, "termination_reason": "step_limit"}]
        for steps in (10, 20, 30):
            state = checkpoints.TrainState(steps=steps, episodes=steps // 10)
            checkpoints.save_checkpoint(tmp_path, model, venv, state, curve, cfg)
    finally:
        venv.close()
    latest = checkpoints.latest_checkpoint(tmp_path)
    assert latest == root / "step_0000000030"
    assert json.loads((root / "latest.json").read_text()) == {"checkpoint": latest.name,
                                                              "steps": 30}
    assert sorted(p.name for p in latest.iterdir()) == [
        "curve.csv", "model.zip", "normalizer.json", "replay_buffer.pkl", "state.json"]
    assert json.loads((latest / "state.json").read_text())["episodes"] == 3
    assert json.loads((latest / "normalizer.json").read_text())["n"] == 0
    # the two newest are kept; the killed writer's old folder went, a live writer's stays
    assert sorted(p.name for p in root.iterdir()) == sorted(
        [fresh.name, "latest.json", "step_0000000020", "step_0000000030"])


def test_no_checkpoint_yet_is_none(tmp_path):
    assert checkpoints.latest_checkpoint(tmp_path) is None
