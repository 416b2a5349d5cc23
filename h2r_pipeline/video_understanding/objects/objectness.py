"""Generic, class-free object proposals for real video: where something stands out or moved.

No colour model of any scene is assumed. Two cues, both computed at a small working size:

* saliency: the spectral residual of the grey image (Hou & Zhang, CVPR 2007) - the log
  amplitude spectrum minus its local mean, transformed back - marks regions that differ from
  their surroundings (objects on a table, not the table);
* change: the Lab distance of a frame from the per-pixel median of its clip, which marks what
  moved (the object carried by the hand) and, on a fixed camera, what was put down.

Proposals are the connected components of the thresholded cues outside the hand mask.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ObjectnessConfig:
    """Settings of the proposals (pixel sizes at the working resolution)."""

    #: longest side of the working image
    work_size: int = 160
    #: side of the image the spectral residual is computed at (its published setting is 64)
    saliency_size: int = 64
    #: a pixel is salient above this many times the map's mean
    saliency_factor: float = 2.0
    #: Lab distance from the clip median above which a pixel changed
    change_distance: float = 18.0
    #: proposals smaller / larger than these fractions of the image are dropped
    min_area: float = 0.002
    max_area: float = 0.35
    #: thinner regions (working pixels) or a lower share of their box filled are edges,
    #: stripes or drawn lines, not objects
    min_side: int = 4
    min_fill: float = 0.25
    #: at most this many proposals per frame (largest cue mass first)
    max_objects: int = 6
    #: frames sampled for the clip median
    background_frames: int = 15


def spectral_residual(grey: np.ndarray, size: int = 64) -> np.ndarray:
    """Saliency map in [0, 1] of a grey image, at the image's size."""
    h, w = grey.shape[:2]
    small = cv2.resize(grey.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    spec = np.fft.fft2(small)
    log_amp = np.log(np.abs(spec) + 1e-8)
    phase = np.angle(spec)
    residual = log_amp - cv2.blur(log_amp, (3, 3), borderType=cv2.BORDER_REPLICATE)
    sal = np.abs(np.fft.ifft2(np.exp(residual + 1j * phase))) ** 2
    sal = cv2.GaussianBlur(sal.astype(np.float32), (0, 0), 2.5)
    sal = cv2.resize(sal, (w, h), interpolation=cv2.INTER_LINEAR)
    return sal / max(float(sal.max()), 1e-12)


def _lab(img_bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img_bgr.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)


class ObjectProposer:
    """Object boxes of the frames of one clip from saliency and change (see module doc)."""

    def __init__(self, config: ObjectnessConfig | None = None) -> None:
        self.config = config or ObjectnessConfig()
        self._median: np.ndarray | None = None
        self._shape: tuple[int, int] | None = None

    def _small(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        s = min(1.0, self.config.work_size / max(h, w))
        size = (max(1, round(w * s)), max(1, round(h * s)))
        return cv2.resize(frame, size, interpolation=cv2.INTER_AREA) if s < 1 else frame

    def fit_background(self, frames: Sequence[np.ndarray]) -> ObjectProposer:
        """The per-pixel median (Lab, working size) of frames sampled across the clip."""
        if len(frames) == 0:
            raise ValueError("fit_background needs at least one frame")
        n = self.config.background_frames
        idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
        small = np.stack([self._small(frames[i]) for i in idx])
        self._median = _lab(np.median(small, axis=0).astype(np.uint8))
        self._shape = frames[int(idx[0])].shape[:2]
        return self

    def cue(self, frame: np.ndarray, hand_mask: np.ndarray | None = None) -> np.ndarray:
        """Boolean object mask (working size): salient or changed, not hand."""
        cfg = self.config
        small = self._small(frame)
        grey = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        sal = spectral_residual(grey, cfg.saliency_size)
        mask = sal > cfg.saliency_factor * float(sal.mean())
        if self._median is not None and self._median.shape[:2] == small.shape[:2]:
            d = _lab(small) - self._median
            d[..., 0] *= 0.5  # shading changes lightness most
            mask |= np.sqrt((d * d).sum(axis=2)) > cfg.change_distance
        if hand_mask is not None:
            hm = cv2.resize(hand_mask.astype(np.uint8), (small.shape[1], small.shape[0]),
                            interpolation=cv2.INTER_NEAREST).astype(bool)
            mask &= ~hm
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        return mask.astype(bool)

    def propose(self, frame: np.ndarray,
                hand_mask: np.ndarray | None = None) -> list[tuple[tuple[float, float, float, float],
                                                                   float, np.ndarray]]:
        """Proposals of one BGR frame: (box in frame pixels, score in [0, 1], mask at full
        frame size), best first. ``hand_mask`` (frame size) is excluded."""
        cfg = self.config
        mask = self.cue(frame, hand_mask)
        mh, mw = mask.shape
        fh, fw = frame.shape[:2]
        n, lbl, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        area = mh * mw
        found = []
        for k in range(1, n):
            x, y, w, h, a = stats[k]
            if not cfg.min_area * area <= a <= cfg.max_area * area:
                continue
            if min(w, h) < cfg.min_side or a < cfg.min_fill * w * h:
                continue
            found.append((a, k, (x, y, w, h)))
        found.sort(reverse=True)
        sx, sy = fw / mw, fh / mh
        out = []
        for a, k, (x, y, w, h) in found[:cfg.max_objects]:
            box = (x * sx, y * sy, (x + w) * sx, (y + h) * sy)
            fill = a / max(1, w * h)  # a compact region is more object-like than a thin line
            full = cv2.resize((lbl == k).astype(np.uint8), (fw, fh),
                              interpolation=cv2.INTER_NEAREST).astype(bool)
            out.append((box, float(min(1.0, 0.5 + 0.5 * fill)), full))
        return out
