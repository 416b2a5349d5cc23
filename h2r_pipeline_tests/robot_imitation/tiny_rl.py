"""A tiny RL configuration and env for the training tests (fast on a shared CPU)."""

from __future__ import annotations

from dataclasses import replace

from h2r_pipeline.robot_imitation.rl_configs import default_config
from h2r_pipeline.settings import N_OBJECTS

SMALL_ENV = {"n_objects": N_OBJECTS, "max_steps": 40}


def tiny_config(algorithm: str, **overrides):
    cfg = default_config(algorithm)
    # checkpoints at fixed steps only (no wall-clock cadence): the tests name the steps
    kw: dict = {"net_arch": (16, 16), "checkpoint_every": 100, "log_every": 50,
                "checkpoint_seconds": 0.0}
    if algorithm in ("td3", "ddpg", "sac"):
        kw.update(learning_starts=50, buffer_size=2_000, batch_size=16)
    else:
        kw.update(n_steps=64, batch_size=32, n_epochs=1)
    kw.update(overrides)
    return replace(cfg, **kw)
