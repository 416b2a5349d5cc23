"""Hand-drawn table-top clips for the IOUM tests: a skin-coloured hand and arm reaching in from
the bottom edge, coloured objects on a plain table, and their ground-truth boxes."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd

SKIN_BGR = (150, 180, 225)
TABLE_BGR = (150, 150, 150)


@dataclass
class SceneObject:
    label: str
    bgr: tuple[int, int, int]
    shape: str  # "rect" | "circle"
    centre: tuple[float, float]
    half: tuple[float, float]
    role: str


def draw_object(img: np.ndarray, o: SceneObject, centre: tuple[float, float]) -> tuple:
    cx, cy = centre
    hx, hy = o.half
    if o.shape == "circle":
        cv2.ellipse(img, (int(cx), int(cy)), (int(hx), int(hy)), 0, 0, 360, o.bgr, -1)
    else:
        cv2.rectangle(img, (int(cx - hx), int(cy - hy)), (int(cx + hx), int(cy + hy)), o.bgr, -1)
    return (float(int(cx - hx)), float(int(cy - hy)), float(int(cx + hx) + 1), float(int(cy + hy) + 1))


def draw_hand(img: np.ndarray, tip: tuple[float, float]) -> tuple:
    """A palm ellipse at ``tip`` and an arm to the bottom edge; returns the hand+arm box."""
    h, w = img.shape[:2]
    tx, ty = int(tip[0]), int(tip[1])
    cv2.ellipse(img, (tx, ty), (14, 11), 0, 0, 360, SKIN_BGR, -1)
    cv2.rectangle(img, (tx - 9, ty), (tx + 9, h - 1), SKIN_BGR, -1)
    return (float(tx - 14), float(ty - 11), float(tx + 15), float(h))


def pick_and_place_clip(n: int = 12, size=(240, 180), seed: int = 0, table=TABLE_BGR):
    """A red block picked up, carried over and put into a yellow bowl; a blue ball stays put.

    Returns (frames, frame_indices, truth DataFrame in the synthetic frame_truth layout).
    """
    rng = np.random.default_rng(seed)
    w, h = size
    block = SceneObject("red block", (30, 30, 215), "rect", (70, 110), (11, 11), "manipulated")
    bowl = SceneObject("yellow bowl", (25, 215, 240), "circle", (175, 85), (26, 20), "target")
    ball = SceneObject("blue ball", (215, 60, 30), "circle", (60, 45), (10, 10), "distractor")
    frames, rows = [], []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[:] = table
        noise = rng.normal(0, 2.0, img.shape)
        img = np.clip(img + noise, 0, 255).astype(np.uint8)
        t = i / (n - 1)
        # block: still until t=0.3, then carried in an arc to the bowl, released at t=0.8
        if t < 0.3:
            bc = block.centre
        else:
            u = min(1.0, (t - 0.3) / 0.5)
            bc = (block.centre[0] + u * (bowl.centre[0] - block.centre[0]),
                  block.centre[1] + u * (bowl.centre[1] - block.centre[1]) - 35 * np.sin(np.pi * u))
        boxes = {}
        boxes["yellow bowl"] = draw_object(img, bowl, bowl.centre)
        boxes["blue ball"] = draw_object(img, ball, ball.centre)
        boxes["red block"] = draw_object(img, block, bc)
        # hand approaches the block, grasps from below, leaves after release
        if t < 0.3:
            tip = (bc[0] + 10, bc[1] + 12 + (0.3 - t) * 150)
        elif t <= 0.8:
            tip = (bc[0] + 10, bc[1] + 14)
        else:
            tip = (bc[0] + 10, bc[1] + 14 + (t - 0.8) * 300)
        hand_box = None
        if tip[1] < h - 5:
            hand_box = draw_hand(img, tip)
        frames.append(img)
        for obj in (block, bowl, ball):
            x1, y1, x2, y2 = boxes[obj.label]
            contact = obj is block and hand_box is not None and 0.25 <= t <= 0.85
            rows.append({"video_id": "v0", "frame_index": i, "kind": "object",
                         "label": obj.label, "x1": x1, "y1": y1, "x2": x2, "y2": y2,
                         "visible": True, "contact": contact, "role": obj.role})
        if hand_box is not None:
            x1, y1, x2, y2 = hand_box
            rows.append({"video_id": "v0", "frame_index": i, "kind": "hand", "label": "hand",
                         "x1": x1, "y1": y1, "x2": x2, "y2": min(y2, h), "visible": True,
                         "contact": False, "role": "hand"})
    return frames, list(range(n)), pd.DataFrame(rows)
