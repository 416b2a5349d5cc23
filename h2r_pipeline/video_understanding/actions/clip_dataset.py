"""The AUM's clip dataset: TSN/TSM segment sampling, input modalities, a frame cache, augmentation.

A clip of the downsampled frames F~ is cut into ``T`` uniform segments as in TSN/TSM; training
takes a random frame of each segment, testing the centre one (Sec. 3.4.2). Frames are normalised
with the ImageNet statistics that torchvision models expect.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from typing import Any, Literal

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord

#: ImageNet channel statistics (RGB), used to normalise every frame as torchvision models expect.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
VIDEO_EXTENSIONS = (".webm", ".mp4", ".avi", ".mkv", ".mov")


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

    def test_input(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """The ``(T, channels, size, size)`` single test view of a clip held in memory as RGB
        frames: what ``__getitem__`` gives for the same frames read from files."""
        idx = sample_indices(len(frames), self.n_segments, "test")
        idx = self._expand(np.atleast_2d(idx), len(frames)).ravel()
        return self._to_tensor([cv2.resize(self._source(frames[int(i)]), (self.size, self.size),
                                           interpolation=cv2.INTER_AREA) for i in idx])
