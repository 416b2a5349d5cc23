"""Speed and memory of the whole video-understanding chain against plain decoding, side by side.

Each stage is a named function over one video that runs the chain up to and including that
step; the stages run in alternating repetitions so that machine load affects all of them alike.
Printed per stage: the median seconds for all videos, the ratio to plain decoding, the speed
against real time (video seconds per processing second) and the added cost of the step.

The chain after keyframes (issue 5's speed goal: <= 3x decode, >= 10x real time, peak RSS
<= 1 GiB on a 10-minute video) is the per-batch asset chain in one process: the reduced clip
F~ is kept as JPEG (as ``downsampled_clips`` stores it) while keyframes are scored in the same
pass, then hand-object detection on the keyframes (the default backend of ``HOIParams``), object
selection, naming with the committed namer (``data/models/namer_quick``), TSM (the quick
profile's network: EfficientNet-Lite0, 112 px, 8 segments, rgb_diff) on 8 frames of F~, and the
fused command (Eq. 3). TSM runs with the profile's initial weights: its speed does not depend
on them.

``--long-minutes 10`` writes a 10-minute video and reports the peak RSS of plain decoding and of
the whole chain on it, each measured in a fresh subprocess. Rendering 18000 demonstration
frames would take too long, so that video is a concatenation: the frames of one rendered
demonstration (the first video of ``--videos``, else a generated one) written again and again,
alternately forward and backward so the motion has no jump.

    python benchmarks/video_chain.py                    # 4 generated 640x480 30 fps videos
    python benchmarks/video_chain.py --videos DIR       # the videos of a batch folder
    python benchmarks/video_chain.py --videos DIR --long-minutes 10
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.defs.object_backends import HOIParams, make_detector
from h2r_pipeline.video_understanding.language.algorithm1 import fuse_steps
from h2r_pipeline.video_understanding.objects import interacted_objects as ioum
from h2r_pipeline.video_understanding.objects.object_selection import (
    SelectionConfig,
    select_objects,
)
from h2r_pipeline.video_understanding.video.frames import DownsampleConfig, downsample_video
from h2r_pipeline.video_understanding.video.keyframes import KeyframeConfig, extract_keyframes
from h2r_pipeline.video_understanding.video.video_io import (
    VIDEO_EXTENSIONS,
    VideoInfo,
    iter_frames,
    probe_video,
    write_video,
)

REPO = Path(__file__).resolve().parents[1]
NAMER = REPO / "data" / "models" / "namer_quick" / "model.pt"
JPEG_QUALITY = 90  # as clips.JPEG_QUALITY: the quality downsampled_clips stores F~ at


@dataclass(frozen=True)
class Stage:
    """One measured step: ``run(path, info)`` processes a whole video and returns a count."""

    name: str
    run: Callable[[Path, VideoInfo], int]


@dataclass
class ChainModels:
    """What the chain after keyframes needs, loaded once: the namer and a quick-profile TSM."""

    namer: object
    tsm: object
    tsm_config: object
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    #: the hand-object detector: the batches' default backend (HOIParams)
    detector: object = field(default_factory=lambda: make_detector(HOIParams()))

    @classmethod
    def load(cls, namer_path: Path = NAMER, seed: int = 0,
             torch_threads: int | None = 1, detector: str = "") -> ChainModels:
        """``torch_threads`` None keeps the quick profile's; 1 by default, since on a 2-core
        machine shared with other jobs a second OpenMP thread spins and runs ~10x slower."""
        import torch

        from h2r_pipeline.video_understanding.actions import tsm_config as aum
        from h2r_pipeline.video_understanding.objects.object_naming import AttributeNamer

        torch.manual_seed(seed)
        cfg = aum.TrainConfig.profile("quick")
        threads = torch_threads or cfg.num_threads
        if threads:
            torch.set_num_threads(threads)
        model = aum.build_model(cfg).eval()  # the timing does not depend on the weights
        if cfg.channels_last:
            model = model.to(memory_format=torch.channels_last)
        return cls(AttributeNamer.load(namer_path), model, cfg,
                   detector=make_detector(HOIParams(backend=detector or HOIParams().backend)))


#: how far ``run_chain`` goes, in pipeline order
CHAIN_STEPS = ("clip+keyframes", "hand-object detection", "object selection", "object naming",
               "TSM + command")


def _encode(frame: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("could not encode a frame as JPEG")
    return buf


def _decode(buf: np.ndarray) -> np.ndarray:
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


class _RGBFrames:
    """RGB view of lazily decoded BGR frames: only the frames indexed are decoded."""

    def __init__(self, frames: ioum.LazyFrames):
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> np.ndarray:
        return cv2.cvtColor(self.frames[i], cv2.COLOR_BGR2RGB)


def tsm_probabilities(models: ChainModels, frames: ioum.LazyFrames) -> np.ndarray:
    """Action probabilities of one clip: the input ``predict`` builds (``aum.clip_input``), bf16
    where ``predict`` uses it (a CPU with native bf16); only the sampled frames are decoded."""
    import torch

    from h2r_pipeline.video_understanding.actions import tsm_inference as aum

    cfg = models.tsm_config
    rgb = _RGBFrames(frames)
    t = aum.clip_input(rgb, cfg)
    if cfg.channels_last:
        t = t.contiguous(memory_format=torch.channels_last)
    from h2r_pipeline.video_understanding.actions.tsm_config import autocast

    with torch.no_grad(), autocast(cfg, torch.device("cpu")):
        logits = models.tsm(t).float()
    return torch.softmax(logits, dim=1)[0].numpy()


def run_chain(path: Path, info: VideoInfo, down: DownsampleConfig, keys: KeyframeConfig,
              models: ChainModels, upto: str = CHAIN_STEPS[-1]) -> int:
    """The understanding chain of one video up to step ``upto``, decoding the video once.

    The clip F~ is held as JPEG bytes (70 MB for the 10-minute benchmark video, not 4 GB of
    pixels) and decoded again only where a step reads it: 15 background frames, the keyframes
    and 8 TSM frames.
    """
    step = CHAIN_STEPS.index(upto)
    jpegs: list[np.ndarray] = []
    indices: list[int] = []

    def kept():
        for index, ts, frame in downsample_video(path, info.fps, down):
            jpegs.append(_encode(frame))
            indices.append(int(index))
            yield index, ts, frame

    keyframes = extract_keyframes(kept(), keys)
    if step == 0:
        return len(keyframes)
    clip = ioum.LazyFrames(jpegs, _decode)
    positions = [k.position for k in keyframes]
    dets = ioum.detect_interactions(models.detector, clip, indices, positions)
    if step == 1:
        return sum(len(d.hands) + len(d.objects) for d in dets)
    selected = select_objects([clip[p] for p in positions], dets, models.selection)
    if step == 2:
        return len(selected)
    names = ioum.name_selected(models.namer, selected, 3)
    if step == 3:
        return len(names)
    probs = tsm_probabilities(models, clip)
    command = fuse_steps(probs, names, any(d.hands for d in dets))
    return len(command.command)


def build_stages(down: DownsampleConfig, keys: KeyframeConfig,
                 models: ChainModels | None = None) -> list[Stage]:
    """The stages in pipeline order; the first is the baseline every ratio refers to. Without
    ``models`` only the first three (no model involved)."""

    def decode(path: Path, info: VideoInfo) -> int:
        return sum(1 for _ in iter_frames(path))

    def decode_downsample(path: Path, info: VideoInfo) -> int:
        return sum(1 for _ in downsample_video(path, info.fps, down))

    def decode_downsample_keyframes(path: Path, info: VideoInfo) -> int:
        return len(extract_keyframes(downsample_video(path, info.fps, down), keys))

    stages = [
        Stage("decode", decode),
        Stage("decode+downsample", decode_downsample),
        Stage("decode+downsample+keyframes", decode_downsample_keyframes),
    ]
    if models is not None:
        stages += [Stage(f"+{name}", partial(run_chain, down=down, keys=keys, models=models,
                                            upto=name)) for name in CHAIN_STEPS]
    return stages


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


def concatenated_video(source: Path, out: Path, minutes: float, fps: float) -> Path:
    """A ``minutes``-long video made of ``source``'s frames written again and again, forward
    then backward (a rendered demonstration is seconds long; rendering 10 minutes would take
    longer than the benchmark)."""
    frames = [f for _, _, f in iter_frames(source)]
    if not frames:
        raise ValueError(f"{source}: no frames to concatenate")
    loop = frames + frames[-2:0:-1] if len(frames) > 2 else frames
    total = int(round(minutes * 60 * fps))
    write_video(out, (loop[i % len(loop)] for i in range(total)), fps)
    return out


def _child(stage: str, path: Path, target_fps: float, torch_threads: int,
           detector: str = "") -> int:
    """Run one stage on one video in this (fresh) process; print seconds and peak RSS as JSON."""
    info = probe_video(path)
    down, keys = DownsampleConfig(target_fps=target_fps), KeyframeConfig()
    # start-up off the clock
    models = None if stage == "decode" else ChainModels.load(torch_threads=torch_threads,
                                                             detector=detector)
    loaded = peak_rss_mib()
    t0 = time.perf_counter()
    if models is None:
        result = sum(1 for _ in iter_frames(path))
    else:
        result = run_chain(path, info, down, keys, models)
    seconds = time.perf_counter() - t0
    print(json.dumps({"stage": stage, "seconds": seconds, "peak_rss_mib": peak_rss_mib(),
                      "loaded_rss_mib": loaded, "result": result}))
    return 0


def peak_rss_mib() -> float:
    """This process's peak resident memory. Linux's VmHWM belongs to the address space made at
    exec; ``ru_maxrss`` would also count the parent's pages a forked child shared before exec."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def long_video_report(source: Path, minutes: float, fps: float, target_fps: float,
                      repeat: int, folder: Path, torch_threads: int = 1,
                      detector: str = "") -> None:
    """Peak RSS and time of plain decoding and of the whole chain on a long video, each in a
    fresh subprocess (so the two numbers are separate), alternating ``repeat`` times."""
    t0 = time.perf_counter()
    path = concatenated_video(source, folder / f"long_{minutes:g}min.mp4", minutes, fps)
    info = probe_video(path)
    print(f"\nlong video: {info.frame_count} frames ({info.duration_s / 60:.1f} min, "
          f"{info.width}x{info.height}@{info.fps:g}), a concatenation of {source.name}, "
          f"written in {time.perf_counter() - t0:.0f} s")
    runs: dict[str, list[dict]] = {"decode": [], "chain": []}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])}
    for _ in range(repeat):
        for stage in runs:
            out = subprocess.run([sys.executable, __file__, "--child", stage, str(path),
                                  "--target-fps", str(target_fps),
                                  "--torch-threads", str(torch_threads),
                                  "--detector", detector],
                                 check=True, env=env, capture_output=True, text=True)
            runs[stage].append(json.loads(out.stdout.strip().splitlines()[-1]))
    base = statistics.median(r["seconds"] for r in runs["decode"])
    print(f"{'fresh process':<16}{'seconds':>9}{'x decode':>10}{'x real time':>13}"
          f"{'peak RSS MiB':>14}{'at start MiB':>14}")
    for stage, rs in runs.items():
        sec = statistics.median(r["seconds"] for r in rs)
        rss = max(r["peak_rss_mib"] for r in rs)
        start = max(r["loaded_rss_mib"] for r in rs)
        print(f"{stage:<16}{sec:>9.2f}{sec / base:>10.2f}{info.duration_s / sec:>13.1f}"
              f"{rss:>14.0f}{start:>14.0f}")
    from h2r_pipeline.defs.object_backends import resolve_backend

    backend = resolve_backend(detector or HOIParams().backend)
    print(f"(chain: F~ held as JPEG, {backend} HOI, committed namer, TSM of the quick profile 112 px x 8 "
          "with an untrained head, fused command. 'at start': peak RSS once imports and models "
          "are loaded, before the video is opened)")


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
    ap.add_argument("--detector", default="", help="HOI backend (default: HOIParams')")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch threads for the namer and TSM (0: the quick profile's)")
    ap.add_argument("--no-models", action="store_true",
                    help="only decode, downsample and keyframes (no namer, no TSM)")
    ap.add_argument("--long-minutes", type=float, default=0.0,
                    help="also measure peak RSS and time on a video this long (a concatenation)")
    ap.add_argument("--long-repeat", type=int, default=1,
                    help="alternating fresh-process runs on the long video")
    ap.add_argument("--long-only", action="store_true", help="skip the short-video table")
    ap.add_argument("--child", nargs=2, metavar=("STAGE", "VIDEO"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    if args.child:
        return _child(args.child[0], Path(args.child[1]), args.target_fps, args.torch_threads,
                      args.detector)

    with tempfile.TemporaryDirectory(prefix="h2r_bench_") as tmp:
        if args.videos:
            paths = sorted(p for p in args.videos.iterdir() if p.suffix.lower() in VIDEO_EXTENSIONS)
            if not paths:
                print(f"{args.videos}: no videos ({' '.join(VIDEO_EXTENSIONS)})", file=sys.stderr)
                return 2
        else:
            paths = make_videos(Path(tmp), args.count, args.seconds, args.width, args.height,
                                args.fps, args.seed)
        if not args.long_only:
            short_video_report(paths, args)
        if args.long_minutes > 0:
            long_video_report(paths[0], args.long_minutes, args.fps, args.target_fps,
                              args.long_repeat, Path(tmp), args.torch_threads, args.detector)
    return 0


def short_video_report(paths: list[Path], args: argparse.Namespace) -> None:
    """The per-stage table on the given videos, stages alternating."""
    videos = [(p, probe_video(p)) for p in paths]
    models = None if args.no_models else ChainModels.load(seed=args.seed,
                                                          torch_threads=args.torch_threads,
                                                          detector=args.detector)
    stages = build_stages(DownsampleConfig(target_fps=args.target_fps), KeyframeConfig(), models)
    measure(stages, videos[:1], 1)  # warm-up: codec, torch and cache start-up off the clock
    times = measure(stages, videos, args.repeat)
    video_s = sum(info.duration_s for _, info in videos)
    frames = sum(info.frame_count for _, info in videos)
    sizes = sorted({f"{i.width}x{i.height}@{i.fps:g}" for _, i in videos})
    print(f"{len(videos)} videos, {frames} frames, {video_s:.1f} s of video ({', '.join(sizes)}); "
          f"median of {args.repeat} alternating repetitions; cv2 threads {cv2.getNumThreads()}"
          + ("" if models is None else f"; torch threads {args.torch_threads or 'profile'}; "
             f"TSM ({models.tsm_config.modality} input), untrained head (timing only)"))
    base = statistics.median(times[stages[0].name])
    print(f"{'stage':<32}{'seconds':>9}{'x decode':>10}{'x real time':>13}{'frames/s':>10}"
          f"{'step s':>9}")
    previous = None
    for stage in stages:
        sec = statistics.median(times[stage.name])
        step = "" if previous is None else f"{sec - previous:>9.3f}"
        print(f"{stage.name:<32}{sec:>9.3f}{sec / base:>10.2f}{video_s / sec:>13.1f}"
              f"{frames / sec:>10.0f}{step}")
        previous = sec
    print("(+ stages: the whole chain up to that step, F~ kept as JPEG; 'step s': added time "
          "against the row above)")


if __name__ == "__main__":
    raise SystemExit(main())
