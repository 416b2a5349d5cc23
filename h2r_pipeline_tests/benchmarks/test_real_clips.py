"""benchmarks/real_clips.py: the per-stage table's noun stage and its groups; the hands cache."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "real_clips.py"
_spec = importlib.util.spec_from_file_location("real_clips", _PATH)
real_clips = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(real_clips)


def test_noun_right_reads_the_phrase_noun_against_the_annotated_object():
    assert real_clips.noun_right("black charger", "mobile charger") is True
    assert real_clips.noun_right("black stethoscope", "mobile charger") is False
    assert real_clips.noun_right("Box", "box") is True
    assert real_clips.noun_right(None, "box") is False
    assert real_clips.noun_right("", "box") is False
    assert real_clips.noun_right("red box", "") is None
    assert real_clips.noun_right("red box", float("nan")) is None


def test_stage_table_gives_noun_right_over_the_positives_only():
    none = real_clips.NONE_COMMAND
    df = pd.DataFrame([
        {"reference": "pick box up", "with_hand": True, "type_ok": True, "noun_ok": True},
        {"reference": "reach book", "with_hand": False, "type_ok": False, "noun_ok": False},
        {"reference": "put cup onto cup", "with_hand": True, "type_ok": True, "noun_ok": False},
        {"reference": none, "with_hand": False, "type_ok": True, "noun_ok": None},
    ]).assign(**{f"bleu{n}": 0.5 for n in range(1, 5)})
    table = real_clips.stage_table(df).set_index("clips")
    assert table.loc["positives", "noun right"] == 1 / 3
    assert table.loc["positives", "action type"] == 2 / 3
    assert pd.isna(table.loc["look-alikes/negatives", "noun right"])
    assert table.loc["all", "n"] == 4


def test_drawn_boxes_name_the_crop_of_the_frame_they_were_drawn_on(tmp_path):
    import cv2
    import numpy as np

    video = tmp_path / "clip.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(5):  # frame i is grey level 40 * i, with a white square at (10-30, 8-28)
        f = np.full((48, 64, 3), 40 * i, np.uint8)
        f[8:28, 10:30] = 255
        out.write(f)
    out.release()
    csv = tmp_path / "boxes.csv"
    csv.write_text("file,x1,y1,x2,y2,frame\nclip.avi,10,8,30,28,3\nother.avi,0,0,5,5,0\n")
    drawn = real_clips.load_drawn_boxes(csv)
    assert drawn["clip.avi"] == ((10.0, 8.0, 30.0, 28.0), 3)
    assert real_clips.load_boxes(csv)["other.avi"] == (0.0, 0.0, 5.0, 5.0)

    class Namer:  # names a crop by its size and its corner's grey level (the frame's index)
        def name(self, crops):
            c = crops[0]
            return [(f"{c.shape[1]}x{c.shape[0]} {round(float(np.median(c[:3, :3])) / 40)}",
                     1.0)]

    phrase = real_clips.name_on_drawn_box(video, *drawn["clip.avi"], Namer(), pad=0.25)
    assert phrase == "30x30 3"  # the padded box (20 px + 25 % a side) of frame 3
    no_column = tmp_path / "old.csv"
    no_column.write_text("file,x1,y1,x2,y2\nclip.avi,10,8,30,28\n")
    assert real_clips.load_drawn_boxes(no_column)["clip.avi"][1] == 0
    with pytest.raises(SystemExit, match="no frame 9"):
        real_clips.name_on_drawn_box(video, (10, 8, 30, 28), 9, Namer(), pad=0.0)


def test_stage_table_gives_the_drawn_box_naming_stage_when_boxes_were_drawn():
    df = pd.DataFrame([
        {"reference": "pick box up", "with_hand": True, "type_ok": True, "noun_ok": False,
         "box_noun_ok": True},
        {"reference": "reach book", "with_hand": False, "type_ok": False, "noun_ok": False,
         "box_noun_ok": None},
        {"reference": "put cup onto cup", "with_hand": True, "type_ok": True, "noun_ok": False,
         "box_noun_ok": False},
    ]).assign(**{f"bleu{n}": 0.5 for n in range(1, 5)})
    table = real_clips.stage_table(df).set_index("clips")
    assert table.loc["positives", "noun right on drawn box"] == 0.5
    assert "noun right on drawn box" not in real_clips.stage_table(
        df.drop(columns="box_noun_ok")).columns


class _CountingLandmarker:
    """A landmarker that records each call and answers one 'hand' per frame."""

    def __init__(self, config: str) -> None:
        self.config, self.calls = config, 0

    def track(self, frames, schedule=None):
        self.calls += 1
        return [[float(f.mean())] for f in frames]


def test_hands_cache_serves_only_the_frames_and_config_it_was_made_for(tmp_path):
    import numpy as np

    frames = [np.full((8, 8, 3), v, np.uint8) for v in (10, 20, 30)]
    first = _CountingLandmarker("a")
    tracker = real_clips.CachedTracker(first, tmp_path)
    tracker.key = "clip"
    hands = tracker.track(frames)
    assert tracker.track(frames) == hands and first.calls == 1  # reused
    changed = [f.copy() for f in frames]
    changed[1][0, 0, 0] += 1
    tracker.track(changed)
    assert first.calls == 2  # one pixel differs: tracked again
    other = real_clips.CachedTracker(_CountingLandmarker("b"), tmp_path)
    other.key = "clip"
    other.track(frames)
    assert other.landmarker.calls == 1  # another config never reads the first one's hands
    assert len(list(tmp_path.glob("clip.*.hands.pkl"))) == 3
    assert not list(tmp_path.glob("*.tmp*"))


def test_shifted_moves_the_frame_sideways_and_repeats_the_edge():
    import numpy as np

    frame = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    assert real_clips.shifted(frame, 0) is frame
    right = real_clips.shifted(frame, 1)
    assert right.shape == frame.shape
    np.testing.assert_array_equal(right[:, 1:], frame[:, :-1])
    np.testing.assert_array_equal(right[:, 0], frame[:, 0])
    left = real_clips.shifted(frame, -2)
    np.testing.assert_array_equal(left[:, :-2], frame[:, 2:])
