"""Hand-trajectory action features: where the hand is in a few evenly spaced frames of a clip.

Issue 14 asks whether the hand's path, which a pretrained hand detector gives on any footage,
carries the action across the synthetic-to-real gap better than the TSM's pixels. The
features of one clip are, at ``FRAMES`` evenly spaced frames of F~: whether a hand was found,
its box centre relative to the first sighting in units of the hand's median size (x right,
y down), and its size relative to the largest. A small MLP (:class:`TrajectoryClassifier`)
maps them to the action classes; :func:`fuse` combines its distribution with the TSM's
(a weighted product). ``benchmarks/hand_trajectory_actions.py`` measures each alone and fused
on synthetic test clips and on a folder of real clips.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.vocabulary import ACTION_NAMES

#: evenly spaced frames of a clip the hand is looked for in (the TSM's segment count)
FRAMES = 8
#: features per clip: presence, x and y offsets, relative size, per frame
N_FEATURES = 4 * FRAMES

Box = tuple[float, float, float, float]


def sample_positions(n_frames: int, frames: int = FRAMES) -> list[int]:
    """``frames`` evenly spaced positions in a clip of ``n_frames`` (repeats when shorter)."""
    if n_frames < 1:
        raise ValueError(f"a clip needs at least one frame, got {n_frames}")
    return np.linspace(0, n_frames - 1, frames).round().astype(int).tolist()


def trajectory_features(boxes: Sequence[Box | None], width: int, height: int) -> np.ndarray:
    """The (N_FEATURES,) features of one clip from its hand box per sampled frame (None: no
    hand). Frames without a hand take the nearest sighting's position; a clip without any
    hand has only zeros."""
    if len(boxes) != FRAMES:
        raise ValueError(f"expected {FRAMES} boxes (one per sampled frame), got {len(boxes)}")
    if width < 1 or height < 1:
        raise ValueError(f"frame size must be positive, got {width}x{height}")
    present = np.array([b is not None for b in boxes], float)
    if not present.any():
        return np.zeros(N_FEATURES)
    geo = np.zeros((FRAMES, 3))  # centre x, centre y, size, in frame heights
    for i, b in enumerate(boxes):
        if b is not None:
            x1, y1, x2, y2 = (float(v) for v in b)
            geo[i] = ((x1 + x2) / 2 / height, (y1 + y2) / 2 / height,
                      np.sqrt(max(1e-9, (x2 - x1) * (y2 - y1))) / height)
    seen = np.flatnonzero(present)
    for i in np.flatnonzero(present == 0):
        geo[i] = geo[seen[np.argmin(np.abs(seen - i))]]
    scale = max(1e-3, float(np.median(geo[seen, 2])))
    offset = (geo[:, :2] - geo[seen[0], :2]) / scale
    size = geo[:, 2] / max(1e-3, float(geo[:, 2].max()))
    return np.concatenate([present, offset[:, 0], offset[:, 1], size])


def truth_hand_boxes(frame_truth: pd.DataFrame, video_id: str, n_frames: int) -> list[Box | None]:
    """The visible hand's ground-truth box (``frame_truth.parquet`` of a rendered batch) at each
    sampled frame of a video of ``n_frames``."""
    hand = frame_truth[(frame_truth["video_id"] == video_id) & (frame_truth["kind"] == "hand")]
    by_frame = hand.set_index("frame_index")
    out: list[Box | None] = []
    for i in sample_positions(n_frames):
        if i in by_frame.index and bool(by_frame.loc[i, "visible"]):
            r = by_frame.loc[i]
            out.append((float(r.x1), float(r.y1), float(r.x2), float(r.y2)))
        else:
            out.append(None)
    return out


@dataclass(frozen=True)
class TrajectoryConfig:
    """MLP size and training of :class:`TrajectoryClassifier` (full-batch Adam)."""

    hidden: int = 64
    epochs: int = 600
    learning_rate: float = 1e-2
    weight_decay: float = 1e-3
    seed: int = 0


class TrajectoryClassifier:
    """Action distribution from hand-trajectory features: standardise, then a 1-hidden-layer
    MLP over ``vocabulary.ACTION_NAMES``."""

    def __init__(self, net, mean: np.ndarray, std: np.ndarray, config: TrajectoryConfig) -> None:
        self.net, self.mean, self.std, self.config = net, mean, std, config

    @staticmethod
    def _net(config: TrajectoryConfig):
        import torch

        return torch.nn.Sequential(torch.nn.Linear(N_FEATURES, config.hidden), torch.nn.ReLU(),
                                   torch.nn.Linear(config.hidden, len(ACTION_NAMES)))

    @classmethod
    def fit(cls, features: np.ndarray, labels: Sequence[str],
            config: TrajectoryConfig | None = None) -> TrajectoryClassifier:
        """Train on (clips, N_FEATURES) features and their action names."""
        import torch

        config = config or TrajectoryConfig()
        x = np.asarray(features, float)
        if x.ndim != 2 or x.shape[1] != N_FEATURES or len(x) != len(labels) or not len(x):
            raise ValueError(f"expected (clips, {N_FEATURES}) features and one label each, got "
                             f"{x.shape} and {len(labels)} labels")
        unknown = sorted(set(labels) - set(ACTION_NAMES))
        if unknown:
            raise ValueError(f"unknown actions {unknown}")
        mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
        torch.manual_seed(config.seed)
        net = cls._net(config)
        xt = torch.tensor((x - mean) / std, dtype=torch.float32)
        yt = torch.tensor([ACTION_NAMES.index(a) for a in labels])
        opt = torch.optim.Adam(net.parameters(), config.learning_rate,
                               weight_decay=config.weight_decay)
        for _ in range(config.epochs):
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(net(xt), yt)
            loss.backward()
            opt.step()
        return cls(net.eval(), mean, std, config)

    def probabilities(self, features: np.ndarray) -> np.ndarray:
        """(clips, actions) probabilities in ``ACTION_NAMES`` order."""
        import torch

        x = np.atleast_2d(np.asarray(features, float))
        with torch.no_grad():
            logits = self.net(torch.tensor((x - self.mean) / self.std, dtype=torch.float32))
        return torch.softmax(logits, dim=1).numpy().astype(float)

    def save(self, path: str | Path) -> None:
        atomic_torch_save({"state": self.net.state_dict(), "mean": self.mean.tolist(),
                           "std": self.std.tolist(), "config": asdict(self.config),
                           "actions": list(ACTION_NAMES)}, path)

    @classmethod
    def load(cls, path: str | Path) -> TrajectoryClassifier:
        import torch

        blob = torch.load(path, map_location="cpu", weights_only=True)  # no pickled code
        if blob.get("actions") != list(ACTION_NAMES):
            raise ValueError(f"{path}: trained for actions {blob.get('actions')}, "
                             f"not {list(ACTION_NAMES)}")
        config = TrajectoryConfig(**blob["config"])
        net = cls._net(config)
        net.load_state_dict(blob["state"])
        return cls(net.eval(), np.asarray(blob["mean"]), np.asarray(blob["std"]), config)


def fuse(p_tsm: np.ndarray, p_trajectory: np.ndarray, weight: float) -> np.ndarray:
    """The normalised weighted product p_tsm * p_trajectory ** weight (per row)."""
    if weight < 0:
        raise ValueError(f"the trajectory weight must be >= 0, got {weight}")
    a, b = np.atleast_2d(p_tsm).astype(float), np.atleast_2d(p_trajectory).astype(float)
    if a.shape != b.shape:
        raise ValueError(f"distributions of different shapes: {a.shape} and {b.shape}")
    log = np.log(np.clip(a, 1e-9, None)) + weight * np.log(np.clip(b, 1e-9, None))
    log -= log.max(axis=1, keepdims=True)
    p = np.exp(log)
    return p / p.sum(axis=1, keepdims=True)
