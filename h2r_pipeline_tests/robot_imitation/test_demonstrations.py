"""Learning from demonstration: DART / DAgger rollouts labelled by the scripted planner."""

from __future__ import annotations

import numpy as np
import torch as th
from tiny_rl import SMALL_ENV, tiny_config

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.demonstrations import planner_rollouts
from h2r_pipeline.robot_imitation.env_factory import make_env


def test_dagger_rollouts_label_the_actors_states_with_the_planner(tmp_path):
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

    cfg = tiny_config("td3")
    runner = T._Runner("pick", "td3", cfg, tmp_path, 0, 60, None, SMALL_ENV, None, None)
    runner.setup(resume=False)
    batch = planner_rollouts(runner.model, None, "pick", 1, seed=7, env_kwargs=SMALL_ENV)
    runner.venv.close()
    # the actor drove: every executed action is its deterministic output on that state
    with th.no_grad():
        own = runner.model.actor(th.as_tensor(batch["obs"], dtype=th.float32)).numpy()
    np.testing.assert_allclose(batch["action"], own, atol=1e-6)
    # replaying the actor's actions, a planner asked in each visited state gives the labels
    env = make_env("pick", **SMALL_ENV)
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
    batch = planner_rollouts(runner.model, None, "reach", 1, seed=3, env_kwargs=SMALL_ENV,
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



def test_behaviour_cloning_fits_the_deterministic_action_of_every_algorithm(tmp_path):
    from h2r_pipeline.robot_imitation.demonstrations import behaviour_clone, cloned_module

    target = np.full(7, 0.4, dtype=np.float32)
    obs = np.random.default_rng(0).normal(size=(64, 37)).astype(np.float32)
    for algorithm in ("td3", "sac", "ppo"):
        runner = T._Runner("reach", algorithm, tiny_config(algorithm), tmp_path / algorithm, 0,
                           60, None, SMALL_ENV, None, None)
        runner.setup(resume=False)
        runner.venv.close()
        _, act = cloned_module(runner.model)
        with th.no_grad():
            before = float(((act(th.as_tensor(obs)) - th.as_tensor(target)) ** 2).mean())
        loss = behaviour_clone(runner.model, obs, np.tile(target, (64, 1)), 300, 3e-3, seed=0)
        assert loss < 0.01 < before, algorithm
        # what the exported policy does is what was cloned
        with th.no_grad():
            got = runner.model.predict(obs, deterministic=True)[0]
        np.testing.assert_allclose(got, np.tile(target, (64, 1)), atol=0.15)


def test_runs_with_one_demo_seed_share_one_collection_of_demonstrations(tmp_path):
    from h2r_pipeline.splits import RL_DEMONSTRATIONS, policy_trained_on

    cfg = tiny_config("ppo", demo_episodes=2, bc_updates=10, demo_seed=5)
    cache = tmp_path / "demos"
    first = T._Runner("reach", "ppo", cfg, tmp_path / "a", 0, 60, None, SMALL_ENV, None, None,
                      demo_cache=cache)
    first.setup(resume=False)
    first.seed_with_demonstrations()
    first.venv.close()
    (pkl,) = cache.glob("reach-*.pkl")
    stamp = pkl.stat().st_mtime_ns
    second = T._Runner("reach", "ppo", cfg, tmp_path / "b", 3, 60, None, SMALL_ENV, None, None,
                       demo_cache=cache)
    second.setup(resume=False)
    second.seed_with_demonstrations()
    second.venv.close()
    assert pkl.stat().st_mtime_ns == stamp and len(list(cache.glob("*.pkl"))) == 1
    assert second.state.demo_transitions == first.state.demo_transitions > 0
    # the held-out bookkeeping names the scenes the shared demonstrations came from
    start = RL_DEMONSTRATIONS.start + 5
    assert policy_trained_on({"demo_episodes": 2, "demo_seed": 5}, 3)["demonstrations"] == [
        start, start + 2]
