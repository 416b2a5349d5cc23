"""The store of committed models and policies: where they are found and their manifests."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from h2r_pipeline import model_store
from h2r_pipeline.robot_imitation import observations
from h2r_pipeline.robot_imitation.policy import Policy, load_policy


def test_committed_policy_is_found_with_its_manifest(tmp_path):
    actor = th.nn.Sequential(th.nn.Linear(37, 4), th.nn.ReLU(), th.nn.Linear(4, 7), th.nn.Tanh())
    assert model_store.committed_policy_dir("reach", root=tmp_path) is None
    Policy(actor, None, {"algorithm": "td3", "action": "reach", "steps": 5}).save(
        tmp_path / "reach")
    found = model_store.committed_policy_dir("reach", root=tmp_path)
    assert found == tmp_path / "reach"
    rows = [{"threshold_cm": 2.0, "success_rate": 1.0}]
    doc = json.loads(model_store.write_manifest(found, command="make it", evaluation=rows).read_text())
    assert doc["command"] == "make it" and doc["steps"] == 5 and doc["evaluation"] == rows
    assert model_store.committed_policy_dir("reach", "sac", root=tmp_path) is None


def test_committed_policies_load_match_their_manifest_and_act():
    from h2r_pipeline.robot_imitation.cartesian_control import ACTION_SIZES
    from h2r_pipeline.settings import REPO_ROOT

    root = REPO_ROOT / "data" / "policies"
    dirs = [d for d in sorted(root.glob("*")) if (d / "manifest.json").exists()]
    if not dirs:
        pytest.skip("no committed policies")
    for d in dirs:
        policy = load_policy(d)
        manifest = json.loads((d / "manifest.json").read_text())
        assert manifest["sha256"] == policy.sha256 and manifest["action"] == d.name
        assert (d / "actor.pt").stat().st_size < 5 * 2 ** 20
        # the paper's 37 state entries, or the 38 of a policy trained with the hold progress
        size = observations.actor_input_size(policy.actor)
        assert size == 37 + observations.OBSERVATIONS[observations.policy_observation(policy.meta)]
        # the paper's 7 joint velocities, or 4 tip entries for a Cartesian policy (its env)
        mode = (policy.meta.get("env_kwargs") or {}).get("action_mode", "joint")
        assert policy.act(np.zeros(size, dtype=np.float32)).shape == (ACTION_SIZES[mode],)


def test_trained_with_names_the_phases_that_ran():
    meta = {"algorithm": "td3", "steps": 6_000, "rl_updates": 2_000,
            "config": {"bc_updates": 20_000, "demo_episodes": 500, "dagger_rounds": 0,
                       "critic_warmup_updates": 1_000, "policy_delay": 2, "bc_weight": 100.0}}
    assert model_store.trained_with(meta) == ("bc (20k updates) + td3 (2k updates, 500 actor, "
                                              "+bc weight 100)")
    # a clone of the tip controller (``experts``) names its expert; the planner's read as before
    clone = {"algorithm": "td3", "steps": 1_000, "rl_updates": 0,
             "config": {"bc_updates": 20_000, "demo_episodes": 200, "dagger_rounds": 3,
                        "bc_refit_updates": 4_000, "expert": "tip_controller"}}
    assert model_store.trained_with(clone) == ("bc (20k updates, expert tip_controller) + "
                                               "dagger (3 rounds, 12k updates) + td3 (0 updates)")
    planner = {**clone, "config": {**clone["config"], "expert": "planner"}}
    assert model_store.trained_with(planner).startswith("bc (20k updates) + dagger")
    # older policies without rl_updates: SB3's rule from learning_starts and train_freq
    old = {"algorithm": "sac", "steps": 3_000,
           "config": {"learning_starts": 1_000, "train_freq": 2, "gradient_steps": 1}}
    assert model_store.rl_updates(old) == 1_000


def test_method_name_never_names_an_rl_algorithm_that_did_not_update():
    bc = {"bc_updates": 20_000, "demo_episodes": 500, "dagger_rounds": 0,
          "learning_starts": 2_000}
    meta = {"learner": "td3", "steps": 2_000, "rl_updates": 0, "config": bc}
    assert model_store.method_name(meta) == "bc"
    assert model_store.method_name({**meta, "config": {**bc, "dagger_rounds": 2}}) == "bc+dagger"
    assert model_store.method_name({**meta, "rl_updates": 500}) == "td3 (from bc)"
    scratch = {**bc, "bc_updates": 0, "demo_episodes": 0}
    assert model_store.method_name({**meta, "rl_updates": 500, "config": scratch}) == "td3"
    assert model_store.method_name({**meta, "config": scratch}) == "td3 (untrained)"
    # an older policy.json kept the RL algorithm in ``algorithm`` and no rl_updates
    old = {"algorithm": "td3", "steps": 2_000, "config": bc}
    assert model_store.learner(old) == "td3" and model_store.method_name(old) == "bc"


def test_committed_policies_are_named_by_what_ran():
    from h2r_pipeline.settings import REPO_ROOT

    for pj in sorted((REPO_ROOT / "data" / "policies").glob("**/policy.json")):
        meta = json.loads(pj.read_text())
        assert meta["algorithm"] == model_store.method_name(meta), pj
        assert "rl_updates" in meta and meta["learner"] in model_store.LEARNERS, pj
        manifest = json.loads((pj.parent / "manifest.json").read_text())
        assert manifest["algorithm"] == meta["algorithm"], pj
        assert {r["algorithm"] for r in manifest["evaluation"]} <= {meta["algorithm"]}, pj


def test_exported_model_is_copied_whole_with_its_manifest(tmp_path):
    import pandas as pd

    from h2r_pipeline.settings import DataPaths
    from h2r_pipeline.storage.atomic import sha256_file

    source = tmp_path / "warehouse" / "namer.pt"
    source.parent.mkdir(parents=True)
    source.write_bytes(b"weights" * 1000)
    paths = DataPaths(tmp_path)
    card = pd.Series({"profile": "quick", "checkpoint": str(source),
                      "checkpoint_sha256": "ignored", "seed": 11})
    target = model_store.export_model(paths, "object_namer_model", card, "make it",
                                      {"accuracy": 0.5})
    assert target == tmp_path / "models" / "namer_quick" / "model.pt"
    assert target.read_bytes() == source.read_bytes()
    assert model_store.committed_dir(paths, "object_namer_model", "quick") == target.parent
    manifest = json.loads((target.parent / "manifest.json").read_text())
    assert manifest["sha256"] == sha256_file(target) and manifest["made_by"] == "make it"
    assert manifest["card"] == {"profile": "quick", "seed": 11}
    assert manifest["evaluation"] == {"accuracy": 0.5}
    assert sorted(p.name for p in target.parent.iterdir()) == ["manifest.json", "model.pt"]
    with pytest.raises(FileNotFoundError, match="checkpoint of object_namer_model not found"):
        model_store.export_model(paths, "object_namer_model",
                                 card.copy().replace({str(source): str(tmp_path / "gone.pt")}),
                                 "make it")
