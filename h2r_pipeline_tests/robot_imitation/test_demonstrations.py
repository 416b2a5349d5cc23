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

