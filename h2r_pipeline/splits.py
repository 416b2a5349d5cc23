"""One registry of the data splits and seed ranges every model is trained and evaluated on.

Nothing measured may come from data that trained the model measured. Two kinds of data exist:

* **Video batches**, rendered by ``h2r synth`` / ``h2r demo`` from a generator seed. A video is a
  function of (generator seed, index, object set), so two batches with one seed share scenes
  even under other names: every registered batch has its own seed. Within a batch the
  ``split`` column says what is for training (``train``) and what is held out (``test``,
  ``novel``).
* **RL scene seeds**: every env reset takes an integer seed; a seed is a scene. Each use
  (training envs, planner demonstrations, DAgger, best-seed selection, evaluation, command
  execution) owns a half-open range of them.

The ranges and batch seeds are asserted disjoint when this module is imported. Manifests
record what trained each model (``trained_on``) and the evaluation assets' blocking checks
(``overlaps``) refuse an evaluation that touches any of it, naming the overlap.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class SeedRange:
    """Half-open range [start, stop) of env reset seeds reserved for one use."""

    name: str
    start: int
    stop: int
    purpose: str

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and self.start <= seed < self.stop

    def check(self, first: int, count: int) -> tuple[int, int]:
        """(first, first + count) after checking it lies inside this range."""
        if count < 0 or first < self.start or first + count > self.stop:
            raise ValueError(f"seeds {first}..{first + count - 1} leave the {self.name} range "
                             f"[{self.start}, {self.stop}) ({self.purpose})")
        return first, first + count


#: training run seeds (``train_policy(seed=...)``) are below this; each use offsets from them
MAX_TRAIN_SEED = 1_000
RL_TRAINING_ENVS = SeedRange("training_envs", 0, 2_000,
                             "env k of a training run resets first with seed + k")
RL_DEMONSTRATIONS = SeedRange("demonstrations", 10_000, 20_000,
                              "planner demonstrations: seed + 10_000 + episode")
RL_DAGGER = SeedRange("dagger", 20_000, 50_000,
                      "DAgger round k: seed + 20_000 + k * dagger_episodes + episode")
RL_SEED_SELECTION = SeedRange("seed_selection", 50_000, 60_000,
                              "scaleout/rl_job.py rolls out each trained seed here to pick one")
RL_EVALUATION = SeedRange("evaluation", 100_000, 110_000,
                          "policy_evaluation (Table 7) and the committed policies' manifests")
ROBOT_EXECUTION = SeedRange("execution", 200_000, 300_000,
                            "command_execution: scene i of a batch's commands")
RL_RANGES: tuple[SeedRange, ...] = (RL_TRAINING_ENVS, RL_DEMONSTRATIONS, RL_DAGGER,
                                    RL_SEED_SELECTION, RL_EVALUATION, ROBOT_EXECUTION)
#: the ranges that train a policy (what ``trained_on`` of a policy lists)
TRAINING_RANGE_NAMES = ("training_envs", "demonstrations", "dagger")


@dataclass(frozen=True)
class VideoBatch:
    """A registered synthetic batch: its generator seed and what each split is for."""

    name: str
    seed: int
    object_set: str
    purpose: str


#: Batches the committed models and ``make demo`` use. ``sample`` names the demo's batches
#: (``h2r demo --batch`` may pick another prefix; the seeds stay these).
VIDEO_BATCHES: tuple[VideoBatch, ...] = (
    VideoBatch("std400", 7, "standard", "TSM training (train split), test set 1 (test split)"),
    VideoBatch("std1200", 21, "standard", "TSM training (train split), test set 1 (test split)"),
    VideoBatch("sample_train", 9, "standard", "demo: trains the object namer and Video2Command"),
    VideoBatch("sample", 31, "standard", "demo: held out, every video in the test split"),
    VideoBatch("sample_novel", 33, "novel", "demo: held out, novel objects (test set 2)"),
    VideoBatch("namer_crops", 11, "standard",
               "trains the pretrained namer's catalogue head (data/models/pretrained_namer_quick), "
               "640x480"),
    VideoBatch("namer_crops_160", 13, "standard",
               "trains the pretrained namer's catalogue head too, 160x120 (small crops)"),
    VideoBatch("namer_crops_320", 15, "standard",
               "trains the pretrained namer's catalogue head too, 320x240"),
)


def video_batch(name: str) -> VideoBatch:
    for b in VIDEO_BATCHES:
        if b.name == name:
            return b
    raise KeyError(f"no registered video batch {name!r}; registered: "
                   f"{', '.join(b.name for b in VIDEO_BATCHES)}")


def assert_disjoint() -> None:
    """Every RL range is disjoint from the others and every batch has its own seed."""
    ranges = sorted(RL_RANGES, key=lambda r: r.start)
    for a, b in zip(ranges, ranges[1:], strict=False):
        if a.stop > b.start:
            raise AssertionError(f"seed ranges {a.name} [{a.start}, {a.stop}) and {b.name} "
                                 f"[{b.start}, {b.stop}) overlap")
    seeds: dict[tuple[int, str], str] = {}
    for b in VIDEO_BATCHES:
        key = (b.seed, b.object_set)
        if key in seeds:
            raise AssertionError(f"video batches {seeds[key]} and {b.name} share generator "
                                 f"seed {b.seed}: they would render the same scenes")
        seeds[key] = b.name


assert_disjoint()


# -------------------------------------------------------------------------------------------
# what trained an RL policy
# -------------------------------------------------------------------------------------------
def policy_trained_on(config: Mapping[str, Any], seed: int) -> dict[str, list[int]]:
    """The seed ranges ``train_policy(seed=seed)`` with ``config`` reset its envs with:
    ``{range name: [first, stop)}`` (see ``training.py``'s demonstration and DAgger seeds)."""
    if not 0 <= seed < MAX_TRAIN_SEED:
        raise ValueError(f"training seed {seed} outside [0, {MAX_TRAIN_SEED})")
    n_envs = int(config.get("n_envs", 1))
    out = {"training_envs": list(RL_TRAINING_ENVS.check(seed, n_envs))}
    n_demo = int(config.get("demo_episodes", 0) or 0)
    if n_demo:
        demo_seed = config.get("demo_seed")
        first = RL_DEMONSTRATIONS.start + (seed if demo_seed is None else int(demo_seed))
        out["demonstrations"] = list(RL_DEMONSTRATIONS.check(first, n_demo))
    rounds, per = int(config.get("dagger_rounds", 0) or 0), int(config.get("dagger_episodes", 0))
    if rounds and per:
        out["dagger"] = list(RL_DAGGER.check(RL_DAGGER.start + seed, rounds * per))
    return out


def seed_overlaps(evaluated: tuple[int, int], trained_on: Mapping[str, Iterable[int]]
                  ) -> list[str]:
    """Named overlaps between evaluated seeds [a, b) and a model's training ranges."""
    a, b = evaluated
    out = []
    for name, (lo, hi) in ((k, tuple(v)) for k, v in trained_on.items()):
        first, last = max(a, lo), min(b, hi)
        if first < last:
            out.append(f"evaluation seeds {first}..{last - 1} were {name} seeds of training "
                       f"([{lo}, {hi}))")
    return out


# -------------------------------------------------------------------------------------------
# what trained a video model
# -------------------------------------------------------------------------------------------
#: ``trained_on`` of a video model: ``{"batches": {name: {"seed": int | None, "splits": [..]}}}``
TRAINED_ON_FILE = "trained_on.json"


def video_trained_on(batches: Mapping[str, Iterable[int]], splits: Iterable[str] = ("train",)
                     ) -> dict[str, Any]:
    """The ``trained_on`` record of a model trained on ``splits`` of these batches, each with
    the generator seeds its videos carry (``annotations.csv``'s ``seed``; empty for real)."""
    return {"batches": {name: {"seeds": sorted({int(s) for s in seeds}),
                               "splits": sorted(set(splits))}
                        for name, seeds in batches.items()}}


def read_trained_on(checkpoint: str | Path) -> dict[str, Any]:
    """What trained a video model checkpoint: ``trained_on`` of the ``manifest.json`` beside a
    committed one, or the ``trained_on.json`` a pipeline run wrote beside its checkpoint."""
    d = Path(checkpoint).parent
    for name in ("manifest.json", TRAINED_ON_FILE):
        f = d / name
        if f.is_file():
            doc = json.loads(f.read_text())
            rec = doc.get("trained_on") if name == "manifest.json" else doc
            if rec is not None:
                _check_trained_on(rec, f)
                return rec
    raise ValueError(f"{d}: no trained_on record (manifest.json 'trained_on' or "
                     f"{TRAINED_ON_FILE}); cannot tell whether an evaluation is held out")


def _check_trained_on(rec: Any, where: Path) -> None:
    ok = isinstance(rec, dict) and isinstance(rec.get("batches"), dict) and all(
        isinstance(v, dict) and isinstance(v.get("seeds"), list) and isinstance(v.get("splits"), list)
        for v in rec["batches"].values())
    if not ok:
        raise ValueError(f"{where}: trained_on must be {{'batches': {{name: {{'seeds': [...], "
                         f"'splits': [...]}}}}}}, got {rec!r}")


def video_overlap_reason(batch: str, split: str, seed: Any, trained_on: Mapping[str, Any],
                         model: str = "model") -> str | None:
    """Why one evaluated video ``(batch, split, generator seed)`` is not held out from what
    trained ``model`` (a split of a batch it trained on, or a generator seed of another batch
    it trained on: the same scenes rendered again), or None when it is held out."""
    batches: Mapping[str, Any] = trained_on["batches"]
    if batch in batches and split in batches[batch]["splits"]:
        return f"{model} trained on split {split!r} of batch {batch!r}, which is evaluated"
    if _is_int(seed):
        for name, v in batches.items():
            if name != batch and int(float(seed)) in v["seeds"]:
                return (f"batch {batch!r} is rendered with generator seed {int(float(seed))}, "
                        f"like {name!r} that trained {model} (the same scenes)")
    return None


def video_overlaps(evaluated: Iterable[tuple[str, str, Any]], trained_on: Mapping[str, Any],
                   model: str = "model") -> list[str]:
    """Named overlaps (with their video counts) between evaluated videos
    ``(batch, split, generator seed)`` and what trained ``model``."""
    found: dict[str, int] = {}
    for batch, split, seed in evaluated:
        msg = video_overlap_reason(batch, split, seed, trained_on, model)
        if msg:
            found[msg] = found.get(msg, 0) + 1
    return [f"{m} ({n} videos)" for m, n in found.items()]


def videos_trained_on(videos: Any, batches: Iterable[str] | None = None,
                      splits: Iterable[str] = ("train",)) -> dict[str, Any]:
    """``trained_on`` of a model trained on ``splits`` of ``batches`` (all when None) of a
    ``raw_videos`` table (``partition``, ``split`` and, for synthetic batches, ``seed``)."""
    chosen = videos if batches is None else videos[videos["partition"].isin(list(batches))]
    chosen = chosen[chosen["split"].isin(list(splits))]
    per: dict[str, list[int]] = {}
    for batch, group in chosen.groupby("partition"):
        seeds = group["seed"] if "seed" in group else []
        per[str(batch)] = [int(float(x)) for x in seeds if _is_int(x)]
    return video_trained_on(per, splits)


def _is_int(x: Any) -> bool:
    try:
        return x is not None and float(x) == int(float(x))
    except (TypeError, ValueError):
        return False
