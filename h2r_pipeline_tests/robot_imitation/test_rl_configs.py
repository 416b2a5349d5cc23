"""Configurations: Table 4, the authors' values, ours, and what each run profile trains."""

from __future__ import annotations

import pytest

from h2r_pipeline.robot_imitation import rl_configs as C
from h2r_pipeline.settings import RL_PROFILES


def test_named_configurations_carry_the_paper_and_authors_values():
    p = C.TD3Config.paper()
    assert (p.learning_rate_actor, p.learning_rate_critic, p.gamma, p.tau, p.buffer_size,
            p.batch_size, p.policy_delay, p.exploration_noise, p.target_noise,
            p.noise_clip) == (4e-4, 4e-4, 0.99, 0.005, 1_000_000, 256, 2, 0.2, 0.2, 0.5)
    a = C.TD3Config.authors()
    assert a.net_arch == (512, 512) and a.learning_rate_actor == 1e-4
    assert (a.learning_starts, a.random_steps, a.noise_decay_steps) == (25_600, 20_000, 500_000)
    assert a.exploration_noise_final == 0.0
    assert C.default_config("sac").ent_coef == 0.1
    d = C.default_config("ddpg")
    assert (d.learning_rate_actor, d.learning_rate_critic, d.tau) == (1e-4, 1e-3, 0.001)
    assert C.config_from_dict(C.config_to_dict(a)) == a


def test_profiles_choose_configurations_and_step_counts():
    assert C.profile_steps("paper", "put") == 3_500_000
    assert C.profile_config("paper", "td3") == C.TD3Config.paper()
    assert C.profile_config("quick", "td3").name == "fast"
    smoke = C.profile_config("smoke", "td3")
    assert smoke.demo_episodes <= 3 and smoke.net_arch == (32, 32)
    assert isinstance(C.profile_config("smoke", "asym_ppo"), C.PPOConfig)


def test_unknown_profiles_and_actions_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown profile"):
        C.profile_steps("huge", "reach")
    with pytest.raises(ValueError, match="unknown action"):
        C.profile_steps("quick", "wave")
    with pytest.raises(ValueError, match="unknown algorithm"):
        C.profile_config("quick", "a2c")


def test_smoke_profile_shrinks_every_algorithm_and_caps_td3_phases():
    for algorithm in C.ALGORITHMS:
        cfg = C.profile_config("smoke", algorithm)
        assert cfg.net_arch == (32, 32) and cfg.checkpoint_every == 500
    td3 = C.profile_config("smoke", "td3")
    fast = C.TD3Config.fast()
    assert (td3.learning_starts, td3.batch_size, td3.buffer_size) == (200, 64, 5_000)
    assert td3.bc_updates == min(fast.bc_updates, 200) and td3.dagger_rounds == 0
    assert td3.critic_warmup_updates == 100 and td3.bc_refit_updates == 100
    ppo = C.profile_config("smoke", "ppo")
    assert (ppo.n_steps, ppo.batch_size, ppo.n_epochs) == (256, 64, 2)
    sac = C.profile_config("quick", "sac")
    assert (sac.learning_starts, sac.buffer_size, sac.net_arch) == (1_000, 200_000, (256, 256))
    assert C.profile_config("paper", "sac") == C.SACConfig()


def test_asset_config_trains_the_smoke_configuration_whatever_is_named():
    config, name = C.asset_config("smoke", "td3", "paper")
    assert name == "smoke" and config == C.profile_config("smoke", "td3")
    config, name = C.asset_config("quick", "td3", "paper")
    assert name == "paper" and config == C.TD3Config.paper()


def test_every_profile_has_steps_for_each_primitive():
    for spec in RL_PROFILES.values():
        assert set(spec.steps) == {"reach", "pick", "move", "put"}
        assert spec.evaluation_episodes > 0
