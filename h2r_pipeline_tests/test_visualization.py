"""Pictures of keyframes, crops and rollouts: boxes land where the detections are."""

import cv2
import numpy as np
import pandas as pd
import pytest

from h2r_pipeline import visualization as vis


def _frame(w=160, h=120):
    return np.full((h, w, 3), 128, np.uint8)


def test_contact_sheet_draws_selected_boxes_in_red_at_the_scaled_position(tmp_path):
    frames = {}
    for i in (3, 7):
        p = tmp_path / f"{i}.png"
        cv2.imwrite(str(p), _frame())
        frames[i] = str(p)
    kf = pd.DataFrame({"frame_index": [3, 7], "path": [frames[3], frames[7]]})
    dets = pd.DataFrame([{"frame_index": 3, "kind": "hand", "x1": 10, "y1": 10, "x2": 40,
                          "y2": 40, "contact": False}])
    sel = pd.DataFrame([{"frame_index": 7, "role": "pickable", "x1": 80, "y1": 60, "x2": 120,
                         "y2": 100}])
    sheet = vis.keyframe_contact_sheet(kf, dets, sel, {"pickable": "red block"},
                                       title=["v0: pick red block up"], width=320, columns=2)
    # two tiles of 320 px side by side (plus padding), under a title bar
    assert sheet.shape[1] == 2 * 320 + 3 * 4
    red = (sheet[..., 2] > 200) & (sheet[..., 0] < 50) & (sheet[..., 1] < 50)
    ys, xs = np.nonzero(red)
    # the selected box is in the second tile (x > 320), scaled by 2
    assert xs.min() > 320 and xs.max() <= 4 + 320 + 4 + 240 + 2


def test_crop_grid_and_outcome_bars_have_one_tile_or_bar_per_item():
    crops = [(np.zeros((30, 50, 3), np.uint8), f"c{i}") for i in range(5)]
    g = vis.crop_grid(crops, width=100, columns=3)
    assert g.shape[1] == 3 * 100 + 4 * 4
    bars = vis.outcome_bars(["all", "executed"], [3, 3], [10, 3])
    assert bars.shape[0] == 2 * 22 + 8
    with pytest.raises(ValueError, match="no tiles"):
        vis.grid([], 3)


def test_rollout_filmstrip_reads_frames_from_a_real_video(tmp_path):
    path = tmp_path / "r.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 48))
    for k in range(20):
        w.write(np.full((48, 64, 3), 10 * k, np.uint8))
    w.release()
    strip = vis.rollout_filmstrip(path, "pick red block up", True, "policy", frames=4, width=64)
    assert strip.shape[1] == 4 * 64 + 5 * 4
    out = vis.write_png(strip, tmp_path / "s.png")
    assert cv2.imread(str(out)).shape == strip.shape
    with pytest.raises(ValueError, match="cannot open"):
        vis.video_frames(tmp_path / "missing.mp4", 3)
