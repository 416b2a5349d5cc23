"""How often the chain's pretrained hand path finds the rendered hand, against the renders' truth.

Renders a synthetic batch (or reads one with ``--batch``), makes F~ and its keyframes as the
chain does (``clip_with_keyframes``), and runs the landmark detector's hand models with the
chain's settings (``LandmarkHOIConfig().hands``: MediaPipe palm detection with square tiles,
hand landmarks) on every keyframe whose ground truth shows the hand. A keyframe counts as found
when a detected hand's box lies at least half inside the truth box of the hand body (hand and
sleeve). Also printed: the same share over all frames of F~ with the hands tracked between
frames (``HandLandmarker.track``, what the physical action path runs), per skin tone, and a
contact sheet of keyframes (``--sheet``) with the found hands drawn, to judge by eye.

    python benchmarks/rendered_hand_detection.py --videos 12 --seed 5 --sheet /tmp/hands.png
    python benchmarks/rendered_hand_detection.py --batch data/raw/sample
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from h2r_pipeline.video_understanding.hoi.hands import Hand, HandLandmarker, draw_hands  # noqa: E402
from h2r_pipeline.video_understanding.hoi.landmarks import LandmarkHOIConfig  # noqa: E402
from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes  # noqa: E402


def hand_found(hands: list[Hand], truth: tuple[float, float, float, float],
               inside: float = 0.5) -> bool:
    """Whether a detected hand's box lies at least ``inside`` within the truth box."""
    tx1, ty1, tx2, ty2 = truth
    for hand in hands:
        x1, y1, x2, y2 = hand.box(0.0)
        area = max(x2 - x1, 1e-6) * max(y2 - y1, 1e-6)
        ix = max(0.0, min(x2, tx2) - max(x1, tx1))
        iy = max(0.0, min(y2, ty2) - max(y1, ty1))
        if ix * iy / area >= inside:
            return True
    return False


def measure(batch: Path, sheet: Path | None, track: bool) -> pd.DataFrame:
    """One row per (video, frame of F~): keyframe or not, truth visible, found (single frame),
    found (tracked)."""
    truth = pd.read_parquet(batch / "frame_truth.parquet")
    truth = truth[truth["kind"] == "hand"].set_index(["video_id", "frame_index"])
    ann = pd.read_csv(batch / "annotations.csv")
    landmarker = HandLandmarker(LandmarkHOIConfig().hands)
    rows, tiles = [], []
    for _, a in ann.iterrows():
        frames, indices, keys = clip_with_keyframes(batch / a["file"])
        tracked = landmarker.track(frames) if track else None
        keyset = set(keys)
        for pos, (frame, fi) in enumerate(zip(frames, indices, strict=True)):
            t = truth.loc[(a["video_id"], fi)]
            visible = bool(t["visible"])
            box = (t["x1"], t["y1"], t["x2"], t["y2"])
            is_key = pos in keyset
            single = landmarker(frame) if is_key else []
            rows.append({"video_id": a["video_id"], "action": a["action"], "position": pos,
                         "keyframe": is_key, "visible": visible,
                         "found": visible and is_key and hand_found(single, box),
                         "found_tracked": bool(visible and tracked is not None
                                               and hand_found(tracked[pos], box))})
            if is_key and visible and sheet is not None and len(tiles) < 48:
                img = draw_hands(frame, single)
                cv2.rectangle(img, (int(box[0]), int(box[1])), (int(box[2]) - 1, int(box[3]) - 1),
                              (255, 255, 0), 1)
                ok = rows[-1]["found"]
                cv2.putText(img, "found" if ok else "missed", (8, 24), cv2.FONT_HERSHEY_SIMPLEX,
                            0.8, (0, 200, 0) if ok else (0, 0, 255), 2)
                tiles.append(cv2.resize(img, (320, 240)))
    if sheet is not None and tiles:
        while len(tiles) % 6:
            tiles.append(np.zeros_like(tiles[0]))
        grid = np.vstack([np.hstack(tiles[i:i + 6]) for i in range(0, len(tiles), 6)])
        cv2.imwrite(str(sheet), grid)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=Path, help="an existing rendered batch folder")
    ap.add_argument("--videos", type=int, default=12)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--object-set", default="standard")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--sheet", type=Path, help="write a contact sheet of keyframes here")
    ap.add_argument("--no-track", action="store_true", help="skip the tracked all-frames rate")
    args = ap.parse_args(argv)
    if args.batch is None:
        from h2r_pipeline.synthetic import SynthConfig, generate_batch

        tmp = Path(tempfile.mkdtemp(prefix="h2r_hands_"))
        w, h = (int(v) for v in args.size.split("x"))
        args.batch = tmp / f"hands_{args.seed}"
        generate_batch(args.batch, SynthConfig(n_videos=args.videos, seed=args.seed,
                                               object_set=args.object_set, size=(w, h)))
    df = measure(args.batch, args.sheet, not args.no_track)
    key = df[df["keyframe"] & df["visible"]]
    vis = df[df["visible"]]
    print(f"batch {args.batch}: {df['video_id'].nunique()} videos, {len(df)} frames of F~, "
          f"{int(df['keyframe'].sum())} keyframes, {len(key)} with the hand visible")
    print(f"hand found on keyframes with the hand visible (single frame, the chain's call): "
          f"{key['found'].mean():.3f} ({int(key['found'].sum())}/{len(key)})")
    if not args.no_track:
        print(f"hand found on all frames of F~ with the hand visible, tracked: "
              f"{vis['found_tracked'].mean():.3f} ({int(vis['found_tracked'].sum())}/{len(vis)})")
    per = key.groupby("action")["found"].agg(["mean", "size"]).round(3)
    print(per.to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
