"""Which input the palm model is given, and what it finds: frames with a hand per view, per clip.

For each clip of a folder (F~, as the chain reads it), every frame is given to the palm detector
in several ways, each palm is verified by the landmark model (presence >= ``min_presence``),
and the frames with at least one verified hand are counted per way:

- ``whole``: the frame letterboxed square onto 192 x 192 (the chain's first search);
- ``tiles``: ``whole`` plus the frame's square tiles of the short side (the chain's fallback);
- ``half``: ``tiles`` plus overlapping squares of half the short side (small hands twice as
  large at the model's input);
- ``pad``: the frame with a black border of a quarter of its short side first (hands cut by
  the frame's edge);
- ``rot90`` / ``rot180`` / ``rot270``: ``tiles`` on the frame turned by that many degrees
  (hands pointing down or sideways; the found boxes are turned back).

A count says only that the landmark model accepted something: look at the sheet written per
clip to ``--out`` (every verified hand drawn, magenta box, with the view's name) before calling
a count a hand. On real-dev's five positives without a hand (2026-12-22) every extra frame any
view gave was a false hand (a bottle cap, a book spine, a wall socket).

    python benchmarks/hand_views.py ../shared/real-dev --clips push_bottle touch_book --out /tmp/hv
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.hoi.hands import (
    Hand,
    HandLandmarker,
    HandLandmarkerConfig,
    half_squares,
)

VIEWS = ("whole", "tiles", "half", "pad", "rot90", "rot180", "rot270")
_ROTATIONS = {"rot90": cv2.ROTATE_90_CLOCKWISE, "rot180": cv2.ROTATE_180,
              "rot270": cv2.ROTATE_90_COUNTERCLOCKWISE}


#: corners of the ``half`` view's squares (the chain's ``HandLandmarkerConfig.half_tiles``)
squares = half_squares


def unrotate_points(xy: np.ndarray, view: str, shape: tuple[int, int]) -> np.ndarray:
    """Points (N, 2) found in a frame turned by ``view`` (``rot90``/``rot180``/``rot270``, the
    turns of ``cv2.rotate``) back in the pixels of the unturned ``shape`` = (h, w) frame."""
    h, w = shape
    x, y = xy[:, 0], xy[:, 1]
    if view == "rot90":  # clockwise: (x, y) -> (h - 1 - y, x)
        return np.stack([y, h - 1 - x], axis=1)
    if view == "rot180":
        return np.stack([w - 1 - x, h - 1 - y], axis=1)
    if view == "rot270":  # counter-clockwise: (x, y) -> (y, w - 1 - x)
        return np.stack([w - 1 - y, x], axis=1)
    raise ValueError(f"unknown rotation view {view!r}")


def hands_in_view(lm: HandLandmarker, frame: np.ndarray, view: str) -> list[Hand]:
    """Landmark-verified hands of one BGR frame given to the palm model as ``view``
    (one of :data:`VIEWS`), in the frame's own pixels."""
    h, w = frame.shape[:2]
    if view in _ROTATIONS:
        turned = cv2.rotate(frame, _ROTATIONS[view])
        found = hands_in_view(lm, turned, "tiles")
        for hand in found:
            hand.landmarks[:, :2] = unrotate_points(hand.landmarks[:, :2], view, (h, w))
        return found
    if view == "pad":
        p = min(h, w) // 4
        padded = cv2.copyMakeBorder(frame, p, p, p, p, cv2.BORDER_CONSTANT)
        found = hands_in_view(lm, padded, "whole")
        for hand in found:
            hand.landmarks[:, :2] -= p
        return found
    views = lm._views(frame, whole=True, tiles=view != "whole")
    if view == "half":
        views += lm._half_views(frame)
    elif view not in ("whole", "tiles"):
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    palms = lm._palms_of_views(views)
    return [hand for hand in (lm.landmarks(frame, p) for p in palms) if hand is not None]


def clip_views(lm: HandLandmarker, frames: list[np.ndarray], views=VIEWS
               ) -> tuple[dict[str, str], list[tuple[int, str, Hand]]]:
    """Per view, a string with one digit a frame (hands verified there), and every verified
    hand as (frame, view, hand)."""
    counts, hits = {}, []
    for view in views:
        digits = []
        for t, frame in enumerate(frames):
            found = hands_in_view(lm, frame, view)
            digits.append(str(min(9, len(found))))
            hits += [(t, view, hand) for hand in found]
        counts[view] = "".join(digits)
    return counts, hits


def hits_sheet(frames: list[np.ndarray], hits: list[tuple[int, str, Hand]],
               width: int = 320, most: int = 16) -> np.ndarray | None:
    """The frames of at most ``most`` hits with the hand's box and view name, four a row."""
    tiles = []
    for t, view, hand in hits[:most]:
        im = frames[t].copy()
        x1, y1, x2, y2 = (round(v) for v in hand.box())
        cv2.rectangle(im, (x1, y1), (x2, y2), (255, 0, 255), 2)
        scale = width / im.shape[1]
        im = cv2.resize(im, (width, max(1, round(im.shape[0] * scale))))
        cv2.putText(im, f"{t} {view}", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1)
        tiles.append(im)
    if not tiles:
        return None
    hmax = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, hmax - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in tiles]
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)])


def main(argv: list[str] | None = None) -> int:
    from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path, help="a folder of videos (searched recursively)")
    ap.add_argument("--clips", nargs="*", default=[], help="only clips whose name holds one of these")
    ap.add_argument("--views", nargs="*", default=list(VIEWS), choices=VIEWS)
    ap.add_argument("--min-presence", type=float, default=HandLandmarkerConfig().min_presence)
    ap.add_argument("--out", type=Path, default=Path("/tmp/hand_views"))
    args = ap.parse_args(argv)
    paths = sorted(p for p in args.folder.rglob("*")
                   if p.suffix.lower() in (".mp4", ".avi", ".webm", ".mov", ".mkv")
                   and (not args.clips or any(c in p.stem for c in args.clips)))
    if not paths:
        raise SystemExit(f"{args.folder}: no videos (matching {args.clips})")
    lm = HandLandmarker(HandLandmarkerConfig(min_presence=args.min_presence))
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in paths:
        frames, _, _ = clip_with_keyframes(path)
        counts, hits = clip_views(lm, frames, args.views)
        sheet = hits_sheet(frames, hits)
        if sheet is not None:
            cv2.imwrite(str(args.out / f"{path.stem}.png"), sheet)
        row = {"clip": path.stem[:32], "frames": len(frames)}
        row.update({v: sum(c != "0" for c in s) for v, s in counts.items()})
        rows.append(row)
        print(path.stem, *(f"\n  {v:7s} {s}" for v, s in counts.items()), flush=True)
    print()
    print("frames with a verified hand, per view:")
    print(pd.DataFrame(rows).to_string(index=False))
    print(f"hands drawn: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
