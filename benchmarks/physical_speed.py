"""Speed and peak memory of the recorded-footage path (the physical chain), per stage, against
real time and against plain decoding, for the hand-tracking schedules side by side.

The issue's goal: the chain >= 10x real time on 640x480 30 fps video at <= 1.5 GiB peak RSS.
Each given clip is rewritten at 640x480 (its frame rate kept, 30 fps for the footage this is
meant for) into a temporary folder, then each (clip, schedule) runs in a fresh subprocess that
reports its own stage times and peak RSS:

* ``decode``: reading every frame of the video and nothing else (the floor);
* ``F~``: decoding, downsampling to F~ and keyframe scoring (``clip_with_keyframes``);
* ``hands``: hand tracking over F~ (``exhaustive``: palms and tiles in every frame, as before;
  ``scheduled``: :class:`~h2r_pipeline.video_understanding.hoi.hands.TrackingSchedule`;
  ``handtrack-frames`` / ``-clips``: scheduled, with the handtrack boxes where the palm model
  finds no hand, on each search frame / only in a clip without any palm hand);
* ``facts+names``: the physical facts, the decision and the open-vocabulary naming.

Model loading is timed apart (once per process, not per clip). Printed per schedule: the sum of
each stage over the clips, video seconds per processing second (``x real time``), the ratio of
the chain to plain decoding, the palm / landmark model runs, and the largest peak RSS. The
machine is shared: run both schedules in one call, so the load affects them alike, and read the
ratios side by side rather than the absolute seconds.

    python benchmarks/physical_speed.py CLIP.mp4 [CLIP2.mp4 ...]
    python benchmarks/physical_speed.py ../shared/real-dev/clips/whirl_*.mp4 --schedules scheduled
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

SCHEDULES = ("exhaustive", "scheduled")
#: ``handtrack-frames`` / ``handtrack-clips``: scheduled tracking with the second hand source
#: (``HandLandmarkerConfig.handtrack`` ``frames`` / ``clips``); not run unless named
CHOICES = (*SCHEDULES, "handtrack-frames", "handtrack-clips")


def rewrite_640(src: Path, dst: Path) -> tuple[float, int]:
    """``src`` resized to 640x480 into ``dst`` (mp4v); returns (fps, frames)."""
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise SystemExit(f"{src}: cannot be opened as a video")
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    out = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*"mp4v"), fps, (640, 480))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.write(cv2.resize(frame, (640, 480), interpolation=cv2.INTER_AREA))
        n += 1
    out.release()
    if n == 0:
        raise SystemExit(f"{src}: no frames could be decoded")
    return fps, n


def child(video: Path, schedule: str) -> dict:
    """One clip through the physical chain in this process: stage seconds and peak RSS."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    from h2r_pipeline.video_understanding.actions.physical_interaction import physical_command
    from h2r_pipeline.video_understanding.hoi.hands import (
        HandLandmarker,
        HandLandmarkerConfig,
        TrackingSchedule,
    )
    from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer
    from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes

    torch.set_num_threads(1)
    t = time.perf_counter()
    landmarker = HandLandmarker(HandLandmarkerConfig(tiles=True,
                                                     handtrack=schedule.partition("-")[2] or "off"))
    namer = PretrainedNamer.load_default(open_weight=1.0)
    load_s = time.perf_counter() - t

    t = time.perf_counter()
    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    decode_s = time.perf_counter() - t
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    cap.release()

    t = time.perf_counter()
    frames, _, _ = clip_with_keyframes(video)
    f_s = time.perf_counter() - t

    t = time.perf_counter()
    sched = None if schedule == "exhaustive" else TrackingSchedule()
    hands = landmarker.track(frames, sched)
    hands_s = time.perf_counter() - t
    runs = dict(landmarker.model_runs)

    class Given:
        def track(self, _frames, _schedule=None):
            return hands

    t = time.perf_counter()
    r = physical_command(frames, Given(), namer)
    rest_s = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB -> MiB
    return {"video_s": n / fps, "load_s": load_s, "decode_s": decode_s, "F~_s": f_s,
            "hands_s": hands_s, "rest_s": rest_s, "frames": len(frames), "runs": runs,
            "hand_frames": sum(bool(h) for h in hands), "command": r.command,
            "peak_mib": peak}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("videos", nargs="*", type=Path)
    ap.add_argument("--schedules", nargs="+", default=list(SCHEDULES), choices=CHOICES)
    ap.add_argument("--child", nargs=2, metavar=("VIDEO", "SCHEDULE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(child(Path(args.child[0]), args.child[1])), flush=True)
        return 0
    if not args.videos:
        ap.error("give at least one video")
    rows: dict[str, list[dict]] = {s: [] for s in args.schedules}
    with tempfile.TemporaryDirectory() as tmp:
        for src in args.videos:
            dst = Path(tmp) / f"{src.stem}_640x480.mp4"
            fps, n = rewrite_640(src, dst)
            for s in args.schedules:
                res = subprocess.run([sys.executable, __file__, "--child", str(dst), s],
                                     capture_output=True, text=True, check=False)
                line = next((ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")),
                            None)
                if res.returncode != 0 or line is None:
                    raise SystemExit(f"{src} ({s}) failed:\n{res.stderr[-2000:]}")
                r = json.loads(line[len("RESULT "):])
                rows[s].append(r)
                chain = r["F~_s"] + r["hands_s"] + r["rest_s"]
                print(f"{src.name} [{s}]: {r['video_s']:.1f} s video ({n} frames, {fps:.0f} fps)"
                      f", F~ {r['frames']} frames; decode {r['decode_s']:.2f} s, F~ "
                      f"{r['F~_s']:.2f} s, hands {r['hands_s']:.2f} s, facts+names "
                      f"{r['rest_s']:.2f} s -> {r['video_s'] / chain:.1f}x real time; hands in "
                      f"{r['hand_frames']} frames; runs {r['runs']}; peak "
                      f"{r['peak_mib']:.0f} MiB; {r['command']!r}", flush=True)
    print()
    print(f"{'schedule':<11} {'video s':>8} {'decode':>7} {'F~':>6} {'hands':>6} "
          f"{'facts+names':>11} {'x real time':>11} {'x decode':>8} {'palm runs':>9} "
          f"{'lm runs':>7} {'ht runs':>7} {'peak MiB':>8}")
    for s, rs in rows.items():
        video = sum(r["video_s"] for r in rs)
        dec = sum(r["decode_s"] for r in rs)
        f_s = sum(r["F~_s"] for r in rs)
        h_s = sum(r["hands_s"] for r in rs)
        rest = sum(r["rest_s"] for r in rs)
        chain = f_s + h_s + rest
        palm = sum(r["runs"]["palm"] for r in rs)
        lm = sum(r["runs"]["landmark"] for r in rs)
        ht = sum(r["runs"].get("handtrack", 0) for r in rs)
        print(f"{s:<11} {video:>8.1f} {dec:>7.2f} {f_s:>6.2f} {h_s:>6.2f} {rest:>11.2f} "
              f"{video / chain:>11.2f} {chain / dec:>8.2f} {palm!s:>9} {lm!s:>7} {ht!s:>7} "
              f"{max(r['peak_mib'] for r in rs):>8.0f}")
    print(f"(model loading, once a process: {rs[0]['load_s']:.1f} s, not counted; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
