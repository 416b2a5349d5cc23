"""Training glue: every algorithm trains, exports and reloads; resume keeps the step count."""

from __future__ import annotations

import json
import tempfile

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from tiny_rl import SMALL_ENV, tiny_config

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.checkpoints import latest_checkpoint
from h2r_pipeline.robot_imitation.env_factory import make_env, normalize_with
from h2r_pipeline.robot_imitation.paper_td3 import PaperTD3, algorithm_class
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.robot_imitation.rl_configs import ALGORITHMS, TD3Config
from h2r_pipeline.robot_imitation.training_curve import read_curve


@pytest.mark.parametrize("algorithm", ALGORITHMS)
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
    policy = load_policy(res.policy_path)
    assert policy.algorithm == algorithm and policy.action == "reach"

    env = make_env("reach", **SMALL_ENV)
    obs, _ = env.reset(seed=11)
    action = policy.act(obs)
    assert action.shape == (7,) and np.all(np.abs(action) <= 1.0)
    env.step(action)
    env.close()

    # the exported actor + frozen normaliser reproduce the SB3 model's deterministic action
    model = algorithm_class(algorithm).load(res.checkpoint_dir / "model.zip", device="cpu")
    norm = json.loads((res.checkpoint_dir / "normalizer.json").read_text())
    model_obs = np.concatenate([obs, obs]) if algorithm == "asym_ppo" else obs
    expected, _ = model.predict(normalize_with(norm, model_obs), deterministic=True)
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-5)


def test_killed_training_resumes_from_last_checkpoint_with_its_step_count(tmp_path):
    cfg = tiny_config("td3", log_every=10)

    def kill_after_250(report):
        if report["steps"] >= 250:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=400,
                       progress=kill_after_250, env_kwargs=SMALL_ENV)
    ckpt = latest_checkpoint(tmp_path)
    assert ckpt is not None and ckpt.name == "step_0000000200"
    assert not (tmp_path / "policy").exists()
    episodes_at_kill = json.loads((ckpt / "state.json").read_text())["episodes"]

    res = T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=400,
                         env_kwargs=SMALL_ENV)
    assert res.resumed_from_steps == 200
    assert res.steps == 400
    model = PaperTD3.load(res.checkpoint_dir / "model.zip", device="cpu")
    assert model.num_timesteps == 400
    curve = read_curve(res.curve_path)
    assert [r["episode"] for r in curve] == list(range(1, len(curve) + 1))
    assert len(curve) > episodes_at_kill and curve[-1]["steps"] <= 400


def test_resume_restores_replay_buffer_and_frozen_normaliser(tmp_path):
    # every 50 steps: a 300-step run checkpoints at least every 75 (four per run)
    cfg = tiny_config("td3", freeze_normalizer_after=60, checkpoint_every=50)
    T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=300,
                   env_kwargs=SMALL_ENV, stop_after_steps=100)
    ckpt = latest_checkpoint(tmp_path)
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


def test_asymmetric_policy_actor_ignores_privileged_half_and_critic_ignores_noisy_half(tmp_path):
    res = T.train_policy("reach", "asym_ppo", tiny_config("asym_ppo"), tmp_path, seed=0,
                         total_steps=64, env_kwargs=SMALL_ENV)
    model = PPO.load(res.checkpoint_dir / "model.zip", device="cpu")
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


def test_td3_bc_fine_tune_trains_on_expert_labels_and_keeps_them_across_resume(tmp_path):
    cfg = tiny_config("td3", demo_episodes=1, bc_updates=20, dagger_rounds=1, dagger_episodes=1,
                      bc_refit_updates=20, bc_weight=1.0, learning_starts=10,
                      checkpoint_every=40, freeze_normalizer_after=0)
    T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=120,
                   env_kwargs=SMALL_ENV, stop_after_steps=40)
    ckpt = latest_checkpoint(tmp_path)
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


def test_bad_requests_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm"):
        T.train_policy("reach", "a2c", None, tmp_path)
    with pytest.raises(ValueError, match="needs a PPOConfig"):
        T.train_policy("reach", "ppo", TD3Config(), tmp_path)
    with pytest.raises(ValueError, match="total_steps must be positive"):
        T.train_policy("reach", "td3", None, tmp_path, total_steps=0)


def _weights(run_dir) -> dict[str, th.Tensor]:
    """Every parameter and buffer of the final model's policy (actor, critics, targets)."""
    ckpt = latest_checkpoint(run_dir)
    return PaperTD3.load(ckpt / "model.zip", device="cpu").policy.state_dict()


def _assert_bit_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> None:
    assert a.keys() == b.keys()
    differ = [k for k in a if not th.equal(a[k], b[k])]
    assert not differ, f"weights differ after resume: {differ}"


#: a short TD3 run that updates from step 50 on, with checkpoints every 50 steps
EXACT_STEPS = 400


def _exact_config():
    return tiny_config("td3", checkpoint_every=50, log_every=1, learning_starts=50)


@pytest.fixture(scope="module")
def uninterrupted_weights(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    T.train_policy("reach", "td3", _exact_config(), out, seed=3, total_steps=EXACT_STEPS,
                   env_kwargs=SMALL_ENV)
    return _weights(out)


def test_resume_after_a_stop_at_a_random_step_gives_bit_equal_weights(
        tmp_path, uninterrupted_weights):
    stop = int(np.random.default_rng().integers(60, EXACT_STEPS - 20))
    T.train_policy("reach", "td3", _exact_config(), tmp_path, seed=3, total_steps=EXACT_STEPS,
                   env_kwargs=SMALL_ENV, stop_after_steps=stop)
    res = T.train_policy("reach", "td3", _exact_config(), tmp_path, seed=3,
                         total_steps=EXACT_STEPS, env_kwargs=SMALL_ENV)
    assert res.resumed_from_steps is not None and res.resumed_from_steps <= stop
    _assert_bit_equal(_weights(tmp_path), uninterrupted_weights)


_KILLED_CHILD = r"""
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[4])
from tiny_rl import SMALL_ENV, tiny_config
from h2r_pipeline.robot_imitation import training as T
out, kill_at = Path(sys.argv[1]), int(sys.argv[2])
cfg = tiny_config("td3", checkpoint_every=50, log_every=1, learning_starts=50)

def wait_for_kill(report):
    if report["steps"] >= kill_at:  # mid-rollout, past a checkpoint: wait for SIGKILL
        (out / "at_kill_point").write_text(str(report["steps"]))
        while True:
            time.sleep(1)

T.train_policy("reach", "td3", cfg, out, seed=3, total_steps=int(sys.argv[3]),
               env_kwargs=SMALL_ENV, progress=wait_for_kill)
"""


def test_sigkilled_run_resumes_to_bit_equal_weights(tmp_path, uninterrupted_weights):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    kill_at = int(np.random.default_rng().integers(60, EXACT_STEPS - 20))
    here = str(Path(__file__).parent)
    child = subprocess.Popen([sys.executable, "-c", _KILLED_CHILD, str(tmp_path), str(kill_at),
                              str(EXACT_STEPS), here])
    try:
        while not (tmp_path / "at_kill_point").exists():
            assert child.poll() is None, "the child run ended before its kill point"
            time.sleep(0.2)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait()
    assert child.returncode == -signal.SIGKILL
    res = T.train_policy("reach", "td3", _exact_config(), tmp_path, seed=3,
                         total_steps=EXACT_STEPS, env_kwargs=SMALL_ENV)
    assert res.resumed_from_steps is not None and res.resumed_from_steps <= kill_at
    _assert_bit_equal(_weights(tmp_path), uninterrupted_weights)


def _cloned_policy(tmp_path):
    """A stand-in for a behaviour-cloned actor, saved as a policy folder."""
    from h2r_pipeline.robot_imitation.policy import Policy

    th.manual_seed(0)
    actor = th.nn.Sequential(th.nn.Linear(37, 16), th.nn.ReLU(), th.nn.Linear(16, 16),
                             th.nn.ReLU(), th.nn.Linear(16, 7), th.nn.Tanh())
    meta = {"learner": "td3", "action": "reach", "rl_updates": 0, "seed": 0,
            "config": {"bc_updates": 100, "demo_episodes": 5, "learning_starts": 0},
            "trained_on": {"training_envs": [0, 1], "demonstrations": [10_000, 10_005]},
            "trained_with": "bc (100 updates) + td3 (0 updates)", "algorithm": "bc"}
    return Policy(actor, None, meta).save(tmp_path / "cloned")


def test_residual_fine_tuning_starts_at_the_cloned_actor_and_is_named_for_what_ran(tmp_path):
    from h2r_pipeline.robot_imitation.env import LEARNABLE_ENV_KWARGS

    base_dir = _cloned_policy(tmp_path)
    base = load_policy(base_dir)
    x = np.random.default_rng(0).normal(size=(8, 37)).astype(np.float32)
    env_kwargs = {**SMALL_ENV, **LEARNABLE_ENV_KWARGS}
    frozen = TD3Config.finetune(str(base_dir), net_arch=(16, 16), learning_starts=50,
                                batch_size=16, critic_warmup_updates=10_000,
                                checkpoint_every=100, normalize=False)
    res = T.train_policy("reach", "td3", frozen, tmp_path / "frozen", seed=1, total_steps=120,
                         env_kwargs=env_kwargs)
    kept = load_policy(res.policy_path)
    assert np.array_equal(kept.act(x), base.act(x))  # zero residual, actor still frozen
    assert kept.algorithm == "td3 (from bc)" and kept.meta["prior"] == "bc"
    assert kept.meta["trained_with"].startswith("bc (100 updates) + td3 (70 updates, 0 actor")
    assert kept.meta["trained_on"]["demonstrations"] == [10_000, 10_005]
    assert kept.meta["trained_on"]["training_envs"] == [0, 2]

    moving = TD3Config.finetune(str(base_dir), net_arch=(16, 16), learning_starts=50,
                                batch_size=16, critic_warmup_updates=0, checkpoint_every=100,
                                normalize=False)
    res = T.train_policy("reach", "td3", moving, tmp_path / "moving", seed=1, total_steps=120,
                         env_kwargs=env_kwargs)
    tuned = load_policy(res.policy_path)
    delta = np.abs(tuned.act(x) - base.act(x))
    assert 0 < delta.max() <= moving.residual_scale + 1e-6  # the residual bounds the change
