"""Checkpoints of a training run: TD3-phase step checkpoints, and mid-phase checkpoints of the
phases before TD3 proper (demonstrations and behaviour cloning).

A step checkpoint (``save_checkpoint``) is one complete folder ``<run>/checkpoints/step_N/``
(SB3 model, replay buffer where it fits, normaliser, TD3+BC labels, curve, ``TrainState``)
published by renaming it into place and then pointing ``latest.json`` at it; a killed run
resumes from ``latest_checkpoint`` with its step count.

Training a primitive (``training.train_policy``) runs three phases: planner demonstrations
(hundreds of episodes), behaviour cloning of the actor (thousands of updates), then TD3 steps.
The TD3 phase has step checkpoints; the two before it used to have none, so a run killed in
them (or in TD3 before its first checkpoint) restarted from nothing. ``PhaseStore`` keeps one
atomically written file per phase under ``<run>/phases/`` with what the phase has done so far,
saved at a cadence tied to the phase's length (every tenth of it) or to the wall clock
(``every_s``), whichever comes first; a resumed run continues the phase where the file says.

Resuming reproduces an uninterrupted run: demonstration episodes are collected in fixed
chunks with the noise generator's state saved beside them, and behaviour cloning saves the
actor, its Adam state and the minibatch generator, so the remaining updates draw the same
minibatches. A step checkpoint taken during learning also holds ``resume_state.pt``
(``resume_state``): the generators of torch, numpy and Python and of the action spaces, each
env's episode so far (rebuilt on resume by replaying it, ``env_factory.EpisodeRecorder``),
SB3's last observation and the gradient update still due for the checkpointed rollout. An
off-policy run (TD3, DDPG, SAC) killed at any step then resumes to bit-equal weights
(``test_training.py``). PPO's rollout buffer is not saved: a PPO run resumes from the
start of the rollout it was killed in, not bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from h2r_pipeline.robot_imitation.env_factory import normalizer_state
from h2r_pipeline.robot_imitation.rl_configs import AnyConfig
from h2r_pipeline.robot_imitation.training_curve import write_curve
from h2r_pipeline.storage.atomic import (
    TMP_PREFIX,
    atomic_torch_save,
    atomic_write_text,
    remove_stale_temporaries,
)

#: how many checkpoints a phase gets over its length (at most; the clock may add more)
SAVES_PER_PHASE = 10
#: a phase also checkpoints when this many seconds passed since its last save
EVERY_S = 60.0

PHASE_DIR = "phases"


def phase_cadence(length: int, saves: int = SAVES_PER_PHASE) -> int:
    """Units of work (episodes, updates, steps) between two checkpoints of a phase."""
    return max(1, math.ceil(length / saves))


class PhaseStore:
    """The saved progress of each pre-TD3 phase of one training run (``<run>/phases/``)."""

    def __init__(self, run_dir: str | Path, every_s: float = EVERY_S) -> None:
        self.folder = Path(run_dir) / PHASE_DIR
        self.every_s = every_s
        self._last_save = time.monotonic()

    def path(self, phase: str) -> Path:
        return self.folder / f"{phase}.pt"

    def load(self, phase: str) -> dict[str, Any] | None:
        """The last saved state of ``phase`` (a dict with at least ``done``), or None."""
        p = self.path(phase)
        if not p.is_file():
            return None
        return th.load(p, map_location="cpu", weights_only=False)

    def save(self, phase: str, state: dict[str, Any]) -> None:
        atomic_torch_save(state, self.path(phase))
        self.mark_saved()

    def mark_saved(self) -> None:
        """Restart the clock cadence (also called after a TD3-phase step checkpoint)."""
        self._last_save = time.monotonic()

    def clock_due(self) -> bool:
        """True when ``every_s`` seconds passed since the last save (never when it is 0)."""
        return self.every_s > 0 and time.monotonic() - self._last_save >= self.every_s

    def clear(self) -> None:
        """Drop every phase file (the run finished; its policy and step checkpoints remain)."""
        shutil.rmtree(self.folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# step checkpoints of the TD3 phase (and of the baselines)
# ---------------------------------------------------------------------------------------------
@dataclass
class TrainState:
    """What a resumed run needs besides the SB3 model: counts, clock and curve."""

    steps: int = 0
    episodes: int = 0
    seconds: float = 0.0
    #: CPU seconds of this process (the machine is shared: wall-clock alone misleads)
    cpu_seconds: float = 0.0
    demo_transitions: int = 0
    bc_done: bool = False
    #: TD3/DDPG: actor updates stay off until this many gradient updates (critic warm-up)
    actor_frozen_until: int = 0


def _checkpoint_root(out_dir: Path) -> Path:
    """``<run>/checkpoints``."""
    return out_dir / "checkpoints"


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The folder of the newest complete checkpoint under ``out_dir``, or None."""
    pointer = _checkpoint_root(Path(out_dir)) / "latest.json"
    if not pointer.exists():
        return None
    name = json.loads(pointer.read_text())["checkpoint"]
    path = _checkpoint_root(Path(out_dir)) / name
    return path if (path / "state.json").exists() else None


RESUME_STATE = "resume_state.pt"


def resume_state(model: BaseAlgorithm, venv: VecEnv, extra: dict[str, Any]) -> dict[str, Any]:
    """Everything besides the model, buffer and normaliser that the rest of a run draws on:
    the RNG states of torch, numpy and Python (SB3 samples minibatches with numpy's global
    generator, TD3's target noise and SAC's actions with torch's), the action spaces' own
    generators (random warm-up actions), each env's episode so far
    (``env_factory.EpisodeRecorder``), SB3's last observation, and ``extra`` (the run's
    per-episode sums, whether the rollout's gradient update is still to come)."""
    import random

    spaces = {"model": model.action_space.np_random.bit_generator.state,
              "venv": venv.action_space.np_random.bit_generator.state}
    return {"torch": th.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate(), "action_space": spaces,
            "episodes": venv.env_method("episode_record") if venv.has_attr("episode_record")
            else None,
            "last_obs": getattr(model, "_last_obs", None),
            "last_episode_starts": getattr(model, "_last_episode_starts", None), **extra}


def restore_resume_state(saved: dict[str, Any], model: BaseAlgorithm, venv: VecEnv,
                         normalizer: dict[str, Any] | None) -> None:
    """Rebuild each env's episode, then put back the normaliser (the replay must not count
    its observations twice), SB3's last observation and every generator, last."""
    import random

    from h2r_pipeline.robot_imitation.env_factory import set_normalizer

    if saved.get("episodes") is not None:
        for i, record in enumerate(saved["episodes"]):
            venv.env_method("replay_episode", record, indices=[i])
    set_normalizer(venv, normalizer)
    model._last_obs = saved["last_obs"]  # type: ignore[attr-defined]
    model._last_episode_starts = saved["last_episode_starts"]  # type: ignore[attr-defined]
    th.set_rng_state(saved["torch"])
    np.random.set_state(saved["numpy"])
    random.setstate(saved["python"])
    model.action_space.np_random.bit_generator.state = saved["action_space"]["model"]
    venv.action_space.np_random.bit_generator.state = saved["action_space"]["venv"]


def save_checkpoint(out_dir: Path, model: BaseAlgorithm, venv: VecEnv, state: TrainState,
                    curve: list[dict[str, Any]], config: AnyConfig, keep: int = 2,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write a complete checkpoint folder atomically, then point ``latest.json`` at it.

    With ``extra`` (a checkpoint taken during learning) it also holds ``resume_state``, so
    that a resumed run continues bit for bit as the uninterrupted one would have."""
    root = _checkpoint_root(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(root, recursive=False)  # a killed writer's half-written folder
    name = f"step_{state.steps:010d}"
    # the folder is written under a hidden temporary name and renamed into place whole
    # (storage/atomic.py publishes files; a folder of several writers' files needs a rename)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f"{TMP_PREFIX}{name}-"))
    try:
        model.save(tmp / "model.zip")
        if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
            mb = model.replay_buffer.observations.nbytes * 2 / 2 ** 20
            if mb <= config.replay_buffer_checkpoint_mb:
                model.save_replay_buffer(tmp / "replay_buffer.pkl")
        (tmp / "normalizer.json").write_text(json.dumps(normalizer_state(venv)))
        if getattr(model, "bc_obs", None) is not None:
            np.savez_compressed(tmp / "bc_data.npz", obs=model.bc_obs.cpu().numpy(),
                                actions=model.bc_actions.cpu().numpy())
        write_curve(tmp / "curve.csv", curve)
        if extra is not None:
            th.save(resume_state(model, venv, extra), tmp / RESUME_STATE)
        (tmp / "state.json").write_text(json.dumps(asdict(state)))
        final = root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(root / "latest.json", json.dumps({"checkpoint": name, "steps": state.steps}))
    old = sorted(d for d in root.glob("step_*") if d.is_dir() and d.name != name)
    for d in old[:max(0, len(old) - (keep - 1))]:
        shutil.rmtree(d, ignore_errors=True)
    return final


# ---------------------------------------------------------------------------------------------
# demonstrations
# ---------------------------------------------------------------------------------------------
Collect = Callable[[int, int, np.random.Generator], list[dict[str, np.ndarray]]]


def resumable_demonstrations(store: PhaseStore, n_episodes: int, noise_seed: int,
                             collect: Collect) -> list[dict[str, np.ndarray]]:
    """All ``n_episodes`` demonstration episodes, collected in chunks and saved after each.

    ``collect(first, n, rng)`` returns the demonstrations of episodes ``first .. first+n-1``
    (a list of dicts of arrays) drawing its noise from ``rng``; the chunks and ``rng``'s state
    are saved, so a resumed run collects only the chunks it lacks and draws the same noise.
    """
    saved = store.load("demonstrations")
    rng = np.random.default_rng(noise_seed)
    demos: list[dict[str, np.ndarray]] = []
    done = 0
    if saved is not None and (saved["total"], saved.get("noise_seed")) == (n_episodes, noise_seed):
        demos, done = list(saved["demos"]), int(saved["done"])
        rng.bit_generator.state = saved["rng"]
    chunk = phase_cadence(n_episodes)
    while done < n_episodes:
        n = min(chunk, n_episodes - done)
        demos.extend(collect(done, n, rng))
        done += n
        store.save("demonstrations", {"done": done, "total": n_episodes, "noise_seed": noise_seed,
                                      "demos": demos, "rng": rng.bit_generator.state})
    return demos


# ---------------------------------------------------------------------------------------------
# behaviour cloning
# ---------------------------------------------------------------------------------------------
class BCProgress:
    """Saves and restores a behaviour-cloning loop (``demonstrations.behaviour_clone``) mid-way."""

    PHASE = "behaviour_cloning"

    def __init__(self, store: PhaseStore, updates: int) -> None:
        self.store = store
        self.updates = updates
        self.every = phase_cadence(updates)

    def restore(self, actor: th.nn.Module, opt: th.optim.Optimizer, gen: th.Generator) -> int:
        """Load the saved actor, optimiser and generator; return the updates already done."""
        saved = self.store.load(self.PHASE)
        if saved is None or saved["updates"] != self.updates:
            return 0
        actor.load_state_dict(saved["actor"])
        opt.load_state_dict(saved["optimizer"])
        gen.set_state(saved["generator"])
        return int(saved["done"])

    def after_update(self, done: int, actor: th.nn.Module, opt: th.optim.Optimizer,
                     gen: th.Generator) -> None:
        """Save after update ``done`` when the phase's cadence or the clock says so."""
        if done % self.every and done != self.updates and not self.store.clock_due():
            return
        self.store.save(self.PHASE, {
            "done": done, "updates": self.updates, "actor": actor.state_dict(),
            "optimizer": opt.state_dict(), "generator": gen.get_state()})
