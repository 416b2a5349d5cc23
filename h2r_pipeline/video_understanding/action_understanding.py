"""Action Understanding Module (Sec. 3.4.2, Table 3): clip datasets, TSM training and prediction.

The AUM reads the downsampled frames F~ of a demonstration, samples ``T`` segments as in
TSN/TSM (uniform segments, a random frame of each in training, the centre one in testing) and
classifies the clip into one of the ten action classes of :mod:`h2r_pipeline.vocabulary` with the
temporal shift network of :mod:`.tsm`. Data come from the synthetic demonstrations (through the
``downsampled_clips`` index) or from a local Something-Something V2 copy, whose templates are
mapped to our classes as the paper's "modified SSv2" does.

Training follows the TSM recipe (SGD, lr 0.01 per 64 clips scaled linearly, weight decay 1e-4,
dropout 0.5, gradient clip 20, step or cosine schedule); it writes a checkpoint per epoch and
resumes from it after a kill. The ``quick`` CPU profile trains from scratch and deviates where
measurements said so (AdamW, bf16 autocast, lighter augmentation; see :meth:`TrainConfig.profile`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Hashable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import pandas as pd
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from h2r_pipeline.storage.atomic import atomic_torch_save, atomic_write_bytes
from h2r_pipeline.video_understanding.tsm import TSM, make_tsm, set_segments
from h2r_pipeline.vocabulary import ACTION_NAMES, ACTIONS

#: ImageNet channel statistics (RGB), used to normalise every frame as torchvision models expect.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
VIDEO_EXTENSIONS = (".webm", ".mp4", ".avi", ".mkv", ".mov")
#: ``format`` tag of the compact fp16 model file (``export_compact``).
COMPACT_FORMAT = "h2r-tsm-compact-v1"


# --------------------------------------------------------------------------------------------
# clip records


@dataclass
class ClipRecord:
    """One clip: its frames in temporal order, the action label and the split.

    ``label`` is an index into ``vocabulary.ACTION_NAMES`` (None when unlabelled). ``frame_paths``
    are image files, or a single video file that is decoded whole when the clip is read.
    """

    video_id: str
    frame_paths: list[str]
    label: int | None
    split: str


def action_index(action: str, where: str = "") -> int:
    """Index of an action name in ``ACTION_NAMES``; ValueError naming ``where`` if unknown."""
    try:
        return ACTION_NAMES.index(action)
    except ValueError:
        raise ValueError(f"{where or 'annotations'}: unknown action {action!r}; expected one of "
                         f"{', '.join(ACTION_NAMES)}") from None


def records_from_index(
    frames_df: pd.DataFrame,
    annotations: pd.DataFrame | None,
    missing: Literal["raise", "skip"] = "raise",
) -> list[ClipRecord]:
    """Clip records from the ``downsampled_clips`` index and a batch's annotations.

    ``frames_df`` has columns ``video_id, frame_index, timestamp, path`` (one row per kept frame);
    ``annotations`` has ``video_id, action, split`` (action may be empty for unlabelled videos).
    Without annotations every clip is unlabelled with split ``"unlabelled"``. A video that is
    annotated but has no frames raises (or is skipped with ``missing="skip"``).
    """
    need = {"video_id", "frame_index", "path"}
    if not need <= set(frames_df.columns):
        raise ValueError(f"frames index lacks columns {sorted(need - set(frames_df.columns))}")
    ordered = frames_df.sort_values(["video_id", "frame_index"], kind="stable")
    paths = {str(v): g["path"].astype(str).tolist() for v, g in ordered.groupby("video_id", sort=False)}
    if annotations is None:
        return [ClipRecord(v, p, None, "unlabelled") for v, p in sorted(paths.items())]
    need = {"video_id", "action", "split"}
    if not need <= set(annotations.columns):
        raise ValueError(f"annotations lack columns {sorted(need - set(annotations.columns))}")
    records, absent = [], []
    for row in annotations.itertuples(index=False):
        vid = str(row.video_id)
        if vid not in paths:
            absent.append(vid)
            continue
        label = None if _is_blank(row.action) else action_index(str(row.action),
                                                                 f"annotations of video {vid}")
        records.append(ClipRecord(vid, paths[vid], label, str(row.split)))
    if absent and missing == "raise":
        raise ValueError(f"{len(absent)} annotated videos have no frames in the index "
                         f"(e.g. {absent[:5]})")
    return records


def holdout_split(records: Sequence[ClipRecord], fraction: float
                  ) -> tuple[list[ClipRecord], list[ClipRecord]]:
    """(train, validation): about ``fraction`` of the records, chosen by a hash of the video id.

    The validation clips pick the best epoch, so they must not come from the test split that the
    accuracy table reports; a hash keeps the choice stable when a batch is re-rendered or grows.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"validation fraction must be in [0, 1), got {fraction}")
    cut = int(round(fraction * 10_000))
    train, val = [], []
    for r in records:
        bucket = int(hashlib.sha1(r.video_id.encode()).hexdigest()[:8], 16) % 10_000
        (val if bucket < cut else train).append(r)
    return train, val


def _is_blank(value: Any) -> bool:
    return value is None or value == "" or (isinstance(value, float) and math.isnan(value))


def extract_clip_frames(
    video_path: str | Path,
    out_dir: str | Path,
    target_fps: float = 8.0,
    max_side: int | None = None,
    jpeg_quality: int = 90,
) -> list[str]:
    """Decode a video, reduce it to ``target_fps`` (F -> F~) and write its frames as JPEG files.

    Uses the pipeline's own downsampling (:func:`frames.downsample`, near-duplicates dropped) so
    clips made here for training match the ``downsampled_clips`` asset. Returns the frame paths in
    temporal order; each file is written atomically.
    """
    from h2r_pipeline.video_understanding.frames import DownsampleConfig, downsample
    from h2r_pipeline.video_understanding.video_io import iter_frames

    video_path = Path(video_path)
    cap = cv2.VideoCapture(str(video_path))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
    cap.release()
    if not fps > 0:
        raise ValueError(f"{video_path}: cannot be opened as a video with a frame rate")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    config = DownsampleConfig(target_fps=target_fps, max_side=max_side)
    for index, _ts, frame in downsample(iter_frames(video_path), fps, config):
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise RuntimeError(f"{video_path}: frame {index} could not be encoded as JPEG")
        path = out_dir / f"{index:06d}.jpg"
        atomic_write_bytes(path, buf.tobytes())
        paths.append(str(path))
    if not paths:
        raise ValueError(f"{video_path}: no frames decoded")
    return paths


# --------------------------------------------------------------------------------------------
# Something-Something V2

#: Our action classes from SSv2 templates ("modified SSv2", Sec. 4.1). Keys are the templates as
#: written in the SSv2 train/validation JSON; matching ignores the square brackets, so the bare
#: names of ``something-something-v2-labels.json`` match too. The other templates are dropped.
#: Choices: reach = touching without displacing; pick = lifting clear of the table and holding;
#: move = bringing an object beside another; put_into / put_onto = placing or dropping in / on a
#: target; push_left / push_right = sliding motion by direction (pushing or pulling); lift_put_back
#: = lifting and letting it come back down; pretend_pick = SSv2's own pretending class; take_out =
#: removing an object from a container.
SSV2_TEMPLATE_MAP: dict[str, str] = {
    "Touching (without moving) [part] of [something]": "reach",
    "Poking [something] so lightly that it doesn't or almost doesn't move": "reach",
    "Picking [something] up": "pick",
    "Lifting [something] up completely without letting it drop down": "pick",
    "Moving [something] up": "pick",
    "Moving [something] closer to [something]": "move",
    "Putting [something] next to [something]": "move",
    "Putting [something] into [something]": "put_into",
    "Dropping [something] into [something]": "put_into",
    "Stuffing [something] into [something]": "put_into",
    "Putting [something] onto [something]": "put_onto",
    "Dropping [something] onto [something]": "put_onto",
    "Pushing [something] from right to left": "push_left",
    "Pulling [something] from right to left": "push_left",
    "Pushing [something] from left to right": "push_right",
    "Pulling [something] from left to right": "push_right",
    "Lifting [something] up completely, then letting it drop down": "lift_put_back",
    "Lifting up one end of [something], then letting it drop down": "lift_put_back",
    "Pretending to pick [something] up": "pretend_pick",
    "Taking [something] out of [something]": "take_out",
    "Pulling [something] out of [something]": "take_out",
}


def ssv2_template_key(template: str) -> str:
    """A template without its square brackets and extra spaces, as in the SSv2 labels file."""
    return " ".join(template.replace("[", "").replace("]", "").split())


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"SSv2: {path} not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"SSv2: {path} is not valid JSON ({e})") from e


def load_ssv2(
    root: str | Path,
    split: Literal["train", "validation"],
    label_map: dict[str, str] | None = None,
    missing: Literal["raise", "skip"] = "skip",
) -> list[ClipRecord]:
    """Clip records of a local Something-Something V2 copy, relabelled to our action classes.

    ``root`` holds ``something-something-v2-labels.json`` (template -> index string),
    ``something-something-v2-{train,validation}.json`` (lists of {id, label, template,
    placeholders}) and either ``videos/<id>.webm`` or ``frames/<id>/*.jpg``. Entries whose
    template is not in ``label_map`` (default :data:`SSV2_TEMPLATE_MAP`) are dropped; entries
    without video or frames are skipped with a warning (or raise with ``missing="raise"``).
    """
    root = Path(root)
    if split not in ("train", "validation"):
        raise ValueError(f"SSv2 split must be 'train' or 'validation', got {split!r}")
    label_map = SSV2_TEMPLATE_MAP if label_map is None else label_map
    wanted: dict[str, int] = {}
    for template, action in label_map.items():
        wanted[ssv2_template_key(template)] = action_index(action, f"SSv2 label map ({template!r})")
    labels_path = root / "something-something-v2-labels.json"
    labels = _read_json(labels_path)
    if not isinstance(labels, dict):
        raise ValueError(f"SSv2: {labels_path} should map template -> index, got {type(labels).__name__}")
    known = {ssv2_template_key(k) for k in labels}
    unknown = sorted(k for k in wanted if k not in known)
    if unknown:
        warnings.warn(f"SSv2: {len(unknown)} mapped templates are not in {labels_path}: {unknown[:3]}",
                      stacklevel=2)
    split_path = root / f"something-something-v2-{split}.json"
    entries = _read_json(split_path)
    if not isinstance(entries, list):
        raise ValueError(f"SSv2: {split_path} should be a list of entries")
    records, absent = [], []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or "id" not in entry or "template" not in entry:
            raise ValueError(f"SSv2: {split_path} entry {i} lacks 'id' or 'template'")
        key = ssv2_template_key(str(entry["template"]))
        if key not in wanted:
            continue
        vid = str(entry["id"])
        frame_dir = root / "frames" / vid
        frames = sorted(frame_dir.glob("*.jpg"), key=_natural_key) if frame_dir.is_dir() else []
        if frames:
            paths = [str(p) for p in frames]
        elif (root / "videos" / f"{vid}.webm").is_file():
            paths = [str(root / "videos" / f"{vid}.webm")]
        else:
            absent.append(vid)
            continue
        records.append(ClipRecord(vid, paths, wanted[key], split))
    if absent:
        msg = (f"SSv2: {len(absent)} mapped {split} clips have neither {root / 'videos'}/<id>.webm "
               f"nor {root / 'frames'}/<id>/*.jpg (e.g. {absent[:3]})")
        if missing == "raise":
            raise FileNotFoundError(msg)
        warnings.warn(msg, stacklevel=2)
    return records


# --------------------------------------------------------------------------------------------
# segment sampling and the clip dataset


def sample_indices(
    n_frames: int,
    n_segments: int,
    mode: Literal["train", "test"] = "test",
    rng: np.random.Generator | None = None,
    n_clips: int = 1,
) -> np.ndarray:
    """Frame indices of a clip as in TSN/TSM segment sampling.

    The ``n_frames`` are cut into ``n_segments`` equal segments; training takes a random frame of
    each (``rng``), testing the centre one. With fewer frames than segments, frames repeat.
    ``n_clips > 1`` (testing only) gives that many clips with offsets spread evenly within the
    segments, shape ``(n_clips, n_segments)``; otherwise shape ``(n_segments,)``.
    """
    if n_frames < 1:
        raise ValueError("cannot sample segments from a clip with no frames")
    if n_segments < 1 or n_clips < 1:
        raise ValueError(f"n_segments and n_clips must be positive, got {n_segments}, {n_clips}")
    tick = n_frames / n_segments
    starts = np.arange(n_segments) * tick
    if mode == "train":
        if n_clips != 1:
            raise ValueError("multi-clip sampling is for testing only")
        rng = rng if rng is not None else np.random.default_rng()
        offsets = rng.random(n_segments) * tick
        idx = np.floor(starts + offsets)
    elif mode == "test":
        frac = (np.arange(n_clips) + 0.5) / n_clips
        idx = np.floor(starts[None, :] + frac[:, None] * tick)
        if n_clips == 1:
            idx = idx[0]
    else:
        raise ValueError(f"mode must be 'train' or 'test', got {mode!r}")
    return np.clip(idx.astype(np.int64), 0, n_frames - 1)


#: network inputs: ``rgb`` frames (the paper), or ``gray_diff``: per sampled frame t the
#: channels (gray_t, gray_t - gray_t-1, gray_t+1 - gray_t), appearance and motion in the three
#: channels a ResNet stem takes (after TSN's RGB-difference modality; a CPU-profile option),
#: or ``rgb_diff``: the colour of frame t and the same two differences, five channels (the stem
#: is widened, see ``tsm.widen_stem``)
MODALITIES = ("rgb", "gray_diff", "rgb_diff")
#: input channels per modality; ``rgb_diff`` is the RGB of frame t and the two luma differences
MODALITY_CHANNELS = {"rgb": 3, "gray_diff": 3, "rgb_diff": 5}
#: ITU-R BT.601 luma weights (R, G, B), the ones OpenCV's RGB2GRAY uses
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114], np.float32)


def gray_diff_from_luma(luma: np.ndarray) -> np.ndarray:
    """(T, 3, H, W) luma triples (t-1, t, t+1; 0-255) -> (T, H, W, 3) gray_diff input.

    Channel 0 is the luma of frame t, channels 1-2 the backward and forward luma differences,
    doubled and centred on 128 so that all three share the 0-255 scale of the normalisation.
    """
    luma = np.asarray(luma, np.float32)
    back = 128.0 + 2.0 * (luma[:, 1] - luma[:, 0])
    fwd = 128.0 + 2.0 * (luma[:, 2] - luma[:, 1])
    return np.clip(np.stack([luma[:, 1], back, fwd], axis=-1), 0.0, 255.0)


def gray_diff_frames(triples: np.ndarray) -> np.ndarray:
    """(T, 3, H, W, 3) RGB frame triples (t-1, t, t+1; 0-255) -> (T, H, W, 3) gray_diff input."""
    return gray_diff_from_luma(np.asarray(triples, np.float32) @ LUMA_WEIGHTS)


class FrameCache:
    """Decoded frames kept in memory up to a byte budget, so epochs after the first skip decoding.

    Keys are frame or video paths; values are what :class:`ClipDataset` works on (RGB frames, or
    single-channel luma for ``gray_diff``, a third of the bytes). Once the budget is spent, further
    paths are decoded on every read, as without a cache.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self._store: dict[Hashable, Any] = {}
        self.hits = self.misses = 0

    def get(self, key: Hashable, load: Callable[[], Any]) -> Any:
        """The cached value of ``key``, else ``load()``, kept while within the budget."""
        if key in self._store:
            self.hits += 1
            return self._store[key]
        self.misses += 1
        value = load()
        size = sum(f.nbytes for f in value) if isinstance(value, list) else value.nbytes
        if self.bytes + size <= self.max_bytes:
            self._store[key] = value
            self.bytes += size
        return value

    def __len__(self) -> int:
        return len(self._store)


def _read_image(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{path}: frame missing or unreadable")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _read_video(path: str) -> list[np.ndarray]:
    cap = cv2.VideoCapture(path)
    frames = []
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"{path}: no frames could be decoded")
    return frames


def _is_video(record: ClipRecord) -> bool:
    return len(record.frame_paths) == 1 and record.frame_paths[0].lower().endswith(VIDEO_EXTENSIONS)


def centre_region(frame: np.ndarray, fraction: float) -> np.ndarray:
    """The central ``fraction`` of a frame's width and height (a view; 1.0 is the whole frame).

    Where the camera frames the workspace, as the synthetic demonstrations' camera does (it looks
    at the manipulated objects), this enlarges the hand and objects that the network sees.
    """
    if fraction >= 1.0:
        return frame
    h, w = frame.shape[:2]
    ch, cw = max(1, round(h * fraction)), max(1, round(w * fraction))
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    return frame[y0:y0 + ch, x0:x0 + cw]


class ClipDataset(Dataset):
    """Clips as normalised tensors ``(T, 3, size, size)`` with their label (-1 if unlabelled).

    Training applies one random resized crop (area and aspect jitter) and one colour jitter per
    clip, the same for all its frames, and never a horizontal flip (it would swap push left and
    push right, as in SSv2). Testing resizes the whole frame to ``size`` x ``size``; with
    ``three_crop`` it takes three square crops along the longer side (the paper's "3 crops"), and
    ``n_clips`` clips per video: the item is then ``(n_clips * crops, T, 3, size, size)``.
    A :class:`FrameCache` keeps decoded frames between epochs (gray_diff keeps luma only).
    """

    def __init__(
        self,
        records: Sequence[ClipRecord],
        n_segments: int,
        size: int,
        train: bool,
        seed: int = 0,
        n_clips: int = 1,
        three_crop: bool = False,
        min_crop_area: float = 0.6,
        max_aspect_jitter: float = 4 / 3,
        colour_jitter: float = 0.3,
        modality: str = "rgb",
        cache: FrameCache | None = None,
        roi: float = 1.0,
    ):
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {', '.join(MODALITIES)}, got {modality!r}")
        if not records:
            raise ValueError("ClipDataset needs at least one record")
        if train and (n_clips != 1 or three_crop):
            raise ValueError("multi-clip and three-crop views are for testing only")
        if not 0.0 < roi <= 1.0:
            raise ValueError(f"roi must be in (0, 1], got {roi}")
        empty = [r.video_id for r in records if not r.frame_paths]
        if empty:
            raise ValueError(f"clips without frames: {empty[:5]}")
        self.records = list(records)
        self.n_segments = n_segments
        self.size = size
        self.train = train
        self.seed = seed
        self.n_clips = n_clips
        self.three_crop = three_crop
        self.min_crop_area = min_crop_area
        self.max_aspect_jitter = max_aspect_jitter
        self.colour_jitter = colour_jitter
        self.modality = modality
        self.cache = cache
        self.roi = roi
        self.epoch = 0
        mean, std = IMAGENET_MEAN, IMAGENET_STD
        if modality == "rgb_diff":  # the difference channels are centred on 128
            mean, std = mean + (0.5, 0.5), std + (0.225, 0.225)
        self._mean = np.array(mean, np.float32) * 255.0
        self._std = np.array(std, np.float32) * 255.0

    def set_epoch(self, epoch: int) -> None:
        """Make training augmentation a function of (seed, epoch, item): same after a resume."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.records)

    def _source(self, rgb: np.ndarray) -> np.ndarray:
        """A decoded RGB frame as the dataset keeps it: its centre region (``roi``), in RGB or,
        for gray_diff, uint8 luma."""
        rgb = centre_region(rgb, self.roi)
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if self.modality == "gray_diff" else rgb

    def _cached(self, path: str, load: Callable[[], Any]) -> Any:
        """``load()``'s frames of ``path``, through the frame cache when there is one."""
        if self.cache is None:
            return load()
        return self.cache.get((self.modality, self.roi, path), load)

    def _video(self, path: str) -> list[np.ndarray]:
        return self._cached(path, lambda: [self._source(f) for f in _read_video(path)])

    def _image(self, path: str) -> np.ndarray:
        return self._cached(path, lambda: self._source(_read_image(path)))

    def _clip(self, record: ClipRecord, mode: str, rng: np.random.Generator | None = None,
              n_clips: int = 1) -> list[np.ndarray]:
        """The source frames a sampled clip needs, in order (with neighbours for gray_diff)."""
        if _is_video(record):
            video = self._video(record.frame_paths[0])
            n = len(video)
            frame = video.__getitem__
        else:
            n = len(record.frame_paths)
            read: dict[int, np.ndarray] = {}  # neighbours overlap: read each file once

            def frame(i: int) -> np.ndarray:
                if i not in read:
                    read[i] = self._image(record.frame_paths[i])
                return read[i]
        idx = sample_indices(n, self.n_segments, mode, rng, n_clips=n_clips)
        idx = self._expand(np.atleast_2d(idx), n)
        return [frame(int(i)) for i in idx.ravel()]

    def _expand(self, idx: np.ndarray, n_frames: int) -> np.ndarray:
        """The frames each sampled index needs: itself (rgb) or its neighbours too (gray_diff)."""
        if self.modality == "rgb":
            return idx
        return np.clip(idx[..., None] + np.array([-1, 0, 1]), 0, n_frames - 1).reshape(
            *idx.shape[:-1], -1)

    def _compose(self, x: np.ndarray) -> np.ndarray:
        """(T*k, H, W[, 3]) source frames -> (T, H, W, channels) network input (0-255 scale)."""
        if self.modality == "rgb":
            return x
        triples = x.reshape(-1, 3, *x.shape[1:])
        if self.modality == "gray_diff":
            return gray_diff_from_luma(triples)
        diffs = gray_diff_from_luma(triples @ LUMA_WEIGHTS)[..., 1:]
        return np.concatenate([triples[:, 1], diffs], axis=-1)

    def _normalise(self, x: np.ndarray) -> torch.Tensor:
        """Source frames in 0-255 -> normalised (T, channels, H, W) float32 tensor."""
        x = (self._compose(x.astype(np.float32, copy=False)) - self._mean) / self._std
        return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))

    def _to_tensor(self, frames: list[np.ndarray]) -> torch.Tensor:
        return self._normalise(np.stack(frames))

    def _train_item(self, record: ClipRecord, rng: np.random.Generator) -> torch.Tensor:
        frames = self._clip(record, "train", rng)
        h, w = frames[0].shape[:2]
        area = h * w * rng.uniform(self.min_crop_area, 1.0)
        aspect = math.exp(rng.uniform(-math.log(self.max_aspect_jitter),
                                      math.log(self.max_aspect_jitter))) * (w / h)
        cw = int(round(min(w, math.sqrt(area * aspect))))
        ch = int(round(min(h, math.sqrt(area / aspect))))
        x0 = int(rng.integers(0, w - cw + 1))
        y0 = int(rng.integers(0, h - ch + 1))
        out = [cv2.resize(f[y0:y0 + ch, x0:x0 + cw], (self.size, self.size),
                          interpolation=cv2.INTER_AREA) for f in frames]
        x = np.stack(out).astype(np.float32)  # (T, H, W[, 3]); numpy: cheap on a busy CPU
        if self.colour_jitter > 0:
            # one brightness, contrast and saturation factor per clip (luma has no saturation)
            j = self.colour_jitter
            brightness, contrast, saturation = rng.uniform(1 - j, 1 + j, size=3).astype(np.float32)
            x *= brightness
            mean = x.mean(axis=tuple(range(1, x.ndim)), keepdims=True)
            x = (x - mean) * contrast + mean
            if x.ndim == 4:
                grey = x.mean(axis=3, keepdims=True)
                x = (x - grey) * saturation + grey
            x = np.clip(x, 0, 255)
        return self._normalise(x)

    def _test_views(self, record: ClipRecord) -> torch.Tensor:
        frames = self._clip(record, "test", n_clips=self.n_clips)
        per_clip = len(frames) // self.n_clips
        views = []
        for clip in range(self.n_clips):
            clip_frames = frames[clip * per_clip:(clip + 1) * per_clip]
            if not self.three_crop:
                views.append([cv2.resize(f, (self.size, self.size), interpolation=cv2.INTER_AREA)
                              for f in clip_frames])
                continue
            h, w = clip_frames[0].shape[:2]
            scale = self.size / min(h, w)
            nw, nh = max(self.size, round(w * scale)), max(self.size, round(h * scale))
            resized = [cv2.resize(f, (nw, nh), interpolation=cv2.INTER_AREA) for f in clip_frames]
            for k in range(3):  # left/top, centre, right/bottom along the longer side
                x0 = (nw - self.size) * k // 2
                y0 = (nh - self.size) * k // 2
                views.append([f[y0:y0 + self.size, x0:x0 + self.size] for f in resized])
        return torch.stack([self._to_tensor(v) for v in views])

    def __getitem__(self, i: int) -> tuple[torch.Tensor, int]:
        record = self.records[i]
        label = -1 if record.label is None else int(record.label)
        if self.train:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            return self._train_item(record, rng), label
        views = self._test_views(record)
        if self.n_clips == 1 and not self.three_crop:
            views = views[0]
        return views, label


def clip_input(frames: Sequence[np.ndarray], config: TrainConfig) -> torch.Tensor:
    """The ``(T, channels, size, size)`` test-mode input of one clip held in memory as RGB frames.

    The same input :func:`predict` builds from files (segment centres, whole frame, the config's
    modality), for callers that already decoded the clip, such as the whole-chain benchmark.
    """
    ds = ClipDataset([ClipRecord("in-memory", ["<in memory>"], None, "test")], config.n_segments,
                     config.size, train=False, modality=config.modality, roi=config.roi)
    idx = sample_indices(len(frames), config.n_segments, "test")
    idx = ds._expand(np.atleast_2d(idx), len(frames)).ravel()
    return ds._to_tensor([cv2.resize(ds._source(frames[int(i)]), (config.size, config.size),
                                     interpolation=cv2.INTER_AREA) for i in idx])


# --------------------------------------------------------------------------------------------
# configuration


@dataclass
class TrainConfig:
    """Everything that defines a TSM training run; defaults are the reference recipe (paper).

    Use :meth:`profile` for the named run sizes (``smoke`` for tests, ``quick`` for a CPU demo,
    ``paper`` for the paper's settings on a GPU).
    """

    #: torchvision ResNet depth (Table 3 compares resnet34/50/101)
    backbone: str = "resnet50"
    #: frames per clip T (the paper samples 8)
    n_segments: int = 8
    #: square input side in pixels
    size: int = 224
    #: temporal shift on (TSM) or off (TSN baseline)
    shift: bool = True
    #: channel fraction 1/fold_div shifted each way
    fold_div: int = 8
    #: ResNet-101 variant: shift only every second block of layer 3
    shift_every_other_in_layer3: bool = False
    #: dropout before the classifier
    dropout: float = 0.5
    #: local torchvision ImageNet state dict; None trains from scratch
    pretrained_path: str | None = None
    #: zero-initialise the last BN of each residual branch (helps training from scratch)
    zero_init_residual: bool = False
    epochs: int = 50
    #: coarse-to-fine training, after the long cycle of multigrid training (Wu et al., CVPR
    #: 2020): the first ``coarse_epochs`` epochs see clips of ``coarse_shape`` = (segments, size),
    #: a fraction of the cost, and learn the coarse motion; the rest, and every validation, run
    #: at the full (n_segments, size). 0 trains at the full shape throughout (the reference)
    coarse_epochs: int = 0
    coarse_shape: tuple[int, int] = (4, 80)
    batch_size: int = 64
    #: learning rate for a batch of ``lr_reference_batch`` clips, scaled linearly to batch_size
    base_lr: float = 0.01
    lr_reference_batch: int = 64
    #: "sgd" (the reference recipe, momentum below) or "adamw" (a documented deviation for
    #: training from scratch on a CPU budget, where SGD needs far more epochs)
    optimizer: str = "sgd"
    momentum: float = 0.9
    weight_decay: float = 1e-4
    #: gradient norm clip
    clip_grad: float = 20.0
    #: "step" (x lr_gamma at each of lr_steps epochs) or "cosine" (to 0 over the run)
    schedule: str = "step"
    lr_steps: tuple[int, ...] = (20, 40)
    lr_gamma: float = 0.1
    #: linear warm-up from 0, in epochs (0 = none)
    warmup_epochs: float = 0.0
    #: training augmentation: smallest crop area fraction, aspect jitter, colour jitter strength
    min_crop_area: float = 0.6
    max_aspect_jitter: float = 4 / 3
    colour_jitter: float = 0.3
    #: test views per video: clips x (3 crops if three_crop)
    test_clips: int = 1
    three_crop: bool = False
    seed: int = 0
    #: CPU threads for torch (None leaves torch's default). On a CPU shared with other jobs one
    #: thread is faster than two: OpenMP threads that lose their core spin at every barrier
    num_threads: int | None = 2
    #: DataLoader worker processes (0 reads clips in the training process)
    num_workers: int = 0
    #: decoded frames kept in memory across epochs, in MiB (0: decode every read). Decoding and
    #: converting JPEGs was a third of a quick-profile step; 1600 clips of luma take ~0.7 GiB.
    #: Only without DataLoader workers: a worker's cache would be dropped after every epoch
    frame_cache_mb: int = 2048
    #: channels-last memory format (faster convolutions on CPU)
    channels_last: bool = True
    #: bfloat16 autocast for the forward pass (about 2x faster on CPUs with AMX/AVX-512 bf16;
    #: weights, optimiser state and the loss stay float32)
    bf16: bool = False
    #: network input (see MODALITIES): the paper's ``rgb``, or ``gray_diff`` / ``rgb_diff`` for
    #: CPU training from scratch
    modality: str = "rgb"
    #: centre region of every frame the network sees, as a fraction of width and height (1.0: the
    #: whole frame, the reference); training crops are taken within it. On the synthetic batches
    #: 0.65 keeps the manipulated object and its target whole in 94% of the videos but did not
    #: raise the quick profile's accuracy (71.6% top-1 after 12 epochs), so no profile sets it
    roi: float = 1.0
    #: class names, in label order
    class_names: tuple[str, ...] = field(default=ACTION_NAMES)

    def __post_init__(self) -> None:
        if self.optimizer not in ("sgd", "adamw"):
            raise ValueError(f"optimizer must be 'sgd' or 'adamw', got {self.optimizer!r}")
        if self.modality not in MODALITIES:
            raise ValueError(f"modality must be one of {', '.join(MODALITIES)}, "
                             f"got {self.modality!r}")
        if self.schedule not in ("step", "cosine"):
            raise ValueError(f"schedule must be 'step' or 'cosine', got {self.schedule!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be positive, got {self.epochs}, "
                             f"{self.batch_size}")
        if not 0.0 < self.roi <= 1.0:
            raise ValueError(f"roi must be in (0, 1], got {self.roi}")
        self.coarse_shape = tuple(int(v) for v in self.coarse_shape)
        if not 0 <= self.coarse_epochs < self.epochs or len(self.coarse_shape) != 2 or min(
                self.coarse_shape) < 1:
            raise ValueError(f"coarse_epochs must be in [0, epochs) and coarse_shape a (segments, "
                             f"size) pair, got {self.coarse_epochs}, {self.coarse_shape}")
        self.lr_steps = tuple(self.lr_steps)
        self.class_names = tuple(self.class_names)

    def epoch_shape(self, epoch: int) -> tuple[int, int]:
        """(segments, size) of the training clips of a 0-based epoch (coarse-to-fine)."""
        return self.coarse_shape if epoch < self.coarse_epochs else (self.n_segments, self.size)

    @property
    def lr(self) -> float:
        """The learning rate for this batch size (linear scaling rule)."""
        return self.base_lr * self.batch_size / self.lr_reference_batch

    @classmethod
    def profile(cls, name: str, **overrides: Any) -> TrainConfig:
        """A named configuration, with optional field overrides.

        Overriding ``epochs`` alone scales the profile's ``coarse_epochs`` with it.
        """
        if name == "smoke":
            base = cls(backbone="resnet18", n_segments=4, size=32, epochs=1, batch_size=4,
                       base_lr=0.05, schedule="cosine", num_threads=1, channels_last=False)
        elif name == "quick":
            # from scratch on a 2-core CPU (no ImageNet weights here), deviating from the
            # reference recipe where measurements said so: the gray_diff input (on RGB frames
            # every recipe tried stayed at chance for the first 4-9 epochs; with gray_diff the
            # same run reached 59% validation top-1 after 7 epochs on 320 clips), AdamW (SGD at
            # lr 0.006-0.02 per 8 clips stayed at chance or diverged), bf16 autocast (2x faster
            # on AMX CPUs), lighter crops, dropout 0.2; 4 of the 14 epochs coarse (4 frames of
            # 80 px: half the time of a full epoch), 2 threads (22-23 min measured on 2 cores)
            base = cls(backbone="resnet18", n_segments=8, size=112, epochs=14, batch_size=8,
                       optimizer="adamw", base_lr=0.008, weight_decay=0.01, schedule="cosine",
                       warmup_epochs=1.0, dropout=0.2, min_crop_area=0.85, max_aspect_jitter=1.15,
                       colour_jitter=0.2, num_threads=2, bf16=True, modality="gray_diff",
                       zero_init_residual=True, coarse_epochs=4, coarse_shape=(4, 80))
        elif name == "paper":
            base = cls(backbone="resnet50", n_segments=8, size=224, epochs=50, batch_size=64,
                       base_lr=0.01, schedule="step", lr_steps=(20, 40), test_clips=8,
                       three_crop=True, num_threads=None, num_workers=4)
        else:
            raise ValueError(f"unknown profile {name!r}; expected smoke, quick or paper")
        if "epochs" in overrides and "coarse_epochs" not in overrides and base.coarse_epochs:
            # a shorter or longer run keeps the profile's share of coarse epochs
            share = base.coarse_epochs / base.epochs
            overrides["coarse_epochs"] = min(round(share * overrides["epochs"]),
                                             max(overrides["epochs"] - 1, 0))
        return replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["lr_steps"] = list(self.lr_steps)
        d["coarse_shape"] = list(self.coarse_shape)
        d["class_names"] = list(self.class_names)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def build_model(config: TrainConfig) -> TSM:
    """The TSM (or TSN) network a config describes."""
    return make_tsm(config.backbone, len(config.class_names), config.n_segments, config.shift,
                    config.dropout, config.pretrained_path, config.fold_div,
                    config.shift_every_other_in_layer3, config.zero_init_residual,
                    MODALITY_CHANNELS[config.modality])


# --------------------------------------------------------------------------------------------
# training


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


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _lr_lambda(config: TrainConfig, steps_per_epoch: int) -> Callable[[int], float]:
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


def _autocast(config: TrainConfig, device: torch.device):
    """bf16 autocast context when ``config.bf16`` (a no-op context otherwise)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.bf16)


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
    device = default_device()
    if config.num_threads and device.type == "cpu":
        torch.set_num_threads(config.num_threads)
    torch.manual_seed(config.seed)

    model = build_model(config).to(device)
    memory_format = torch.channels_last if config.channels_last else torch.contiguous_format
    model = model.to(memory_format=memory_format)
    dataset = ClipDataset(train_records, config.n_segments, config.size, train=True,
                          seed=config.seed, min_crop_area=config.min_crop_area,
                          max_aspect_jitter=config.max_aspect_jitter,
                          colour_jitter=config.colour_jitter, modality=config.modality,
                          roi=config.roi,
                          cache=_frame_cache(config))
    val_cache = _frame_cache(config)
    steps_per_epoch = math.ceil(len(dataset) / config.batch_size)
    optimiser = make_optimiser(model, config)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, _lr_lambda(config, steps_per_epoch))

    start_epoch, steps, history, best = 0, 0, [], -1.0
    if last_path.exists():
        ckpt = torch.load(last_path, map_location=device, weights_only=True)
        _check_resumable(ckpt, config, last_path)
        model.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        if device.type == "cuda" and ckpt["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state_all(ckpt["rng"]["cuda"])
        start_epoch, steps = int(ckpt["epoch"]), int(ckpt["steps"])
        history, best = list(ckpt["history"]), float(ckpt["best_val_top1"])
        for group in optimiser.param_groups:  # a resumed call may change the batch lr
            group["initial_lr"] = config.lr
        scheduler.base_lrs = [config.lr] * len(optimiser.param_groups)
        scheduler.lr_lambdas = [_lr_lambda(config, steps_per_epoch)] * len(optimiser.param_groups)

    call_start = time.perf_counter()
    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        model.train()
        dataset.set_epoch(epoch)
        dataset.n_segments, dataset.size = config.epoch_shape(epoch)
        set_segments(model, dataset.n_segments)
        generator = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=True,
                            generator=generator, num_workers=config.num_workers,
                            pin_memory=device.type == "cuda", drop_last=False)
        loss_sum, correct, seen = 0.0, 0, 0
        for clips, labels in loader:
            # forward: (N, T, 3, H, W) -> (N*T, ...) frames, consensus logits (N, classes)
            x = clips.to(device, non_blocking=True).flatten(0, 1)
            x = x.contiguous(memory_format=memory_format)
            labels = labels.to(device)
            with _autocast(config, device):
                logits = model(x).float()
            loss = nn.functional.cross_entropy(logits, labels)
            # optimise: clipped SGD step, per-step schedule
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), config.clip_grad)
            optimiser.step()
            scheduler.step()
            steps += 1
            loss_sum += float(loss.detach()) * len(labels)
            correct += int((logits.argmax(1) == labels).sum())
            seen += len(labels)
        set_segments(model, config.n_segments)  # validate and save at the full shape
        val_top1 = float("nan")
        if val_records:
            probs = predict(model, val_records, replace(config, test_clips=1, three_crop=False),
                            batch_size=config.batch_size, cache=val_cache)
            val_top1 = topk_accuracy(probs, [r.label for r in val_records], ks=(1,))["top1"]
        entry = {"epoch": epoch + 1, "train_loss": loss_sum / seen, "train_acc": correct / seen,
                 "val_top1": val_top1, "seconds": time.perf_counter() - t0,
                 "lr": optimiser.param_groups[0]["lr"],
                 "shape": list(config.epoch_shape(epoch))}
        history.append(entry)
        improved = not val_records or val_top1 > best
        if improved and val_records:
            best = val_top1
        ckpt = {
            "model": model.state_dict(),
            "optimizer": optimiser.state_dict(),
            "scheduler": scheduler.state_dict(),
            "epoch": epoch + 1,
            "steps": steps,
            "rng": {"torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else None},
            "config": config.to_dict(),
            "class_names": list(config.class_names),
            "history": history,
            "best_val_top1": best,
        }
        atomic_torch_save(ckpt, last_path)
        if improved:
            atomic_torch_save(ckpt, best_path)
        if progress is not None:
            progress(dict(entry))

    if not best_path.exists() and last_path.exists():  # resumed a finished run made elsewhere
        atomic_torch_save(torch.load(last_path, map_location="cpu", weights_only=True), best_path)
    return TrainResult(best_path, last_path, history, best, len(history), steps,
                       time.perf_counter() - call_start, start_epoch)


# --------------------------------------------------------------------------------------------
# loading, prediction and evaluation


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
        with _autocast(config, device):
            logits = model(x).float()
        probs = torch.softmax(logits, dim=1).view(n, v, -1).mean(dim=1)
        out.append(probs.cpu().numpy())
    model.train(was_training)
    return np.concatenate(out).astype(np.float32)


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


def plot_confusion_matrix(cm: np.ndarray, class_names: Sequence[str], path: str | Path) -> Path:
    """Save the confusion matrix as a PNG (rows true, columns predicted, row-normalised colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cm = np.asarray(cm)
    rates = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.imshow(rates, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(class_names)), class_names, rotation=45, ha="right")
    ax.set_yticks(range(len(class_names)), class_names)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            if cm[i, j]:
                ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=8,
                        color="white" if rates[i, j] > 0.5 else "black")
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title("Action confusion matrix")
    fig.tight_layout()
    return _save_figure(fig, Path(path))


def plot_training_curve(history: Sequence[dict], path: str | Path) -> Path:
    """Save training loss and train / validation top-1 per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.plot(epochs, [h["train_loss"] for h in history], marker="o")
    a.set_xlabel("epoch")
    a.set_ylabel("training loss")
    b.plot(epochs, [h["train_acc"] for h in history], marker="o", label="train")
    b.plot(epochs, [h["val_top1"] for h in history], marker="o", label="validation")
    b.set_xlabel("epoch")
    b.set_ylabel("top-1")
    b.set_ylim(0, 1)
    b.legend()
    fig.tight_layout()
    return _save_figure(fig, Path(path))


def _save_figure(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=100, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# --------------------------------------------------------------------------------------------
# synthetic batches without the Dagster pipeline (development and the committed quick model)


def records_from_batch(batch_dir: str | Path, frames_root: str | Path, target_fps: float = 8.0,
                       max_side: int | None = None) -> list[ClipRecord]:
    """Clip records of a synthetic batch folder (``annotations.csv`` + ``<video_id>.mp4``).

    Frames are extracted once with :func:`extract_clip_frames` into ``frames_root/<video_id>/``;
    a folder that already holds frames is reused. The Dagster pipeline gets the same records
    from ``downsampled_clips`` through :func:`records_from_index` instead.
    """
    batch_dir, frames_root = Path(batch_dir), Path(frames_root)
    ann_path = batch_dir / "annotations.csv"
    if not ann_path.is_file():
        raise FileNotFoundError(f"{ann_path}: no annotations in the batch folder")
    ann = pd.read_csv(ann_path, keep_default_na=False)
    records = []
    for row in ann.itertuples(index=False):
        vid = str(row.video_id)
        out = frames_root / vid
        done = out / ".complete"
        if done.exists():
            paths = sorted(str(p) for p in out.glob("*.jpg"))
        else:
            paths = extract_clip_frames(batch_dir / str(row.file), out, target_fps, max_side)
            done.touch()
        label = None if _is_blank(row.action) else action_index(str(row.action), str(ann_path))
        records.append(ClipRecord(vid, paths, label, str(row.split)))
    return records


def _main(argv: Sequence[str] | None = None) -> None:
    """Train and evaluate on synthetic batches: ``python -m ...action_understanding --help``."""
    import argparse

    ap = argparse.ArgumentParser(description="Train a TSM on a synthetic batch, report Table 3.")
    ap.add_argument("--batch", required=True, help="synthetic batch folder (train + test split)")
    ap.add_argument("--novel", help="optional novel-object batch folder (test set 2)")
    ap.add_argument("--frames", required=True, help="folder for extracted 8 fps frames")
    ap.add_argument("--out", required=True, help="run folder (checkpoints; resumes if present)")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="config overrides, e.g. epochs=10 base_lr=0.1")
    ap.add_argument("--export", help="write the compact fp16 model here (with manifest.json)")
    ap.add_argument("--val-fraction", type=float, default=0.1,
                    help="share of the train split held out to validate each epoch")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, value = item.split("=", 1)
        overrides[key] = json.loads(value) if value[:1] in "0123456789-[{tf" else value
    config = TrainConfig.profile(args.profile, **overrides)
    t0 = time.perf_counter()
    records = records_from_batch(args.batch, Path(args.frames) / Path(args.batch).name)
    train, val = holdout_split([r for r in records if r.split == "train"], args.val_fraction)
    test = [r for r in records if r.split == "test"]
    print(f"frames ready in {time.perf_counter() - t0:.0f} s: {len(train)} train, {len(val)} "
          f"validation, {len(test)} test", flush=True)
    result = train_tsm(train, val, config, args.out,
                       progress=lambda e: print(json.dumps(e), flush=True))
    model, _ = load_tsm(result.last_checkpoint)
    sets = {"synthetic standard test": test}
    if args.novel:
        sets["synthetic novel objects"] = records_from_batch(
            args.novel, Path(args.frames) / Path(args.novel).name)
    table = {}
    for name, recs in sets.items():
        probs = predict(model, recs, config, batch_size=config.batch_size)
        table[name] = topk_accuracy(probs, [r.label for r in recs])
        print(f"{config.backbone} | {name} | top1 {table[name]['top1']:.4f} | "
              f"top5 {table[name]['top5']:.4f} | {len(recs)} clips", flush=True)
    train_seconds = sum(h["seconds"] for h in result.history)
    print(f"training seconds (all epochs) {train_seconds:.0f}, steps {result.steps}", flush=True)
    if args.export:
        command = ("python -m h2r_pipeline.video_understanding.action_understanding "
                   + " ".join(argv if argv is not None else sys.argv[1:]))
        info = {"train_seconds": round(train_seconds, 1), "train_clips": len(train),
                "evaluation": table, "command": command,
                "load_average": [round(x, 2) for x in os.getloadavg()]}
        out = export_compact(result.last_checkpoint, args.export, info)
        manifest = {
            **info, "profile": args.profile, "overrides": overrides, "seed": config.seed,
            "epochs": result.epochs_completed, "steps": result.steps,
            "history": result.history, "torch": torch.__version__, "cpu_count": os.cpu_count(),
            "datasets": {name: _batch_description(path) for name, path in
                         (("train_and_test", args.batch), ("novel", args.novel)) if path},
            "file_bytes": out.stat().st_size,
        }
        atomic_write_bytes(out.parent / "manifest.json",
                            json.dumps(manifest, indent=2, sort_keys=True).encode())
        print(f"exported {out} ({out.stat().st_size / 1e6:.1f} MB)")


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


if __name__ == "__main__":
    _main()
