"""One TD3+BC gradient update of ``PaperTD3.train`` against the formulas, recomputed by hand.

Critic (Eqs. 9-10): y = r + gamma (1 - d) min_i Q'_i(s', clip(pi'(s') + eps, -1, 1)), loss
sum_i MSE(Q_i(s, a), y). Actor (Eq. 11 with the TD3+BC term): -lambda mean Q_1(s, pi(s)) +
w_bc MSE(pi(s_e), a_e), lambda = alpha / mean |Q_1(s, pi(s))|. Then Polyak averaging with tau.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

from h2r_pipeline.robot_imitation.env_factory import build_vec_env
from h2r_pipeline.robot_imitation.paper_td3 import build_model
from h2r_pipeline.robot_imitation.rl_configs import default_config


def _model():
    cfg = replace(default_config("td3"), net_arch=(8, 8), batch_size=4, buffer_size=64,
                  learning_starts=0, policy_delay=1, target_noise=0.0, bc_weight=3.0,
                  bc_alpha=2.5, tau=0.1, gamma=0.9, normalize=False)
    venv = build_vec_env("reach", "td3", cfg, 0, {"n_objects": 1}, None)
    return build_model("td3", cfg, venv, 0), venv


def test_one_td3_bc_update_equals_the_formula():
    model, venv = _model()
    rng = np.random.default_rng(0)
    s, s2 = rng.normal(size=(1, 37)).astype(np.float32), rng.normal(size=(1, 37)).astype(np.float32)
    a = rng.uniform(-1, 1, (1, 7)).astype(np.float32)
    r, done = np.array([0.7], dtype=np.float32), np.array([0.0], dtype=np.float32)
    # one transition fills the buffer, so every sampled batch is that transition
    for _ in range(64):
        model.replay_buffer.add(s, s2, a, r, done, [{}])
    e_obs = rng.normal(size=(1, 37)).astype(np.float32)
    e_act = rng.uniform(-1, 1, (1, 7)).astype(np.float32)
    model.set_bc_data(e_obs, e_act)
    actor, critic = copy.deepcopy(model.actor), copy.deepcopy(model.critic)
    actor_t, critic_t = copy.deepcopy(model.actor_target), copy.deepcopy(model.critic_target)
    model._n_updates = 0
    model.set_logger(Logger(folder=None, output_formats=[]))
    actor0 = copy.deepcopy(model.actor)
    model.train(gradient_steps=1, batch_size=4)

    S, S2, A = (th.as_tensor(np.repeat(x, 4, 0)) for x in (s, s2, a))
    R, D = th.full((4, 1), 0.7), th.zeros(4, 1)
    with th.no_grad():
        nxt = actor_t(S2).clamp(-1, 1)  # target noise 0
        y = R + (1 - D) * 0.9 * th.min(*critic_t(S2, nxt))
    c_opt = th.optim.Adam(critic.parameters(), lr=model.critic_lr)
    loss = sum(th.nn.functional.mse_loss(q, y) for q in critic(S, A))
    c_opt.zero_grad()
    loss.backward()
    c_opt.step()
    for mine, theirs in zip(critic.parameters(), model.critic.parameters(), strict=True):
        assert th.allclose(mine, theirs, atol=1e-6)

    a_opt = th.optim.Adam(actor.parameters(), lr=model.actor_lr)
    q = critic.q1_forward(S, actor(S))
    lam = 2.5 / q.abs().mean().detach()
    E_obs, E_act = th.as_tensor(np.repeat(e_obs, 4, 0)), th.as_tensor(np.repeat(e_act, 4, 0))
    a_loss = -lam * q.mean() + 3.0 * th.nn.functional.mse_loss(actor(E_obs), E_act)
    a_opt.zero_grad()
    a_loss.backward()
    a_opt.step()
    for mine, theirs in zip(actor.parameters(), model.actor.parameters(), strict=True):
        assert th.allclose(mine, theirs, atol=1e-6)
    # Polyak: target <- tau * online + (1 - tau) * target
    for t0, online, t1 in zip(actor_t.parameters(), actor.parameters(),
                              model.actor_target.parameters(), strict=True):
        assert th.allclose(t1, 0.1 * online + 0.9 * t0, atol=1e-6)
    # the check can fail: without the lambda normalisation the update lands elsewhere
    alt = actor0
    alt_opt = th.optim.Adam(alt.parameters(), lr=model.actor_lr)
    alt_loss = -critic.q1_forward(S, alt(S)).mean() + 3.0 * th.nn.functional.mse_loss(
        alt(E_obs), E_act)
    alt_opt.zero_grad()
    alt_loss.backward()
    alt_opt.step()
    assert not all(th.allclose(x, y, atol=1e-6)
                   for x, y in zip(alt.parameters(), model.actor.parameters(), strict=True))
    venv.close()


def test_the_q_filtered_residual_penalty_counts_only_states_where_the_base_rates_higher(
        tmp_path):
    from h2r_pipeline.robot_imitation.paper_td3 import load_base_actor
    from h2r_pipeline.robot_imitation.policy import Policy
    from h2r_pipeline.robot_imitation.rl_configs import TD3Config

    th.manual_seed(0)
    base = th.nn.Sequential(th.nn.Linear(37, 8), th.nn.ReLU(), th.nn.Linear(8, 7), th.nn.Tanh())
    Policy(base, None, {"action": "reach"}).save(tmp_path / "base")
    cfg = TD3Config.finetune(str(tmp_path / "base"), net_arch=(8, 8), batch_size=64,
                             buffer_size=128, learning_starts=0, normalize=False,
                             residual_q_filter=True)
    venv = build_vec_env("reach", "td3", cfg, 0, {"n_objects": 1}, None)
    model = build_model("td3", cfg, venv, 0)
    load_base_actor(model, base)
    mu = model.actor.mu
    th.nn.init.normal_(mu.residual[-2].weight, std=1.0)  # a residual that moves the action
    rng = np.random.default_rng(1)
    for _ in range(64):
        s, s2 = (rng.normal(size=(1, 37)).astype(np.float32) for _ in range(2))
        model.replay_buffer.add(s, s2, rng.uniform(-1, 1, (1, 7)).astype(np.float32),
                                np.array([0.1], np.float32), np.array([0.0], np.float32), [{}])
    data = model.replay_buffer.sample(64)
    with th.no_grad():
        act, base_act = model.actor(data.observations), mu.base_action(data.observations)
        keep = (model.critic.q1_forward(data.observations, base_act)
                > model.critic.q1_forward(data.observations, act)).float()
        per_state = (((act - base_act) / mu.scale) ** 2).mean(dim=1, keepdim=True)
    _, reg = model._residual_actor_step(data)
    assert 0 < keep.mean() < 1  # a mixed batch: the filter has something to drop
    assert np.isclose(reg, float((keep * per_state).mean()), rtol=1e-5)
    assert reg < float(per_state.mean())  # the unfiltered penalty is larger
    venv.close()
