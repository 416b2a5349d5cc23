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


def test_the_committed_from_scratch_reach_policy_acts_in_its_cartesian_env():
    """data/policies/reach/sac_scratch (SAC from scratch, README "Status"): its evaluation env
    is rebuilt with the Cartesian, measured-reference interface and it reads the 40-entry
    ``paper+goal`` observation."""
    from h2r_pipeline.robot_imitation import evaluation as E
    from h2r_pipeline.robot_imitation.env import interface_kwargs
    from h2r_pipeline.robot_imitation.observations import env_for_policy
    from h2r_pipeline.settings import REPO_ROOT

    policy = load_policy(REPO_ROOT / "data" / "policies" / "reach" / "sac_scratch")
    kw = interface_kwargs(policy.meta["env_kwargs"])
    assert kw == {"action_mode": "cartesian", "cartesian_reference": "measured"}
    env = env_for_policy(E.evaluation_env_factory("reach", n_objects=5, **kw)(), policy)
    try:
        obs, _ = env.reset(seed=100_000)
        assert obs.shape == (40,)
        for _ in range(3):
            action = policy.act(obs)
            assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
            obs, *_ = env.step(action)
    finally:
        env.close()
