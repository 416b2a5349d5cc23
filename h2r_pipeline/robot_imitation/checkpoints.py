"""Mid-phase checkpoints of the phases before TD3 proper: demonstrations and behaviour cloning.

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
minibatches.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from h2r_pipeline.storage.atomic import atomic_torch_save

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
    """Saves and restores a behaviour-cloning loop (``training.behaviour_clone``) mid-way."""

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
