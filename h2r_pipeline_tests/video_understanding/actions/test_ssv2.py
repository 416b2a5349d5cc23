"""Tests of the modified-SSv2 loader and label map (ssv2.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from h2r_pipeline.video_understanding.actions.clip_dataset import ClipDataset
from h2r_pipeline.video_understanding.actions.ssv2 import (
    SSV2_TEMPLATE_MAP,
    load_ssv2,
    ssv2_template_key,
)
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.moving_square_clips import (
    moving_square_frames,
    write_clip,
    write_webm,
)


def _write_ssv2_fixture(root: Path) -> None:
    # like the real file: every template, ours and others, by its bare name
    names = ["Holding something"] + [ssv2_template_key(t) for t in SSV2_TEMPLATE_MAP]
    labels = {name: str(i) for i, name in enumerate(names)}
    (root / "something-something-v2-labels.json").write_text(json.dumps(labels))
    train = [
        {"id": "101", "label": "picking a cup up", "template": "Picking [something] up",
         "placeholders": ["a cup"]},
        {"id": "102", "label": "pushing a pen from left to right",
         "template": "Pushing [something] from left to right", "placeholders": ["a pen"]},
        {"id": "103", "label": "holding a phone", "template": "Holding [something]",
         "placeholders": ["a phone"]},
        {"id": "104", "label": "putting a key into a box",
         "template": "Putting [something] into [something]", "placeholders": ["a key", "a box"]},
    ]
    (root / "something-something-v2-train.json").write_text(json.dumps(train))
    (root / "something-something-v2-validation.json").write_text(json.dumps(train[:1]))
    write_clip(root / "frames" / "101", moving_square_frames(1, 6))
    (root / "videos").mkdir()
    write_webm(root / "videos" / "102.webm", moving_square_frames(1, 10))
    write_webm(root / "videos" / "103.webm", moving_square_frames(-1, 10))
    # 104 has neither frames nor video


def test_ssv2_loader_maps_templates_and_drops_the_rest(tmp_path):
    _write_ssv2_fixture(tmp_path)
    with pytest.warns(UserWarning, match="1 mapped train clips"):
        recs = load_ssv2(tmp_path, "train")
    assert [(r.video_id, ACTION_NAMES[r.label]) for r in recs] == [("101", "pick"),
                                                                   ("102", "push_right")]
    assert len(recs[0].frame_paths) == 6 and recs[1].frame_paths[0].endswith("102.webm")
    ds = ClipDataset(recs, n_segments=4, size=32, train=True)
    assert ds[1][0].shape == (4, 3, 32, 32)
    val = load_ssv2(tmp_path, "validation")
    assert [r.split for r in val] == ["validation"]
    with pytest.raises(FileNotFoundError, match="104"):
        load_ssv2(tmp_path, "train", missing="raise")


def test_ssv2_loader_names_a_broken_file(tmp_path):
    _write_ssv2_fixture(tmp_path)
    (tmp_path / "something-something-v2-validation.json").write_text("{not json")
    with pytest.raises(ValueError, match="something-something-v2-validation.json"):
        load_ssv2(tmp_path, "validation")
    (tmp_path / "something-something-v2-validation.json").write_text(json.dumps([{"label": "x"}]))
    with pytest.raises(ValueError, match="entry 0 lacks"):
        load_ssv2(tmp_path, "validation")


def test_ssv2_map_covers_every_action_class_with_bracketed_templates():
    assert set(SSV2_TEMPLATE_MAP.values()) == set(ACTION_NAMES)
    assert all("[something]" in t or "[part]" in t for t in SSV2_TEMPLATE_MAP)
    assert ssv2_template_key("Touching (without moving) [part] of [something]") == \
        "Touching (without moving) part of something"


def test_every_action_class_has_a_physical_verb_of_the_robot():
    from h2r_pipeline.video_understanding.actions.physical_interaction import PHYSICAL_ACTIONS
    from h2r_pipeline.video_understanding.actions.ssv2 import PHYSICAL_VERB, SSV2_TEMPLATE_MAP
    from h2r_pipeline.vocabulary import ACTION_NAMES

    assert set(PHYSICAL_VERB) == set(ACTION_NAMES) >= set(SSV2_TEMPLATE_MAP.values())
    assert set(PHYSICAL_VERB.values()) <= set(PHYSICAL_ACTIONS) | {"none"}
    assert PHYSICAL_VERB["take_out"] == "pick" and PHYSICAL_VERB["pretend_pick"] == "none"
