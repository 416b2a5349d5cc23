"""The data-quality rules behind the asset checks."""

import pandas as pd

from h2r_pipeline import quality


def test_boxes_outside_their_frame_or_empty_are_named():
    boxes = pd.DataFrame([
        {"video_id": "a", "frame_index": 1, "x1": 0, "y1": 0, "x2": 160, "y2": 120},
        {"video_id": "a", "frame_index": 2, "x1": 100, "y1": 0, "x2": 170, "y2": 50},
        {"video_id": "a", "frame_index": 3, "x1": 50, "y1": 50, "x2": 50, "y2": 60},
    ])
    assert quality.boxes_outside_frame(boxes, {"a": (160, 120)}) == ["a@2", "a@3"]


def test_command_problems_cover_missing_empty_and_unparseable():
    cmds = pd.DataFrame({"video_id": ["a", "b", "c", "d"],
                         "command": ["pick red block up", "none", "", "fly to the moon"]})
    problems = quality.command_problems(cmds, ["a", "b", "c", "d", "e"])
    assert set(problems) == {"c", "d", "e"}
    assert problems["c"] == "empty command" and "parse" in problems["d"]


def test_rates_missing_policies_and_regressions():
    df = pd.DataFrame({"r": [0.0, 0.5, 1.2], "algorithm": ["td3", "td3", "sac"],
                       "action": ["reach", "pick", "reach"]})
    assert quality.values_outside(df, ["r"], 0, 1) == 1
    assert quality.missing_combinations(df, [("td3", "reach"), ("ppo", "reach")]) == ["ppo/reach"]
    drop = quality.regressions({"x": 0.5, "y": 0.9, "z": 0.1}, {"x": 0.7, "y": 0.92}, 0.1)
    assert drop == {"x": {"previous": 0.7, "current": 0.5}}
