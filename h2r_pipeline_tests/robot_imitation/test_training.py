"""Training glue: every algorithm trains, exports and reloads; resume keeps the step count."""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace

import numpy as np
import pytest
import torch as th

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.asym_ppo import PrivilegedObservation
from h2r_pipeline.robot_imitation.normalization import RunningMeanVar

SMALL_ENV = {"n_objects": 19, "max_steps": 40}


def tiny_config(algorithm: str, **overrides):
    cfg = T.default_config(algorithm)
    # checkpoints at fixed steps only (no wall-clock cadence): the tests name the steps
    kw: dict = {"net_arch": (16, 16), "checkpoint_every": 100, "log_every": 50,
                "checkpoint_seconds": 0.0}
    if algorithm in ("td3", "ddpg", "sac"):
        kw.update(learning_starts=50, buffer_size=2_000, batch_size=16)
    else:
        kw.update(n_steps=64, batch_size=32, n_epochs=1)
    kw.update(overrides)
    return replace(cfg, **kw)


@pytest.mark.parametrize("algorithm", T.ALGORITHMS)
def test_each_algorithm_trains_saves_and_reloads_a_policy_that_acts_like_the_model(
        tmp_path, algorithm, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3 would put its log folder
    reports: list[dict] = []
    res = T.train_policy("reach", algorithm, tiny_config(algorithm), tmp_path / algorithm,
                         seed=3, total_steps=150, progress=reports.append, env_kwargs=SMALL_ENV)
    assert res.steps >= 150
    assert not list(scratch.glob("SB3-*"))  # training leaves no empty log folders behind
    assert reports and set(reports[0]) >= {"steps", "episodes", "mean_return", "success_rate",
                                           "seconds", "cpu_seconds"}
    policy = T.load_policy(res.policy_path)
    assert policy.algorithm == algorithm and policy.action == "reach"

    env = T.make_env("reach", **SMALL_ENV)
    obs, _ = env.reset(seed=11)
    action = policy.act(obs)
    assert action.shape == (7,) and np.all(np.abs(action) <= 1.0)
    env.step(action)
    env.close()

    # the exported actor + frozen normaliser reproduce the SB3 model's deterministic action
    model = T._algorithm_class(algorithm).load(res.checkpoint_dir / "model.zip", device="cpu")
    norm = json.loads((res.checkpoint_dir / "normalizer.json").read_text())
    model_obs = np.concatenate([obs, obs]) if algorithm == "asym_ppo" else obs
    expected, _ = model.predict(T.normalize_with(norm, model_obs), deterministic=True)
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-5)


def test_killed_training_resumes_from_last_checkpoint_with_its_step_count(tmp_path):
    cfg = tiny_config("td3", log_every=10)

    def kill_after_250(report):
        if report["steps"] >= 250:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=400,
                       progress=kill_after_250, env_kwargs=SMALL_ENV)
    ckpt = T.latest_checkpoint(tmp_path)
    assert ckpt is not None and ckpt.name == "step_0000000200"
    assert not (tmp_path / "policy").exists()
    episodes_at_kill = json.loads((ckpt / "state.json").read_text())["episodes"]

    res = T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=400,
                         env_kwargs=SMALL_ENV)
    assert res.resumed_from_steps == 200
    assert res.steps == 400
    model = T.PaperTD3.load(res.checkpoint_dir / "model.zip", device="cpu")
    assert model.num_timesteps == 400
    curve = T.read_curve(res.curve_path)
    assert [r["episode"] for r in curve] == list(range(1, len(curve) + 1))
    assert len(curve) > episodes_at_kill and curve[-1]["steps"] <= 400


def test_resume_restores_replay_buffer_and_frozen_normaliser(tmp_path):
    # every 50 steps: a 300-step run checkpoints at least every 75 (four per run)
    cfg = tiny_config("td3", freeze_normalizer_after=60, checkpoint_every=50)
    T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=300,
                   env_kwargs=SMALL_ENV, stop_after_steps=100)
    ckpt = T.latest_checkpoint(tmp_path)
    saved_norm = json.loads((ckpt / "normalizer.json").read_text())
    runner = T._Runner("reach", "td3", cfg, tmp_path, 0, 300, None, SMALL_ENV, None, None)
    runner.setup(resume=True)
    assert runner.model.replay_buffer.size() == 100
    assert runner.venv.get_attr("frozen") == [True]
    assert runner.venv.env_method("state_dict")[0]["n"] == saved_norm["n"]
    runner.venv.close()


def test_planner_demonstrations_fill_the_buffer_and_warm_start_the_actor(tmp_path):
    cfg = tiny_config("td3", demo_episodes=2, demo_noise=0.1, bc_updates=300,
                      critic_warmup_updates=10,
                      learning_starts=10, freeze_normalizer_after=0)
    runner = T._Runner("reach", "td3", cfg, tmp_path, 0, 60, None, SMALL_ENV, None, None)
    runner.setup(resume=False)
    untrained = {k: v.clone() for k, v in runner.model.actor.state_dict().items()}
    runner.seed_with_demonstrations()
    n = runner.state.demo_transitions
    assert n > 10 and runner.model.replay_buffer.size() == n
    assert runner.model.actor_frozen_until == 10
    # behaviour cloning moved the actor towards the planner's actions
    buf = runner.model.replay_buffer
    obs = th.as_tensor(buf.observations[:n, 0])
    demo_actions = th.as_tensor(buf.actions[:n, 0])
    with th.no_grad():
        err = th.nn.functional.mse_loss(runner.model.actor(obs), demo_actions).item()
        runner.model.actor.load_state_dict(untrained)
        err_before = th.nn.functional.mse_loss(runner.model.actor(obs), demo_actions).item()
    assert err < 0.5 * err_before
    runner.venv.close()


def test_merged_normaliser_equals_welford_over_all_observations():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(30, 4)), rng.normal(2.0, 3.0, size=(50, 4))
    states = []
    for part in (a, b):
        r = RunningMeanVar(4)
        for x in part:
            r.update(x)
        states.append({"n": r.n, "mean": r.mean.tolist(), "m2": r.m2.tolist(),
                       "indices": [0, 1, 2, 3], "epsilon": 1e-7, "clip": None})
    merged = T.merge_normalizer_states(states)
    both = np.concatenate([a, b])
    assert merged["n"] == 80
    np.testing.assert_allclose(merged["mean"], both.mean(0))
    np.testing.assert_allclose(np.asarray(merged["m2"]) / 80, both.var(0))
    normed = T.normalize_with(merged, both)
    np.testing.assert_allclose(normed.mean(0), 0.0, atol=1e-5)


def test_privileged_half_is_the_noise_free_observation():
    env = PrivilegedObservation(T.make_env("reach", **SMALL_ENV))
    obs, _ = env.reset(seed=4)
    clean_env = T.make_env("reach", obs_noise=False, **SMALL_ENV)
    clean, _ = clean_env.reset(seed=4)
    noisy, privileged = obs[:37], obs[37:]
    np.testing.assert_allclose(privileged, clean, atol=1e-6)
    assert not np.allclose(noisy, privileged)
    np.testing.assert_allclose(noisy[:6], privileged[:6], atol=0.0051)
    env.close()
    clean_env.close()


def test_asymmetric_policy_actor_ignores_privileged_half_and_critic_ignores_noisy_half(tmp_path):
    res = T.train_policy("reach", "asym_ppo", tiny_config("asym_ppo"), tmp_path, seed=0,
                         total_steps=64, env_kwargs=SMALL_ENV)
    model = T.PPO.load(res.checkpoint_dir / "model.zip", device="cpu")
    x = th.zeros(1, 74)
    y = x.clone()
    y[0, 40] = 5.0  # change the privileged half only
    z = x.clone()
    z[0, 3] = 5.0  # change the noisy half only
    pol = model.policy
    with th.no_grad():
        assert th.equal(pol.get_distribution(x).distribution.mean,
                        pol.get_distribution(y).distribution.mean)
        assert th.equal(pol.predict_values(x), pol.predict_values(z))
        assert not th.equal(pol.predict_values(x), pol.predict_values(y))


def test_named_configurations_carry_the_paper_and_authors_values():
    p = T.TD3Config.paper()
    assert (p.learning_rate_actor, p.learning_rate_critic, p.gamma, p.tau, p.buffer_size,
            p.batch_size, p.policy_delay, p.exploration_noise, p.target_noise,
            p.noise_clip) == (4e-4, 4e-4, 0.99, 0.005, 1_000_000, 256, 2, 0.2, 0.2, 0.5)
    a = T.TD3Config.authors()
    assert a.net_arch == (512, 512) and a.learning_rate_actor == 1e-4
    assert (a.learning_starts, a.random_steps, a.noise_decay_steps) == (25_600, 20_000, 500_000)
    assert a.exploration_noise_final == 0.0
    assert T.default_config("sac").ent_coef == 0.1
    d = T.default_config("ddpg")
    assert (d.learning_rate_actor, d.learning_rate_critic, d.tau) == (1e-4, 1e-3, 0.001)
    assert T.config_from_dict(T.config_to_dict(a)) == a


def test_bad_requests_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm"):
        T.train_policy("reach", "a2c", None, tmp_path)
    with pytest.raises(ValueError, match="needs a PPOConfig"):
        T.train_policy("reach", "ppo", T.TD3Config(), tmp_path)
    with pytest.raises(ValueError, match="unknown profile"):
        T.profile_steps("huge", "reach")
    with pytest.raises(FileNotFoundError, match="not a policy folder"):
        T.load_policy(tmp_path)


def test_load_policy_rejects_weights_that_do_not_match_their_hash(tmp_path):
    actor = th.nn.Sequential(th.nn.Linear(37, 4), th.nn.ReLU(), th.nn.Linear(4, 7), th.nn.Tanh())
    T.Policy(actor, None, {"algorithm": "td3", "action": "reach"}).save(tmp_path)
    assert T.load_policy(tmp_path).act(np.zeros(37)).shape == (7,)
    doc = json.loads((tmp_path / "policy.json").read_text())
    doc["sha256"] = "0" * 64
    (tmp_path / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="do not match"):
        T.load_policy(tmp_path)


def test_td3_bc_fine_tune_trains_on_expert_labels_and_keeps_them_across_resume(tmp_path):
    cfg = tiny_config("td3", demo_episodes=1, bc_updates=20, dagger_rounds=1, dagger_episodes=1,
                      bc_refit_updates=20, bc_weight=1.0, learning_starts=10,
                      checkpoint_every=40, freeze_normalizer_after=0)
    T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=120,
                   env_kwargs=SMALL_ENV, stop_after_steps=40)
    ckpt = T.latest_checkpoint(tmp_path)
    with np.load(ckpt / "bc_data.npz") as bc:
        n_labels = len(bc["obs"])
    assert n_labels > 0
    runner = T._Runner("reach", "td3", cfg, tmp_path, 0, 120, None, SMALL_ENV, None, None)
    runner.setup(resume=True)
    assert len(runner.model.bc_obs) == n_labels and runner.model.bc_weight == 1.0
    before = {k: v.clone() for k, v in runner.model.actor.state_dict().items()}
    runner.learn()
    assert runner.state.steps == 120
    after = runner.model.actor.state_dict()
    assert any(not th.equal(before[k], after[k]) for k in before)
    runner.venv.close()


def test_profiles_choose_configurations_and_step_counts():
    assert T.profile_steps("paper", "put") == 3_500_000
    assert T.profile_config("paper", "td3") == T.TD3Config.paper()
    assert T.profile_config("quick", "td3").name == "fast"
    smoke = T.profile_config("smoke", "td3")
    assert smoke.demo_episodes <= 3 and smoke.net_arch == (32, 32)
    assert isinstance(T.profile_config("smoke", "asym_ppo"), T.PPOConfig)


def test_committed_policy_is_found_with_its_manifest(tmp_path):
    actor = th.nn.Sequential(th.nn.Linear(37, 4), th.nn.ReLU(), th.nn.Linear(4, 7), th.nn.Tanh())
    assert T.committed_policy_dir("reach", root=tmp_path) is None
    T.Policy(actor, None, {"algorithm": "td3", "action": "reach", "steps": 5}).save(
        tmp_path / "reach")
    found = T.committed_policy_dir("reach", root=tmp_path)
    assert found == tmp_path / "reach"
    rows = [{"threshold_cm": 2.0, "success_rate": 1.0}]
    doc = json.loads(T.write_manifest(found, command="make it", evaluation=rows).read_text())
    assert doc["command"] == "make it" and doc["steps"] == 5 and doc["evaluation"] == rows
    assert T.committed_policy_dir("reach", "sac", root=tmp_path) is None


def test_committed_policies_load_match_their_manifest_and_act():
    from h2r_pipeline.settings import REPO_ROOT

    root = REPO_ROOT / "data" / "policies"
    dirs = [d for d in sorted(root.glob("*")) if (d / "manifest.json").exists()]
    if not dirs:
        pytest.skip("no committed policies")
    for d in dirs:
        policy = T.load_policy(d)
        manifest = json.loads((d / "manifest.json").read_text())
        assert manifest["sha256"] == policy.sha256 and manifest["action"] == d.name
        assert (d / "actor.pt").stat().st_size < 5 * 2 ** 20
        assert policy.act(np.zeros(37, dtype=np.float32)).shape == (7,)


def test_dagger_rollouts_label_the_actors_states_with_the_planner(tmp_path):
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

    cfg = tiny_config("td3")
    runner = T._Runner("pick", "td3", cfg, tmp_path, 0, 60, None, SMALL_ENV, None, None)
    runner.setup(resume=False)
    batch = T.planner_rollouts(runner.model, None, "pick", 1, seed=7, env_kwargs=SMALL_ENV)
    runner.venv.close()
    # the actor drove: every executed action is its deterministic output on that state
    with th.no_grad():
        own = runner.model.actor(th.as_tensor(batch["obs"], dtype=th.float32)).numpy()
    np.testing.assert_allclose(batch["action"], own, atol=1e-6)
    # replaying the actor's actions, a planner asked in each visited state gives the labels
    env = T.make_env("pick", **SMALL_ENV)
    obs, _ = env.reset(seed=7)
    planner = ScriptedPlanner(env)
    for t, executed in enumerate(batch["action"]):
        np.testing.assert_allclose(obs, batch["obs"][t])
        np.testing.assert_allclose(np.clip(planner.act(), -1, 1), batch["label"][t], atol=1e-6)
        obs, *_ = env.step(executed)
    env.close()
    assert not np.allclose(batch["action"], batch["label"])


def test_dagger_beta_one_executes_the_planner_and_demo_tau_extends_demonstrations(tmp_path):
    cfg = tiny_config("td3")
    runner = T._Runner("reach", "td3", cfg, tmp_path, 0, 60, None, SMALL_ENV, None, None)
    runner.setup(resume=False)
    batch = T.planner_rollouts(runner.model, None, "reach", 1, seed=3, env_kwargs=SMALL_ENV,
                               beta=1.0)
    runner.venv.close()
    np.testing.assert_allclose(batch["action"], batch["label"])
    assert batch["successes"].all()
    # with an unreachable success threshold the demonstrations run to the step limit, so the
    # actor also sees the planner hold still at the goal
    strict = tiny_config("td3", demo_episodes=2, demo_tau_d=1e-9, bc_updates=20,
                         learning_starts=10)
    runner = T._Runner("reach", "td3", strict, tmp_path / "strict", 0, 60, None, SMALL_ENV,
                       None, None)
    runner.setup(resume=False)
    runner.seed_with_demonstrations()
    runner.venv.close()
    steps = SMALL_ENV["max_steps"]
    assert runner.state.demo_transitions == 2 * steps
