"""Where a ``quick`` TSM training step spends its time: reading clips, and the network step.

Measured side by side in one run, so machine load hits every variant alike:

1. Reading one training clip (8 segments, 112 px, training augmentation) from 8 fps JPEG frames:
   decoded on every read, or served by the :class:`FrameCache` from the second epoch on; for the
   quick profile's ``rgb_diff`` input, for ``gray_diff`` (which keeps one luma channel) and for
   ``rgb``.
2. One training step of the quick network (the profile's TSM, EfficientNet-Lite0; batch 8, AdamW,
   bf16 autocast where the CPU has native bf16): at the full shape (8 frames of 112 px) and at
   the coarse shape of the first epochs (4 frames of 80 px).

Without ``--frames`` the clips are written first: 22 JPEG frames of 160 x 120 each, like a
3-second demonstration at 8 fps. Run:
``.venv/bin/python benchmarks/tsm_training_input.py [--clips 64] [--rounds 3] [--threads 2]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from h2r_pipeline.video_understanding.actions.clip_dataset import (
    MODALITIES,
    MODALITY_CHANNELS,
    ClipDataset,
    FrameCache,
)
from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord
from h2r_pipeline.video_understanding.actions.tsm import set_segments
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig, autocast, build_model
from h2r_pipeline.video_understanding.actions.tsm_training import make_optimiser


def write_clips(root: Path, n: int, n_frames: int = 22, size=(160, 120)) -> list[ClipRecord]:
    """``n`` clips of a textured scene with a moving block, as JPEG folders."""
    rng = np.random.default_rng(0)
    w, h = size
    records = []
    for c in range(n):
        scene = rng.integers(60, 200, size=(h, w, 3), dtype=np.uint8)
        scene = cv2.GaussianBlur(scene, (9, 9), 3)
        folder = root / f"clip{c:03d}"
        folder.mkdir(parents=True)
        paths = []
        for i in range(n_frames):
            img = scene.copy()
            x = 10 + (w - 40) * i // (n_frames - 1)
            img[50:70, x:x + 20] = (30, 30, 220)
            p = folder / f"{i:06d}.jpg"
            cv2.imwrite(str(p), img)
            paths.append(str(p))
        records.append(ClipRecord(f"clip{c:03d}", paths, c % 10, "train"))
    return records


def read_seconds(records, modality: str, cached: bool, epochs: int = 2) -> float:
    """Median seconds per clip over the last epoch of ``epochs`` (the first fills a cache)."""
    cfg = TrainConfig.profile("quick")
    cache = FrameCache(2**31) if cached else None
    ds = ClipDataset(records, cfg.n_segments, cfg.size, train=True, modality=modality,
                     min_crop_area=cfg.min_crop_area, max_aspect_jitter=cfg.max_aspect_jitter,
                     colour_jitter=cfg.colour_jitter, cache=cache)
    per_clip = []
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            t = time.perf_counter()
            ds[i]
            if epoch == epochs - 1:
                per_clip.append(time.perf_counter() - t)
    return statistics.median(per_clip)


def step_seconds(shape: tuple[int, int], rounds: int) -> float:
    """Median seconds of one quick-profile training step at (segments, size)."""
    cfg = TrainConfig.profile("quick")
    torch.manual_seed(0)
    model = build_model(cfg).to(memory_format=torch.channels_last)
    set_segments(model, shape[0])
    opt = make_optimiser(model, cfg)
    x = torch.randn(cfg.batch_size * shape[0], MODALITY_CHANNELS[cfg.modality], shape[1],
                    shape[1]).contiguous(
        memory_format=torch.channels_last)
    y = torch.randint(0, 10, (cfg.batch_size,))

    def step() -> float:
        t = time.perf_counter()
        with autocast(cfg, torch.device("cpu")):
            logits = model(x).float()
        loss = torch.nn.functional.cross_entropy(logits, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_grad)
        opt.step()
        return time.perf_counter() - t

    step()
    step()
    return statistics.median(step() for _ in range(rounds))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of every variant")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    print(f"torch {torch.__version__}, {args.threads} threads, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    cfg = TrainConfig.profile("quick")
    with tempfile.TemporaryDirectory() as tmp:
        records = write_clips(Path(tmp), args.clips)
        reads: dict[tuple[str, bool], list[float]] = {}
        steps: dict[tuple[int, int], list[float]] = {}
        full, coarse = (cfg.n_segments, cfg.size), cfg.coarse_shape
        for _ in range(args.rounds):
            for modality in MODALITIES:
                for cached in (False, True):
                    reads.setdefault((modality, cached), []).append(
                        read_seconds(records, modality, cached))
            for shape in (full, coarse):
                steps.setdefault(shape, []).append(step_seconds(shape, 5))
    med = {k: statistics.median(v) for k, v in reads.items()}
    for modality in MODALITIES:
        plain, cached = med[(modality, False)], med[(modality, True)]
        print(f"read a training clip, {modality:9s}: decoded {plain * 1e3:5.1f} ms, cached "
              f"{cached * 1e3:5.1f} ms, ratio {cached / plain:.2f}")
    s_full, s_coarse = statistics.median(steps[full]), statistics.median(steps[coarse])
    print(f"training step, batch {cfg.batch_size}: {full[0]} x {full[1]} px {s_full * 1e3:.0f} ms, "
          f"{coarse[0]} x {coarse[1]} px {s_coarse * 1e3:.0f} ms, ratio {s_coarse / s_full:.2f}")
    clip = med[(cfg.modality, True)]
    share = cfg.batch_size * clip / (cfg.batch_size * clip + s_full)
    print(f"cached {cfg.modality} reading is {share:.0%} of a full-shape step (decoded: "
          f"{cfg.batch_size * med[(cfg.modality, False)] / s_full:.0%} of the step time)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
