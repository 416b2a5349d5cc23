"""TSM training of the Action Understanding Module (Sec. 3.4.2), with resume after a kill.

Training follows the TSM recipe of :class:`.tsm_config.TrainConfig` (SGD or AdamW, per-step
warm-up and step or cosine schedule, gradient clip, coarse-to-fine epochs); it writes a
checkpoint per epoch and resumes from it after a kill, with optimiser, schedule and random
state restored. :func:`train_tsm_model` and :func:`committed_tsm` give the model the
``tsm_model`` asset records. ``python -m h2r_pipeline.video_understanding.actions.tsm_training --help``
trains and evaluates on synthetic batch folders without Dagster.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from h2r_pipeline.storage.artifacts import cache_key
from h2r_pipeline.storage.atomic import atomic_torch_save, atomic_write_bytes, sha256_file
from h2r_pipeline.video_understanding.actions.clip_dataset import ClipDataset, FrameCache
from h2r_pipeline.video_understanding.actions.clip_records import (
    ClipRecord,
    holdout_split,
    records_from_batch,
)
from h2r_pipeline.video_understanding.actions.tsm import TSM, set_segments
from h2r_pipeline.video_understanding.actions.tsm_config import (
    TrainConfig,
    autocast,
    build_model,
    default_device,
)
from h2r_pipeline.video_understanding.actions.tsm_inference import (
    export_compact,
    load_tsm,
    predict,
    topk_accuracy,
)


@dataclass
class TrainResult:
    """What a training call produced: checkpoints, per-epoch history and totals."""

    best_checkpoint: Path
    last_checkpoint: Path
    history: list[dict[str, float]]
    best_val_top1: float
    epochs_completed: int
    #: optimiser steps over the whole run (all calls)
    steps: int
    #: training seconds of this call only
    seconds: float
    #: epochs already done when this call started (0 = fresh run)
    resumed_from_epoch: int


def _lr_lambda(config: TrainConfig, steps_per_epoch: int) -> Callable[[int], float]:
    """The per-step learning-rate factor: linear warm-up, then the step or cosine schedule."""
    total = config.epochs * steps_per_epoch
    warm = config.warmup_epochs * steps_per_epoch

    def factor(step: int) -> float:
        if warm > 0 and step < warm:
            return (step + 1) / warm
        if config.schedule == "cosine":
            return 0.5 * (1.0 + math.cos(math.pi * min(1.0, step / max(1, total))))
        epoch = step / steps_per_epoch
        return config.lr_gamma ** sum(epoch >= s for s in config.lr_steps)

    return factor


def _param_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on conv and linear weights only (not on BN parameters or biases), as TSM."""
    decay, no_decay = [], []
    for p in model.parameters():
        if p.requires_grad:
            (decay if p.ndim > 1 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0}]


def make_optimiser(model: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """SGD with momentum (reference recipe) or AdamW, at the batch-scaled ``config.lr``."""
    groups = _param_groups(model, config.weight_decay)
    if config.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=config.lr)
    return torch.optim.SGD(groups, lr=config.lr, momentum=config.momentum)


def _check_resumable(ckpt: dict, config: TrainConfig, path: Path) -> None:
    old = ckpt.get("config", {})
    for key in ("backbone", "n_segments", "shift", "fold_div", "shift_every_other_in_layer3"):
        if old.get(key) != getattr(config, key):
            raise ValueError(f"{path}: cannot resume, checkpoint has {key}={old.get(key)!r} but the "
                             f"config asks for {getattr(config, key)!r}; use another out_dir")
    if list(ckpt.get("class_names", [])) != list(config.class_names):
        raise ValueError(f"{path}: cannot resume, checkpoint classes differ from the config's")


def _check_records(records: Sequence[ClipRecord], n_classes: int, what: str) -> None:
    bad = [r.video_id for r in records if r.label is None or not 0 <= r.label < n_classes]
    if bad:
        raise ValueError(f"{what} records need labels in [0, {n_classes}): {bad[:5]}")


def _frame_cache(config: TrainConfig) -> FrameCache | None:
    """A frame cache of the config's size, or None when off or when workers read the clips."""
    if config.frame_cache_mb <= 0 or config.num_workers > 0:
        return None
    return FrameCache(config.frame_cache_mb * 2**20)


# --------------------------------------------------------------------------------------------
# one training call, step by step


@dataclass
class _Run:
    """The objects one training call works with, and the run's progress (saved per epoch)."""

    config: TrainConfig
    device: torch.device
    model: TSM
    dataset: ClipDataset
    optimiser: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    steps_per_epoch: int
    val_cache: FrameCache | None
    #: epochs completed, optimiser steps, per-epoch history and best validation top-1
    epoch: int = 0
    steps: int = 0
    history: list[dict] = field(default_factory=list)
    best: float = -1.0

    @property
    def memory_format(self) -> torch.memory_format:
        return torch.channels_last if self.config.channels_last else torch.contiguous_format


def _start_run(train_records: Sequence[ClipRecord], config: TrainConfig) -> _Run:
    """Seed torch, then build the network, the training dataset, optimiser and schedule."""
    device = default_device()
    if config.num_threads and device.type == "cpu":
        torch.set_num_threads(config.num_threads)
    torch.manual_seed(config.seed)
    memory_format = torch.channels_last if config.channels_last else torch.contiguous_format
    model = build_model(config).to(device).to(memory_format=memory_format)
    dataset = ClipDataset(train_records, config.n_segments, config.size, train=True,
                          seed=config.seed, min_crop_area=config.min_crop_area,
                          max_aspect_jitter=config.max_aspect_jitter,
                          colour_jitter=config.colour_jitter, modality=config.modality,
                          roi=config.roi, cache=_frame_cache(config))
    val_cache = _frame_cache(config)
    steps_per_epoch = math.ceil(len(dataset) / config.batch_size)
    optimiser = make_optimiser(model, config)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, _lr_lambda(config, steps_per_epoch))
    return _Run(config, device, model, dataset, optimiser, scheduler, steps_per_epoch, val_cache)


def _resume(run: _Run, last_path: Path) -> None:
    """Restore weights, optimiser, schedule, random state and progress from ``last.pt``.

    The learning rate follows this call's config (a resumed call may change the batch lr).
    """
    config = run.config
    ckpt = torch.load(last_path, map_location=run.device, weights_only=True)
    _check_resumable(ckpt, config, last_path)
    run.model.load_state_dict(ckpt["model"])
    run.optimiser.load_state_dict(ckpt["optimizer"])
    run.scheduler.load_state_dict(ckpt["scheduler"])
    torch.set_rng_state(ckpt["rng"]["torch"])
    if run.device.type == "cuda" and ckpt["rng"].get("cuda") is not None:
        torch.cuda.set_rng_state_all(ckpt["rng"]["cuda"])
    run.epoch, run.steps = int(ckpt["epoch"]), int(ckpt["steps"])
    run.history, run.best = list(ckpt["history"]), float(ckpt["best_val_top1"])
    groups = run.optimiser.param_groups
    for group in groups:
        group["initial_lr"] = config.lr
    run.scheduler.base_lrs = [config.lr] * len(groups)
    run.scheduler.lr_lambdas = [_lr_lambda(config, run.steps_per_epoch)] * len(groups)


def _train_epoch(run: _Run, epoch: int) -> tuple[float, float]:
    """One pass over the shuffled training clips at the epoch's shape; (mean loss, accuracy)."""
    config, model, device = run.config, run.model, run.device
    model.train()
    run.dataset.set_epoch(epoch)
    run.dataset.n_segments, run.dataset.size = config.epoch_shape(epoch)
    set_segments(model, run.dataset.n_segments)
    generator = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
    loader = DataLoader(run.dataset, batch_size=config.batch_size, shuffle=True,
                        generator=generator, num_workers=config.num_workers,
                        pin_memory=device.type == "cuda", drop_last=False)
    loss_sum, correct, seen = 0.0, 0, 0
    for clips, labels in loader:
        # forward: (N, T, 3, H, W) -> (N*T, ...) frames, consensus logits (N, classes)
        x = clips.to(device, non_blocking=True).flatten(0, 1)
        x = x.contiguous(memory_format=run.memory_format)
        labels = labels.to(device)
        with autocast(config, device):
            logits = model(x).float()
        loss = nn.functional.cross_entropy(logits, labels)
        # optimise: clipped SGD step, per-step schedule
        run.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.clip_grad)
        run.optimiser.step()
        run.scheduler.step()
        run.steps += 1
        loss_sum += float(loss.detach()) * len(labels)
        correct += int((logits.argmax(1) == labels).sum())
        seen += len(labels)
    set_segments(model, config.n_segments)  # validate and save at the full shape
    return loss_sum / seen, correct / seen


def _validate(run: _Run, val_records: Sequence[ClipRecord]) -> float:
    """Top-1 on the validation clips, one centre view each (NaN without validation clips)."""
    if not val_records:
        return float("nan")
    config = run.config
    probs = predict(run.model, val_records, replace(config, test_clips=1, three_crop=False),
                    batch_size=config.batch_size, cache=run.val_cache)
    return topk_accuracy(probs, [r.label for r in val_records], ks=(1,))["top1"]


def _checkpoint(run: _Run) -> dict[str, Any]:
    """Everything a resume needs, as ``last.pt`` and ``best.pt`` hold it."""
    cuda = run.device.type == "cuda"
    return {
        "model": run.model.state_dict(),
        "optimizer": run.optimiser.state_dict(),
        "scheduler": run.scheduler.state_dict(),
        "epoch": run.epoch,
        "steps": run.steps,
        "rng": {"torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if cuda else None},
        "config": run.config.to_dict(),
        "class_names": list(run.config.class_names),
        "history": run.history,
        "best_val_top1": run.best,
    }


def train_tsm(
    train_records: Sequence[ClipRecord],
    val_records: Sequence[ClipRecord],
    config: TrainConfig,
    out_dir: str | Path,
    progress: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Train a TSM with the reference recipe, one checkpoint per epoch; resume if one exists.

    Writes ``out_dir/last.pt`` after every epoch and ``out_dir/best.pt`` whenever validation
    top-1 improves (every epoch when there are no validation records), both atomically. A call
    that finds ``last.pt`` continues from its epoch with the optimiser, schedule and random state
    restored, so a killed run loses at most one epoch. ``progress`` receives per epoch a dict with
    ``epoch, train_loss, train_acc, val_top1, seconds, lr``.
    """
    n_classes = len(config.class_names)
    if not train_records:
        raise ValueError("train_tsm needs training records")
    _check_records(train_records, n_classes, "training")
    _check_records(val_records, n_classes, "validation")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"
    run = _start_run(train_records, config)
    if last_path.exists():
        _resume(run, last_path)
    start_epoch, call_start = run.epoch, time.perf_counter()
    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        train_loss, train_acc = _train_epoch(run, epoch)
        val_top1 = _validate(run, val_records)
        run.epoch = epoch + 1
        entry = {"epoch": run.epoch, "train_loss": train_loss, "train_acc": train_acc,
                 "val_top1": val_top1, "seconds": time.perf_counter() - t0,
                 "lr": run.optimiser.param_groups[0]["lr"],
                 "shape": list(config.epoch_shape(epoch))}
        run.history.append(entry)
        improved = not val_records or val_top1 > run.best
        if improved and val_records:
            run.best = val_top1
        ckpt = _checkpoint(run)
        atomic_torch_save(ckpt, last_path)
        if improved:
            atomic_torch_save(ckpt, best_path)
        if progress is not None:
            progress(dict(entry))
    if not best_path.exists() and last_path.exists():  # resumed a finished run made elsewhere
        atomic_torch_save(torch.load(last_path, map_location="cpu", weights_only=True), best_path)
    return TrainResult(best_path, last_path, run.history, run.best, len(run.history), run.steps,
                       time.perf_counter() - call_start, start_epoch)


# --------------------------------------------------------------------------------------------
# the model the tsm_model asset records: a committed checkpoint or one trained on the batches


class NoTrainingClips(ValueError):
    """No labelled clip with split ``train`` to train the TSM on."""


@dataclass
class TSMFit:
    """A TSM action classifier ready for ``action_labels``: its checkpoint, whether it was
    committed or trained here, its config and how it was trained."""

    checkpoint: Path
    #: ``committed`` (a model under data/models reused) or ``trained`` (by this call)
    source: str
    config: TrainConfig
    history: list[dict]
    steps: int
    train_seconds: float
    train_clips: int
    val_clips: int

    @property
    def val_top1(self) -> float:
        """Best validation top-1 over the epochs (NaN without a history)."""
        return max((h.get("val_top1", 0.0) for h in self.history), default=float("nan"))

    def card(self, profile: str) -> dict[str, Any]:
        """The model-card row: checkpoint and its sha256, network, training totals."""
        cfg = self.config
        return {"model": "tsm", "source": self.source, "checkpoint": str(self.checkpoint),
                "checkpoint_sha256": sha256_file(self.checkpoint), "backbone": cfg.backbone,
                "n_segments": cfg.n_segments, "size": cfg.size, "epochs": len(self.history),
                "steps": self.steps, "val_top1": self.val_top1, "train_clips": self.train_clips,
                "val_clips": self.val_clips, "train_seconds": self.train_seconds,
                "profile": profile}


def committed_tsm(path: str | Path) -> TSMFit:
    """The committed model at ``path`` (loaded once to check that its weights fit)."""
    _, meta = load_tsm(path, device="cpu")
    return TSMFit(Path(path), "committed", meta["config"], meta.get("history", []),
                  int(meta.get("steps", 0)), float(meta.get("train_seconds", 0.0)),
                  int(meta.get("train_clips", 0)), int(meta.get("val_clips", 0)))


def train_tsm_model(records: Sequence[ClipRecord], config: TrainConfig, val_fraction: float,
                    runs_dir: str | Path, code_version: str,
                    progress: Callable[[dict], None] | None = None) -> TSMFit:
    """Train on the labelled ``train`` clips, ``val_fraction`` of them held out to validate.

    The run folder ``runs_dir/run-<key>`` is keyed on the training clips, the config and the
    code version, so a killed run resumes and a finished one is reused.
    """
    labelled = [r for r in records if r.split == "train" and r.label is not None]
    train, val = holdout_split(labelled, val_fraction)
    if not train:
        raise NoTrainingClips("no clips with split 'train' in the selected batches")
    key = cache_key(clips=sorted(r.video_id for r in train), config=config.to_dict(),
                    code=code_version)
    result = train_tsm(train, val, config, Path(runs_dir) / f"run-{key}", progress=progress)
    return TSMFit(result.best_checkpoint, "trained", config, result.history, result.steps,
                  result.seconds, len(train), len(val))


def epoch_summary(entry: dict, epochs: int) -> str:
    """One log line of a training epoch's progress entry."""
    return (f"epoch {entry['epoch']}/{epochs}: loss {entry['train_loss']:.3f} "
            f"train acc {entry['train_acc']:.3f} val top-1 "
            f"{entry.get('val_top1', float('nan')):.3f} ({entry['seconds']:.0f} s)")


# --------------------------------------------------------------------------------------------
# command line: train and evaluate on synthetic batch folders, without the Dagster pipeline

CLI_MODULE = "h2r_pipeline.video_understanding.actions.tsm_training"


def _parse_args(argv: Sequence[str] | None):
    import argparse

    ap = argparse.ArgumentParser(prog=f"python -m {CLI_MODULE}",
                                 description="Train a TSM on a synthetic batch, report Table 3.")
    ap.add_argument("--batch", required=True, nargs="+",
                    help="synthetic batch folders (train + test split); with several, the "
                         "model trains on all their train splits, each test split is measured")
    ap.add_argument("--novel", help="optional novel-object batch folder (test set 2)")
    ap.add_argument("--frames", required=True, help="folder for extracted 8 fps frames")
    ap.add_argument("--out", required=True, help="run folder (checkpoints; resumes if present)")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="config overrides, e.g. epochs=10 base_lr=0.1")
    ap.add_argument("--export", help="write the compact fp16 model here (with manifest.json)")
    ap.add_argument("--val-fraction", type=float, default=0.1,
                    help="share of the train split held out to validate each epoch")
    return ap.parse_args(argv)


def _parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` pairs; numbers, lists, objects and booleans are read as JSON."""
    overrides = {}
    for item in items:
        key, value = item.split("=", 1)
        overrides[key] = json.loads(value) if value[:1] in "0123456789-[{tf" else value
    return overrides


def _evaluate(model: TSM, sets: dict[str, list[ClipRecord]], config: TrainConfig
              ) -> dict[str, dict[str, float]]:
    """Top-1 / top-5 of each named test set, printed as Table 3 rows."""
    table = {}
    for name, recs in sets.items():
        probs = predict(model, recs, config, batch_size=config.batch_size)
        table[name] = topk_accuracy(probs, [r.label for r in recs])
        print(f"{config.backbone} | {name} | top1 {table[name]['top1']:.4f} | "
              f"top5 {table[name]['top5']:.4f} | {len(recs)} clips", flush=True)
    return table


def _export(args, info: dict[str, Any], overrides: dict[str, Any], config: TrainConfig,
            result: TrainResult) -> Path:
    """The compact fp16 model of the best validation epoch at ``args.export``, with a
    ``manifest.json`` beside it."""
    out = export_compact(result.best_checkpoint, args.export, info)
    manifest = {
        **info, "profile": args.profile, "overrides": overrides, "seed": config.seed,
        "epochs": result.epochs_completed, "steps": result.steps,
        "history": result.history, "torch": torch.__version__, "cpu_count": os.cpu_count(),
        "datasets": {**{Path(path).name: _batch_description(path) for path in args.batch},
                     **({"novel": _batch_description(args.novel)} if args.novel else {})},
        "asset": "tsm_model", "file": out.name, "file_bytes": out.stat().st_size,
        "sha256": sha256_file(out), "trained_on": _trained_on(args.batch),
    }
    atomic_write_bytes(out.parent / "manifest.json",
                       json.dumps(manifest, indent=2, sort_keys=True).encode())
    return out


def _trained_on(batch_dirs: Sequence[str | Path]) -> dict[str, Any]:
    """The held-out check's ``trained_on`` record: the train splits of these batches, with
    the generator seeds of their train videos (``annotations.csv``'s ``seed``)."""
    import pandas as pd

    from h2r_pipeline.splits import video_trained_on

    seeds = {}
    for b in batch_dirs:
        ann = pd.read_csv(Path(b) / "annotations.csv", keep_default_na=False)
        train = ann[ann["split"] == "train"]
        seeds[Path(b).name] = [int(x) for x in train["seed"]] if "seed" in train else []
    return video_trained_on(seeds, ["train"])


def _batch_description(batch_dir: str | Path) -> dict[str, Any]:
    """The generator config of a synthetic batch folder (``batch.json``), or just its path."""
    meta = Path(batch_dir) / "batch.json"
    if not meta.is_file():
        return {"path": str(batch_dir)}
    info = json.loads(meta.read_text())
    c = info.get("config", {})
    if {"n_videos", "seed", "object_set", "size", "fps"} <= set(c):
        info["made_by"] = (f"h2r synth --batch {Path(batch_dir).name} --videos {c['n_videos']} "
                           f"--seed {c['seed']} --objects {c['object_set']} "
                           f"--size {c['size'][0]}x{c['size'][1]} --fps {c['fps']}")
    return {"path": str(batch_dir), **info}


def main(argv: Sequence[str] | None = None) -> None:
    """Train and evaluate on synthetic batches: ``python -m ...tsm_training --help``."""
    args = _parse_args(argv)
    overrides = _parse_overrides(args.set)
    config = TrainConfig.profile(args.profile, **overrides)
    t0 = time.perf_counter()
    if len({Path(b).name for b in args.batch}) != len(args.batch):  # their frames would mix
        raise SystemExit(f"--batch: two folders share a name ({', '.join(args.batch)})")
    per_batch = {Path(b).name: records_from_batch(b, Path(args.frames) / Path(b).name)
                 for b in args.batch}
    records = [r for recs in per_batch.values() for r in recs]
    train, val = holdout_split([r for r in records if r.split == "train"], args.val_fraction)
    sets = {"synthetic standard test": [r for r in records if r.split == "test"]}
    if len(per_batch) > 1:
        sets.update({f"synthetic standard test ({name})": [r for r in recs if r.split == "test"]
                     for name, recs in per_batch.items()})
    print(f"frames ready in {time.perf_counter() - t0:.0f} s: {len(train)} train, {len(val)} "
          f"validation, {len(sets['synthetic standard test'])} test", flush=True)
    result = train_tsm(train, val, config, args.out,
                       progress=lambda e: print(json.dumps(e), flush=True))
    model, _ = load_tsm(result.best_checkpoint)  # the epoch validation chose (the last without)
    if args.novel:
        sets["synthetic novel objects"] = records_from_batch(
            args.novel, Path(args.frames) / Path(args.novel).name)
    table = _evaluate(model, sets, config)
    train_seconds = sum(h["seconds"] for h in result.history)
    print(f"training seconds (all epochs) {train_seconds:.0f}, steps {result.steps}", flush=True)
    if args.export:
        command = f"python -m {CLI_MODULE} " + " ".join(argv if argv is not None else sys.argv[1:])
        info = {"train_seconds": round(train_seconds, 1), "train_clips": len(train),
                "evaluation": table, "command": command,
                "load_average": [round(x, 2) for x in os.getloadavg()]}
        out = _export(args, info, overrides, config, result)
        print(f"exported {out} ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
