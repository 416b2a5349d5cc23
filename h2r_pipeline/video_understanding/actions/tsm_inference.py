"""TSM prediction and its evaluation: loading a trained model, class probabilities, Table 3.

Prediction uses test-mode sampling (segment centres), optionally with several clips and three
crops per video averaged (the paper's test views). The ``action_labels`` table and Table 3's
top-1 / top-5 accuracy with confusion matrices are made here; the top-k accuracy of the action
classifier lives here rather than in :mod:`.metrics` (BLEU).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.video_understanding.actions.clip_dataset import ClipDataset, FrameCache
from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord, records_from_index
from h2r_pipeline.video_understanding.actions.tsm import TSM
from h2r_pipeline.video_understanding.actions.tsm_config import (
    TrainConfig,
    autocast,
    build_model,
    default_device,
)
from h2r_pipeline.video_understanding.actions.tsm_plots import plot_confusion_matrix
from h2r_pipeline.vocabulary import ACTION_NAMES, ACTIONS

#: ``format`` tag of the compact fp16 model file (``export_compact``).
COMPACT_FORMAT = "h2r-tsm-compact-v1"
#: columns of :func:`action_label_rows`
LABEL_COLUMNS = ["video_id", "action", "primitive", "confidence", "top_actions", "top_probs",
                 "true_action", "split"]
#: Table 3's test sets: (row name, description, split of the ground truth)
TEST_SETS = (("test set 1", "standard test split", "test"),
             ("test set 2", "novel-object split", "novel"))
ACCURACY_COLUMNS = ["backbone", "test_set", "description", "top1", "top5", "clips"]


def load_tsm(checkpoint_path: str | Path, device: str | torch.device | None = None
             ) -> tuple[TSM, dict[str, Any]]:
    """Load a trained model (a training checkpoint or a compact fp16 export) in eval mode.

    Returns ``(model, meta)`` where meta holds ``config`` (a :class:`TrainConfig`),
    ``class_names`` and what else the file records (epoch, history, manifest fields).
    """
    path = Path(checkpoint_path)
    if not path.is_file():
        raise FileNotFoundError(f"TSM checkpoint {path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"TSM checkpoint {path}: cannot be read ({e})") from e
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise ValueError(f"TSM checkpoint {path}: no 'model' entry; not a TSM checkpoint")
    if ckpt.get("format") == COMPACT_FORMAT:
        meta = dict(ckpt["meta"])
    else:
        meta = {k: v for k, v in ckpt.items() if k not in ("model", "optimizer", "scheduler", "rng")}
    if "config" not in meta:
        raise ValueError(f"TSM checkpoint {path}: no 'config' entry")
    config = TrainConfig.from_dict(meta["config"])
    meta["config"] = replace(config, pretrained_path=None)
    model = build_model(meta["config"])
    state = {k: v.float() if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"TSM checkpoint {path}: weights do not fit {config.backbone} "
                         f"({str(e).splitlines()[0]})") from e
    device = torch.device(device) if device is not None else default_device()
    return model.to(device).eval(), meta


def export_compact(checkpoint_path: str | Path, out_path: str | Path,
                   extra_meta: dict[str, Any] | None = None) -> Path:
    """Write the model of a training checkpoint as an fp16 state dict with its metadata.

    The file drops optimiser and schedule state (a fraction of the size) and is what
    ``data/models/tsm_quick/model.pt`` holds; :func:`load_tsm` reads it back in fp32.
    """
    ckpt = torch.load(checkpoint_path, map_location="cpu", weights_only=True)
    state = {k: v.half() if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    meta = {"config": ckpt["config"], "class_names": ckpt["class_names"], "epoch": ckpt["epoch"],
            "steps": ckpt["steps"], "history": ckpt["history"],
            "best_val_top1": ckpt["best_val_top1"], **(extra_meta or {})}
    out_path = Path(out_path)
    atomic_torch_save({"format": COMPACT_FORMAT, "model": state, "meta": meta}, out_path)
    return out_path


@torch.no_grad()
def predict(model: TSM, records: Sequence[ClipRecord], config: TrainConfig,
            batch_size: int = 8, cache: FrameCache | None = None) -> np.ndarray:
    """Class probabilities ``(N, num_classes)`` of clips, averaged over the config's test views.

    Uses test-mode sampling (segment centres) with ``config.test_clips`` clips and, with
    ``config.three_crop``, three crops each; softmax probabilities are averaged over the views.
    """
    if not records:
        return np.zeros((0, model.num_classes), dtype=np.float32)
    if model.n_segments != config.n_segments:
        raise ValueError(f"model has {model.n_segments} segments, config {config.n_segments}")
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    memory_format = torch.channels_last if config.channels_last else torch.contiguous_format
    dataset = ClipDataset(records, config.n_segments, config.size, train=False,
                          n_clips=config.test_clips, three_crop=config.three_crop,
                          modality=config.modality, cache=cache, roi=config.roi)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False,
                        num_workers=config.num_workers)
    out = []
    for clips, _ in loader:
        if clips.dim() == 5:  # one view: (N, T, 3, H, W)
            clips = clips.unsqueeze(1)
        n, v = clips.shape[:2]
        x = clips.to(device).flatten(0, 2).contiguous(memory_format=memory_format)
        with autocast(config, device):
            logits = model(x).float()
        probs = torch.softmax(logits, dim=1).view(n, v, -1).mean(dim=1)
        out.append(probs.cpu().numpy())
    model.train(was_training)
    return np.concatenate(out).astype(np.float32)


def clip_input(frames: Sequence[np.ndarray], config: TrainConfig) -> torch.Tensor:
    """The ``(T, channels, size, size)`` test-mode input of one clip held in memory as RGB frames.

    The same input :func:`predict` builds from files (segment centres, whole frame, the config's
    modality), for callers that already decoded the clip, such as the whole-chain benchmark.
    """
    ds = ClipDataset([ClipRecord("in-memory", ["<in memory>"], None, "test")], config.n_segments,
                     config.size, train=False, modality=config.modality, roi=config.roi)
    return ds.test_input(frames)


def topk_accuracy(probs: np.ndarray, labels: Sequence[int], ks: Sequence[int] = (1, 5)
                  ) -> dict[str, float]:
    """Top-k accuracy (Table 3's Top-1 / Top-5), as fractions in [0, 1], keys ``top1``, ``top5``."""
    probs = np.asarray(probs)
    labels = np.asarray(labels, dtype=np.int64)
    if probs.ndim != 2 or len(probs) != len(labels):
        raise ValueError(f"probs {probs.shape} and {len(labels)} labels do not match")
    if len(labels) == 0:
        raise ValueError("top-k accuracy of no clips is undefined")
    order = np.argsort(-probs, axis=1, kind="stable")
    return {f"top{k}": float(np.mean(np.any(order[:, :k] == labels[:, None], axis=1))) for k in ks}


def confusion_matrix(probs: np.ndarray, labels: Sequence[int], n: int) -> np.ndarray:
    """Counts ``cm[true, predicted]`` of the top-1 predictions, shape ``(n, n)``."""
    pred = np.asarray(probs).argmax(axis=1)
    cm = np.zeros((n, n), dtype=np.int64)
    np.add.at(cm, (np.asarray(labels, dtype=np.int64), pred), 1)
    return cm


def top_k_labels(probs: np.ndarray, class_names: Sequence[str] = ACTION_NAMES, k: int = 5
                 ) -> list[list[tuple[str, float]]]:
    """Per clip, the ``k`` most probable (class name, probability) pairs, best first."""
    probs = np.asarray(probs)
    order = np.argsort(-probs, axis=1, kind="stable")[:, :k]
    return [[(class_names[j], float(p[j])) for j in row] for p, row in zip(probs, order, strict=True)]


def action_label_rows(records: Sequence[ClipRecord], probs: np.ndarray,
                      class_names: Sequence[str] = ACTION_NAMES, k: int = 5) -> list[dict]:
    """Rows of the ``action_labels`` table: per video the top-k classes and the robot primitive."""
    rows = []
    for record, top in zip(records, top_k_labels(probs, class_names, k), strict=True):
        action, confidence = top[0]
        rows.append({
            "video_id": record.video_id,
            "action": action,
            "primitive": ACTIONS[action].primitive if action in ACTIONS else "none",
            "confidence": confidence,
            "top_actions": [name for name, _ in top],
            "top_probs": [p for _, p in top],
            "true_action": None if record.label is None else class_names[record.label],
            "split": record.split,
        })
    return rows



def label_clips(checkpoint: str | Path, clips: pd.DataFrame, batch_size: int = 4) -> pd.DataFrame:
    """The ``action_labels`` table of a batch: per video of the ``downsampled_clips`` index its
    top-5 classes, the robot primitive and one ``p_<class>`` probability column per class."""
    model, meta = load_tsm(checkpoint)
    cfg = meta["config"]
    records = records_from_index(clips, None)
    probs = predict(model, records, cfg, batch_size=batch_size)
    rows = action_label_rows(records, probs, cfg.class_names)
    df = pd.DataFrame(rows, columns=LABEL_COLUMNS).drop(columns=["true_action", "split"])
    for i, name in enumerate(cfg.class_names):
        df[f"p_{name}"] = probs[:, i] if len(rows) else []
    return df


def accuracy_table(labelled: pd.DataFrame, backbone: str, plot_dir: str | Path
                   ) -> tuple[pd.DataFrame, list[Path]]:
    """Table 3 from labelled action labels: one row per test set with top-1 / top-5 in percent,
    and a confusion-matrix PNG per test set written into ``plot_dir``.

    ``labelled`` holds ``action_labels`` rows with their ``true_action`` and ``split``; a test
    set without videos has no row.
    """
    rows, pictures = [], []
    for test_set, description, split in TEST_SETS:
        sub = labelled[labelled["split"] == split]
        if sub.empty:
            continue
        labels = [ACTION_NAMES.index(a) for a in sub["true_action"]]
        probs = sub[[f"p_{n}" for n in ACTION_NAMES]].to_numpy()
        acc = topk_accuracy(probs, labels, ks=(1, 5))
        rows.append({"backbone": backbone, "test_set": test_set, "description": description,
                     "top1": 100 * acc["top1"], "top5": 100 * acc["top5"], "clips": len(sub)})
        png = Path(plot_dir) / f"confusion_{test_set.replace(' ', '_')}.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        cm = confusion_matrix(probs, labels, len(ACTION_NAMES))
        pictures.append(plot_confusion_matrix(cm, list(ACTION_NAMES), png))
    return pd.DataFrame(rows, columns=ACCURACY_COLUMNS), pictures
