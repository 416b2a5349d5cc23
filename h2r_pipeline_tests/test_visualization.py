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
    strip = vis.rollout_filmstrip(path, "pick red block up", "command matched; executed: "
                                  "success", "verified", frames=4, width=64, columns=2)
    # two rows of two frames: the strip fits an asset page's cell
    assert strip.shape[1] == 2 * 64 + 3 * 4
    out = vis.write_png(strip, tmp_path / "s.png")
    assert cv2.imread(str(out)).shape == strip.shape
    with pytest.raises(ValueError, match="cannot open"):
        vis.video_frames(tmp_path / "missing.mp4", 3)


def test_a_rollout_is_green_only_where_the_ground_truth_confirms_its_command():
    row = {"command": "pick red block up", "used": "policy", "success": True, "reason": "success"}
    assert vis.rollout_outcome({**row, "ground_truth": "pick red block up"})[1] == "verified"
    line, tone = vis.rollout_outcome({**row, "ground_truth": "put red block into blue bowl"})
    assert tone == "wrong" and line.startswith("command wrong (action wrong, object matched)")
    line, tone = vis.rollout_outcome({**row, "ground_truth": None})
    assert tone == "unverified" and line.startswith("unverified")
    assert vis.TONES["unverified"] != vis.TONES["verified"]


def test_a_picture_wider_than_the_cell_is_shrunk_to_it():
    ok, buf = cv2.imencode(".png", np.zeros((10, 900, 3), np.uint8))
    small = cv2.imdecode(np.frombuffer(vis.fit_width_png(buf.tobytes(), 500), np.uint8), 1)
    assert small.shape[:2] == (6, 500)
    assert vis.fit_width_png(buf.tobytes(), 900) is not None
