import json

import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIDetector
from h2r_pipeline.video_understanding.language.algorithm1 import (
    NO_HAND,
    Algorithm1,
    command_table,
    fuse_steps,
)
from h2r_pipeline.video_understanding.objects.interacted_objects import IOUMConfig
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip


class ColourNamer:
    """Names a crop after its role (no model: the test checks the composition, not naming)."""

    def name(self, crops, roles=None):
        return [("red block" if r == "pickable" else "yellow bowl", 0.9) for r in roles]


def _probs(action: str) -> np.ndarray:
    p = np.full(len(ACTION_NAMES), 0.01)
    p[ACTION_NAMES.index(action)] = 1.0
    return p / p.sum()


def test_algorithm1_on_a_clip_names_both_objects_and_fuses_the_command():
    frames, indices, _ = pick_and_place_clip(n=12, seed=0)
    ours = Algorithm1(ClassicalHOIDetector(), ColourNamer())
    objs = ours.objects(frames, indices, [2, 5, 8, 11])
    assert {s.role for s in objs.selected} == {"pickable", "placeable"}
    assert objs.names == {"pickable": [("red block", 0.9)], "placeable": [("yellow bowl", 0.9)]}
    res = ours.command(frames, indices, [2, 5, 8, 11], _probs("put_into"))
    assert res.command == "put red block into yellow bowl"
    # without keyframes the detector sees every frame of the clip
    assert len(ours.ablated(use_keyframes=False).objects(frames, indices, [2]).detections) == 12
    assert ours.ablated(use_keyframes=False).config == IOUMConfig(use_keyframes=False)


def test_command_table_is_fuse_steps_over_the_materialised_steps():
    labels = pd.DataFrame([{"video_id": "a", "action": "put_into",
                            **{f"p_{a}": p for a, p in zip(ACTION_NAMES, _probs("put_into"),
                                                           strict=True)}}])
    names = pd.DataFrame([
        {"video_id": "a", "role": "pickable", "phrase": "red block",
         "candidates": json.dumps([["red block", 0.9]])},
        {"video_id": "a", "role": "placeable", "phrase": "yellow bowl",
         "candidates": json.dumps([["yellow bowl", 0.8]])}])
    dets = pd.DataFrame([{"video_id": "a", "kind": "hand"}])
    df = command_table(["b", "a"], labels, names, dets)
    assert list(df["video_id"]) == ["a", "b"]
    a, b = df.iloc[0], df.iloc[1]
    want = fuse_steps(_probs("put_into"), {"pickable": [("red block", 0.9)],
                                           "placeable": [("yellow bowl", 0.8)]}, True)
    assert a.command == want.command == "put red block into yellow bowl"
    assert a.score == want.score and (a.pickable, a.placeable) == ("red block", "yellow bowl")
    assert b.command == "none" and b.reason == "no action label (clip missing)"
    no_hand = command_table(["a"], labels, names, dets.iloc[:0])
    assert no_hand.iloc[0].command == "none" and no_hand.iloc[0].reason == NO_HAND
