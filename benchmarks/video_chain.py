"""Speed of the first video stages against plain decoding, measured side by side in one run.

Each stage is a named function over one video; the stages run in alternating repetitions so
that machine load affects all of them alike. Printed per stage: the median seconds for all
videos, the ratio to plain decoding, and the speed against real time (video seconds per
processing second). Extend ``build_stages`` with later stages (hand-object detection, TSM).

    python benchmarks/video_chain.py                  # 4 generated 640x480 30 fps videos
    python benchmarks/video_chain.py --videos DIR     # the videos of a batch folder
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.video_understanding.frames import DownsampleConfig, downsample
from h2r_pipeline.video_understanding.keyframes import KeyframeConfig, extract_keyframes
from h2r_pipeline.video_understanding.video_io import (
    VIDEO_EXTENSIONS,
    VideoInfo,
    iter_frames,
    probe_video,
    write_video,
)


@dataclass(frozen=True)
class Stage:
    """One measured step: ``run(path, info)`` processes a whole video and returns a count."""

    name: str
    run: Callable[[Path, VideoInfo], int]


def build_stages(down: DownsampleConfig, keys: KeyframeConfig) -> list[Stage]:
    """The stages in pipeline order; the first is the baseline every ratio refers to."""

    def decode(path: Path, info: VideoInfo) -> int:
        return sum(1 for _ in iter_frames(path))

    def decode_downsample(path: Path, info: VideoInfo) -> int:
        return sum(1 for _ in downsample(iter_frames(path), info.fps, down))

    def decode_downsample_keyframes(path: Path, info: VideoInfo) -> int:
        return len(extract_keyframes(downsample(iter_frames(path), info.fps, down), keys))

    return [
        Stage("decode", decode),
        Stage("decode+downsample", decode_downsample),
        Stage("decode+downsample+keyframes", decode_downsample_keyframes),
    ]


def make_videos(folder: Path, count: int, seconds: float, width: int, height: int,
                fps: float, seed: int) -> list[Path]:
    """Moving-shape demonstrations: a textured table, a 'hand' that reaches, lifts and places a
    block, and sensor noise, so that codecs and frame differences behave like camera video."""
    rng = np.random.default_rng(seed)
    paths = []
    n = int(round(seconds * fps))
    for v in range(count):
        table = rng.integers(90, 160, (height // 8, width // 8, 3), dtype=np.uint8)
        table = cv2.resize(table, (width, height), interpolation=cv2.INTER_LINEAR)
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        start = np.array([width * 0.25, height * 0.7])
        goal = np.array([width * 0.7, height * 0.6])

        def frames(table=table, colour=colour, start=start, goal=goal):
            for i in range(n):
                t = i / max(n - 1, 1)
                f = table.copy()
                # the block rests, is carried along an arc in the middle half, then rests again
                u = min(max((t - 0.25) / 0.5, 0.0), 1.0)
                block = start + (goal - start) * u - np.array([0, 80 * np.sin(np.pi * u)])
                bx, by = block.astype(int)
                cv2.rectangle(f, (bx - 25, by - 25), (bx + 25, by + 25), colour, -1)
                hand = block + np.array([0, -40]) if 0.2 < t < 0.8 else np.array([width * 0.9, 60])
                cv2.circle(f, tuple(int(c) for c in hand), 35, (120, 160, 220), -1)
                noise = rng.integers(-3, 4, f.shape, dtype=np.int16)
                yield np.clip(f.astype(np.int16) + noise, 0, 255).astype(np.uint8)

        path = folder / f"bench_{v:02d}.mp4"
        write_video(path, frames(), fps)
        paths.append(path)
    return paths


def measure(stages: list[Stage], videos: list[tuple[Path, VideoInfo]],
            repeat: int) -> dict[str, list[float]]:
    """Seconds per repetition for each stage over all videos, stages alternating."""
    times: dict[str, list[float]] = {s.name: [] for s in stages}
    for _ in range(repeat):
        for stage in stages:
            t0 = time.perf_counter()
            for path, info in videos:
                stage.run(path, info)
            times[stage.name].append(time.perf_counter() - t0)
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--videos", type=Path, help="folder of videos (default: generate some)")
    ap.add_argument("--count", type=int, default=4, help="videos to generate")
    ap.add_argument("--seconds", type=float, default=4.0, help="length of generated videos")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=3, help="alternating repetitions per stage")
    ap.add_argument("--target-fps", type=float, default=DownsampleConfig().target_fps)
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: as is)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    with tempfile.TemporaryDirectory(prefix="h2r_bench_") as tmp:
        if args.videos:
            paths = sorted(p for p in args.videos.iterdir() if p.suffix.lower() in VIDEO_EXTENSIONS)
            if not paths:
                print(f"{args.videos}: no videos ({' '.join(VIDEO_EXTENSIONS)})", file=sys.stderr)
                return 2
        else:
            paths = make_videos(Path(tmp), args.count, args.seconds, args.width, args.height,
                                args.fps, args.seed)
        videos = [(p, probe_video(p)) for p in paths]
        stages = build_stages(DownsampleConfig(target_fps=args.target_fps), KeyframeConfig())
        measure(stages, videos[:1], 1)  # warm-up: codec and cache start-up off the clock
        times = measure(stages, videos, args.repeat)

    video_s = sum(info.duration_s for _, info in videos)
    frames = sum(info.frame_count for _, info in videos)
    sizes = sorted({f"{i.width}x{i.height}@{i.fps:g}" for _, i in videos})
    print(f"{len(videos)} videos, {frames} frames, {video_s:.1f} s of video ({', '.join(sizes)}); "
          f"median of {args.repeat} alternating repetitions; cv2 threads {cv2.getNumThreads()}")
    base = statistics.median(times[stages[0].name])
    print(f"{'stage':<32}{'seconds':>9}{'x decode':>10}{'x real time':>13}{'frames/s':>10}")
    for stage in stages:
        sec = statistics.median(times[stage.name])
        print(f"{stage.name:<32}{sec:>9.3f}{sec / base:>10.2f}{video_s / sec:>13.1f}"
              f"{frames / sec:>10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
