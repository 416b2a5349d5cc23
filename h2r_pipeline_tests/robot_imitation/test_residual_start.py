"""Tier 2: every algorithm fine-tuned from the same cloned start as a residual on it (real
env, real SB3, the committed tier-2 put start, the tier2_smoke profile)."""

import numpy as np
import pytest
import torch as th

from h2r_pipeline.robot_imitation import drl_comparison as dc
from h2r_pipeline.robot_imitation.env_factory import make_env, normalize_with
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.robot_imitation.residual_start import (
    START_PRIOR,
    ResidualOnBase,
    compose_policy,
    learner_config,
)
from h2r_pipeline.robot_imitation.rl_configs import default_config
from h2r_pipeline.settings import DRL_COMPARISON_PROFILES, REPO_ROOT
from h2r_pipeline.splits import RL_EVALUATION

TIER2_SMOKE = DRL_COMPARISON_PROFILES["tier2_smoke"]
START = REPO_ROOT / "data" / "drl_comparison" / "starts" / "put"


@pytest.fixture(scope="module")
def base():
    return load_policy(START)


def test_the_wrapper_executes_the_base_action_plus_the_scaled_residual(base):
    env = ResidualOnBase(make_env("put"), base, 0.1)
    x, _ = env.reset(seed=RL_EVALUATION.start)
    n = env.env.action_space.shape[0]
    assert env.action_space.shape == (n,) and float(env.action_space.high[0]) == 1.0
    # the learner reads the observation the base reads: normalised with its statistics
    assert np.all(np.abs(x) <= base.normalizer["clip"] + 1e-6)
    a_base = env.base_action()
    with th.no_grad():
        assert np.allclose(a_base, base.actor(th.as_tensor(x[None])).numpy()[0])
    seen = []
    inner_step = env.env.step
    env.env.step = lambda a: (seen.append(np.array(a)), inner_step(a))[1]
    env.step(np.ones(n, dtype=np.float32) * 5.0)  # clipped to 1 before scaling
    assert np.allclose(seen[0], np.clip(a_base + 0.1, -1, 1), atol=1e-6)
    env.close()
    with pytest.raises(ValueError, match="reads 37 observation entries"):
        ResidualOnBase(make_env("put", observation="paper+hold"), base, 0.1)
    with pytest.raises(ValueError, match="positive"):
        ResidualOnBase(make_env("put"), base, 0.0)


def test_a_composed_policy_is_the_base_where_the_residual_is_zero_and_is_named_by_what_ran(
        base, tmp_path):
    n = [m for m in base.actor.modules() if isinstance(m, th.nn.Linear)][-1].out_features
    learned_actor = th.nn.Sequential(th.nn.Linear(37, 8), th.nn.ReLU(), th.nn.Linear(8, n),
                                     th.nn.Tanh())
    th.nn.init.zeros_(learned_actor[2].weight)
    th.nn.init.zeros_(learned_actor[2].bias)
    from h2r_pipeline.robot_imitation.policy import Policy

    cfg = learner_config(default_config("sac", "paper"))
    assert (cfg.normalize, cfg.demo_episodes, cfg.bc_updates) == (False, 0, 0)
    learned = Policy(learned_actor, None, {"config": {"learning_starts": 10}, "learner": "sac",
                                           "rl_updates": 40, "seed": 0, "trained_on": {}})
    composed = compose_policy(learned, base, 0.1, START)
    assert composed.algorithm == f"sac (from {base.algorithm})"
    assert "residual 0.1 on the frozen start" in composed.meta["trained_with"]
    assert composed.meta["init_policy"]["sha256"] == base.sha256
    obs = make_env("put", seed=RL_EVALUATION.start).reset(seed=RL_EVALUATION.start)[0]
    assert np.allclose(composed.act(obs), base.act(obs), atol=1e-6)
    again = load_policy(composed.save(tmp_path / "p"))
    assert np.allclose(again.act(obs), base.act(obs), atol=1e-6)
    assert again.normalizer == base.normalizer
    with pytest.raises(ValueError, match="no normaliser of its own"):
        compose_policy(Policy(learned_actor, base.normalizer, learned.meta), base, 0.1, START)


def test_tier_2_fine_tunes_all_five_from_the_same_start_with_the_same_steps_and_seeds():
    cells = dc.profile_cells(TIER2_SMOKE)
    assert {c.prior for c in cells} == {START_PRIOR}
    assert sorted({c.algorithm for c in cells}) == sorted(dc.ALGORITHMS)
    assert len({c.seed for c in cells}) >= 3
    starts = {dc.start_policy_dir(c, TIER2_SMOKE) for c in cells}
    assert starts == {START}
    for c in cells:
        cfg = dc.cell_config(c, TIER2_SMOKE)
        assert (cfg.normalize, cfg.demo_episodes, cfg.bc_updates) == (False, 0, 0)
        assert dc.cell_steps(c, TIER2_SMOKE) == TIER2_SMOKE.steps
    tier2 = DRL_COMPARISON_PROFILES["tier2"]
    assert tier2.priors == (START_PRIOR,) and len(tier2.seeds) >= 3
    # the key changes with the start's weights and the residual scale
    from dataclasses import replace
    cell = cells[0]
    assert dc.cell_key(cell, TIER2_SMOKE) != dc.cell_key(
        cell, replace(TIER2_SMOKE, residual_scale=0.2))
    with pytest.raises(ValueError, match="needs a profile with start_policy"):
        dc.start_policy_dir(cell, replace(TIER2_SMOKE, start_policy=None))


@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_a_tier_2_cell_trains_a_residual_on_the_start_and_is_evaluated_as_one_policy(
        algorithm, tmp_path):
    result = dc.run_cell(dc.Cell("put", algorithm, START_PRIOR, 0), "tier2_smoke", tmp_path,
                         log=lambda _m: None)
    start = load_policy(START)
    policy = load_policy(next(tmp_path.glob("tier2_smoke/put/*/train-*/policy_from_start")))
    assert policy.meta["init_policy"]["sha256"] == start.sha256
    assert policy.meta["rl_updates"] > 0
    assert policy.algorithm == f"{algorithm} (from {start.algorithm})"
    assert policy.normalizer == start.normalizer
    rows = dc.cell_rows(result)
    assert set(rows["algorithm"]) == {policy.algorithm}
    # the row's name still leads back to its partition's algorithm (the asset check counts cells so)
    assert {dc.algorithm_slot(a) for a in rows["algorithm"]} == {algorithm}
    assert (result.table["episodes"] == TIER2_SMOKE.evaluation_episodes).all()
    assert result.episodes["seed"].min() == RL_EVALUATION.start
    assert result.meta["policy_sha256"] == policy.sha256
    curves = dc.learning_curves([result])
    assert set(curves["algorithm"]) == {policy.algorithm}
    # the residual moved the actions by at most the scale
    obs = make_env("put").reset(seed=RL_EVALUATION.start)[0]
    x = normalize_with(start.normalizer, obs[None])
    with th.no_grad():
        gap = np.abs(policy.actor(th.as_tensor(x)).numpy() - start.actor(th.as_tensor(x)).numpy())
    assert gap.max() <= 0.1 + 1e-6
    # reused, not retrained, on a second call
    again = dc.run_cell(dc.Cell("put", algorithm, START_PRIOR, 0), "tier2_smoke", tmp_path,
                        allow_training=False, log=lambda _m: None)
    assert again.meta["source"] == "run store"
