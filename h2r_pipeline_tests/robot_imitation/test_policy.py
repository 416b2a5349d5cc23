"""The exported policy: saved and loaded with its hash checked, a clear error otherwise."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from h2r_pipeline.robot_imitation.policy import Policy, load_policy


def test_load_policy_rejects_weights_that_do_not_match_their_hash(tmp_path):
    actor = th.nn.Sequential(th.nn.Linear(37, 4), th.nn.ReLU(), th.nn.Linear(4, 7), th.nn.Tanh())
    Policy(actor, None, {"algorithm": "td3", "action": "reach"}).save(tmp_path)
    assert load_policy(tmp_path).act(np.zeros(37)).shape == (7,)
    doc = json.loads((tmp_path / "policy.json").read_text())
    doc["sha256"] = "0" * 64
    (tmp_path / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="do not match"):
        load_policy(tmp_path)


def test_load_policy_names_a_folder_that_is_not_a_policy(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a policy folder"):
        load_policy(tmp_path)
