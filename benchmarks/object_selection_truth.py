"""Does the object selection pick the manipulated object and its target? Checked against the
per-frame truth of a rendered batch.

For every video of a batch written by ``h2r synth`` (``annotations.csv`` and
``frame_truth.parquet``), runs frame-rate reduction, keyframes, the hand-object detector and
the object selection as the chain does, then compares each selected box with the true boxes of
its keyframe. It prints, per role, the share of videos whose selected box is on the right
object (IoU >= 0.3 with the manipulated object, or with the target), and what the other
selections were on: another scene object (``distractor``), the other role's object, nothing
of the scene (a sleeve, a shadow) or no selection at all (``missing``). It also prints how
often the detector found the manipulated object in a keyframe, and how often some track holds
it (the best any role rule could do). No names, no TSM: seconds for 120 small videos.

    .venv/bin/python benchmarks/object_selection_truth.py data/raw/BATCH --detector classical
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from h2r_pipeline.defs.object_backends import HOIParams, make_detector
from h2r_pipeline.video_understanding.hoi.detection import box_iou
from h2r_pipeline.video_understanding.objects import interacted_objects as ioum
from h2r_pipeline.video_understanding.objects.object_selection import select_objects, track_objects
from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes

#: the truth role each selected role should land on
TRUTH_ROLE = {"pickable": "manipulated", "placeable": "target"}
#: IoU from which a selected box is on a true object (boxes of small renders are a few pixels)
HIT_IOU = 0.3


def truth_box(rows: pd.DataFrame) -> tuple[float, float, float, float]:
    r = rows.iloc[0]
    return float(r.x1), float(r.y1), float(r.x2), float(r.y2)


def landed_on(box, objects: pd.DataFrame) -> tuple[str, float]:
    """The truth role of the object a box overlaps most, and that IoU ("nothing" below 0.1)."""
    best, role = 0.0, "nothing"
    for r in objects.itertuples():
        v = box_iou(box, (r.x1, r.y1, r.x2, r.y2))
        if v > best:
            best, role = v, str(r.role)
    return (role if best >= 0.1 else "nothing"), best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("batch", type=Path, help="a folder written by h2r synth")
    ap.add_argument("--detector", default="classical",
                    help="HOI backend: classical (made for renders), landmarks")
    ap.add_argument("--videos", type=int, default=0, help="only the first N videos (0: all)")
    args = ap.parse_args(argv)
    ann = pd.read_csv(args.batch / "annotations.csv")
    truth = pd.read_parquet(args.batch / "frame_truth.parquet")
    truth = truth[truth["visible"].astype(bool) & (truth["kind"] != "hand")]
    if args.videos:
        ann = ann.head(args.videos)
    t0 = time.time()
    # one detector for the batch: detect_interactions refits its clip model on every clip
    detector = make_detector(HOIParams(backend=args.detector))
    landed = {role: Counter() for role in TRUTH_ROLE}
    hits = {role: [] for role in TRUTH_ROLE}
    found, in_track = [], []
    for v in ann.itertuples():
        frames, indices, positions = clip_with_keyframes(args.batch / v.file)
        dets = ioum.detect_interactions(detector, frames, indices, positions)
        selected = {s.role: s for s in select_objects([frames[p] for p in positions], dets)}
        mine = truth[truth["video_id"] == v.video_id]
        for role, want in TRUTH_ROLE.items():
            if role == "placeable" and not isinstance(v.target, str):
                continue  # the action has no target
            s = selected.get(role)
            if s is None:
                landed[role]["missing"] += 1
                hits[role].append(False)
                continue
            on, iou = landed_on(s.box, mine[mine["frame_index"] == s.frame_index])
            landed[role][on] += 1
            hits[role].append(on == want and iou >= HIT_IOU)
        manipulated = mine[mine["role"] == "manipulated"]
        for d in dets:
            m = manipulated[manipulated["frame_index"] == d.frame_index]
            if len(m):
                found.append(any(box_iou(o.box, truth_box(m)) >= 0.5 for o in d.objects))
        held = False
        for t in track_objects(dets):
            for fi, box in zip(t.frame_indices, t.boxes, strict=True):
                m = manipulated[manipulated["frame_index"] == fi]
                held |= bool(len(m)) and box_iou(box, truth_box(m)) >= HIT_IOU
        in_track.append(held)
    print(f"{len(ann)} videos of {args.batch}, detector {args.detector}, {time.time() - t0:.0f} s")
    for role, want in TRUTH_ROLE.items():
        n = len(hits[role])
        print(f"{role}: on the {want} object in {np.mean(hits[role]):.3f} of {n} videos; "
              f"landed on {dict(landed[role].most_common())}")
    print(f"manipulated object detected (IoU >= 0.5) in {np.mean(found):.3f} of "
          f"{len(found)} keyframes where it is visible; in some track in "
          f"{np.mean(in_track):.3f} of the videos")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
