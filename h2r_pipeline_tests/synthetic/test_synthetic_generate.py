"""Behaviour of the synthetic demonstration generator on tiny batches (real PyBullet and OpenCV)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.synthetic import SynthConfig, generate_batch
from h2r_pipeline.synthetic.generate import ANNOTATION_COLUMNS, TRUTH_COLUMNS, plan_batch
from h2r_pipeline.vocabulary import ACTION_NAMES, CATEGORIES, parse_command, render_command

SIZE = (128, 96)


def _frames(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(frame)
    cap.release()
    return out


def _centres(truth: pd.DataFrame, video_id: str, role: str) -> pd.DataFrame:
    rows = truth[(truth.video_id == video_id) & (truth.role == role)].sort_values("frame_index")
    return pd.DataFrame({"cx": (rows.x1 + rows.x2) / 2, "cy": (rows.y1 + rows.y2) / 2,
                         "visible": rows.visible, "contact": rows.contact})


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """One video of each of the ten actions, small and short."""
    out = tmp_path_factory.mktemp("synth")
    calls = []
    config = SynthConfig(10, 5, size=SIZE, fps=8, duration_s=2.0)
    ann = generate_batch(out, config, progress=lambda i, n: calls.append((i, n)))
    return out, ann, pd.read_parquet(out / "frame_truth.parquet"), calls


def test_batch_writes_videos_annotations_and_truth_with_the_agreed_columns(batch):
    out, ann, truth, calls = batch
    assert tuple(pd.read_csv(out / "annotations.csv").columns) == ANNOTATION_COLUMNS
    assert tuple(truth.columns) == TRUTH_COLUMNS
    assert calls[-1] == (10, 10) and len(calls) == 10
    assert sorted(ann.action) == sorted(ACTION_NAMES)
    for row in ann.itertuples():
        frames = _frames(out / row.file)
        assert len(frames) == 16 and frames[0].shape == (SIZE[1], SIZE[0], 3)
        assert truth[truth.video_id == row.video_id].frame_index.nunique() == 16
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_commands_follow_the_grammar_and_name_the_annotated_objects(batch):
    _, ann, _, _ = batch
    for row in ann.itertuples():
        target = row.target if isinstance(row.target, str) and row.target else None
        assert row.command == render_command(row.action, row.object, target)
        parsed = parse_command(row.command)
        assert (parsed.action, parsed.object, parsed.target) == (row.action, row.object, target)
        assert row.video_id == f"{_batch_name(batch)}-demo_0005_{int(row.video_id[-4:]):04d}"


def test_visible_boxes_lie_inside_the_frame_and_the_hand_moves(batch):
    _, ann, truth, _ = batch
    vis = truth[truth.visible]
    assert (vis.x1 >= 0).all() and (vis.y1 >= 0).all()
    assert (vis.x2 <= SIZE[0]).all() and (vis.y2 <= SIZE[1]).all()
    assert (vis.x2 > vis.x1).all() and (vis.y2 > vis.y1).all()
    assert truth[~truth.visible][["x1", "y1", "x2", "y2"]].isna().all().all()
    for vid in ann.video_id:
        hand = _centres(truth, vid, "hand")
        seen = hand[hand.visible]
        assert len(seen) >= 4
        assert np.hypot(np.ptp(seen.cx), np.ptp(seen.cy)) > 10


def test_picked_object_rises_and_reached_object_stays_put(batch):
    _, ann, truth, _ = batch
    pick = _centres(truth, ann.set_index("action").video_id["pick"], "manipulated")
    assert pick.cy.iloc[-1] < pick.cy.iloc[0] - 5  # image y grows downwards
    assert pick.contact.any()
    reach = _centres(truth, ann.set_index("action").video_id["reach"], "manipulated")
    assert reach.contact.any()
    assert abs(reach.cx.iloc[-1] - reach.cx.iloc[0]) <= 1
    assert abs(reach.cy.iloc[-1] - reach.cy.iloc[0]) <= 1


def test_pretend_pick_never_touches_and_leaves_the_object(batch):
    _, ann, truth, _ = batch
    obj = _centres(truth, ann.set_index("action").video_id["pretend_pick"], "manipulated")
    assert not obj.contact.any()
    assert abs(obj.cy.iloc[-1] - obj.cy.iloc[0]) <= 1


def test_pushes_move_the_object_towards_image_left_or_right(batch):
    _, ann, truth, _ = batch
    by_action = ann.set_index("action").video_id
    left = _centres(truth, by_action["push_left"], "manipulated")
    right = _centres(truth, by_action["push_right"], "manipulated")
    assert left.cx.iloc[-1] < left.cx.iloc[0] - 5
    assert right.cx.iloc[-1] > right.cx.iloc[0] + 5


def test_targets_are_present_exactly_for_actions_that_need_one(batch):
    _, ann, truth, _ = batch
    for row in ann.itertuples():
        has_target = isinstance(row.target, str) and bool(row.target)
        roles = set(truth[truth.video_id == row.video_id].role)
        assert ("target" in roles) == has_target
        assert {"hand", "manipulated"} <= roles
    into = ann.set_index("action").loc["put_into"]
    assert into.target.split()[1] in ("bowl", "pot", "basket")
    onto = ann.set_index("action").loc["put_onto"]
    assert onto.target.split()[1] in ("plate", "tray")


def test_same_seed_gives_identical_annotations_and_frames(tmp_path):
    config = SynthConfig(2, 11, size=(96, 72), fps=6, duration_s=1.5,
                         actions=("take_out", "push_left"))
    hashes = []
    for run in ("a", "b"):
        generate_batch(tmp_path / run / "same", config)
        ann = (tmp_path / run / "same" / "annotations.csv").read_bytes()
        frames = [hashlib.sha256(f.tobytes()).hexdigest()
                  for v in sorted((tmp_path / run / "same").glob("*.mp4")) for f in _frames(v)]
        truth = pd.read_parquet(tmp_path / run / "same" / "frame_truth.parquet")
        videos = [v.read_bytes() for v in sorted((tmp_path / run / "same").glob("*.mp4"))]
        hashes.append((ann, frames, truth, videos))
    (a_ann, a_frames, a_truth, a_videos), (b_ann, b_frames, b_truth, b_videos) = hashes
    assert a_ann == b_ann and a_frames == b_frames and len(a_frames) == 18
    pd.testing.assert_frame_equal(a_truth, b_truth)
    assert a_videos == b_videos


def test_novel_set_uses_only_novel_categories_and_split(tmp_path):
    ann = generate_batch(tmp_path, SynthConfig(3, 2, object_set="novel", size=(96, 72), fps=5,
                                               duration_s=1.2,
                                               actions=("put_onto", "move", "pick")))
    truth = pd.read_parquet(tmp_path / "frame_truth.parquet")
    labels = set(truth[truth.kind == "object"].label)
    assert labels and all(CATEGORIES[lab.split()[1]].object_set == "novel" for lab in labels)
    assert set(ann.split) == {"novel"}
    assert all(v.startswith(f"{tmp_path.name}-novel_0002_") for v in ann.video_id)


def _batch_name(batch) -> str:
    return batch[0].name


def test_video_ids_are_scoped_to_their_batch():
    a = [s.video_id for s in plan_batch(SynthConfig(5, 7), batch="std400")[0]]
    b = [s.video_id for s in plan_batch(SynthConfig(5, 7), batch="lab day 1")[0]]
    assert a[0] == "std400-demo_0007_0000" and b[0] == "lab-day-1-demo_0007_0000"
    assert not set(a) & set(b)


def test_splits_are_stratified_by_action_and_seeded():
    specs, splits = plan_batch(SynthConfig(50, 3, test_fraction=0.2))
    per_action = pd.DataFrame({"action": [s.action for s in specs], "split": splits})
    counts = per_action.groupby("action").split.value_counts().unstack(fill_value=0)
    assert (counts["test"] == 1).all() and (counts["train"] == 4).all()
    assert plan_batch(SynthConfig(50, 3))[1] == splits
    small = plan_batch(SynthConfig(10, 3, test_fraction=0.2))[1]
    assert small.count("test") == 2
    assert plan_batch(SynthConfig(50, 4))[1] != splits


@pytest.mark.parametrize("kwargs, message", [
    ({"n_videos": 0}, "n_videos"),
    ({"object_set": "kitchen"}, "object_set"),
    ({"actions": ("juggle",)}, "juggle"),
    ({"size": (16, 16)}, "size"),
    ({"test_fraction": 1.5}, "test_fraction"),
    ({"renderer": "vulkan"}, "vulkan"),
])
def test_bad_config_is_rejected_with_the_field_named(tmp_path, kwargs, message):
    base = {"n_videos": 1, "seed": 0}
    with pytest.raises(ValueError, match=message):
        generate_batch(tmp_path, SynthConfig(**{**base, **kwargs}))


def test_a_crowded_draw_sheds_distractors_instead_of_failing_the_batch(tmp_path, monkeypatch):
    """Large objects can leave no room for every distractor (seed 21, video 295 once killed a
    1200-video batch): the generator then lays the scene out with fewer distractors."""
    import h2r_pipeline.synthetic.generate as gen

    real_layout = gen._layout
    seen: list[int] = []

    def crowded(rng, action, obj, target, distractors):
        seen.append(len(distractors))
        return None if distractors else real_layout(rng, action, obj, target, distractors)

    monkeypatch.setattr(gen, "_layout", crowded)
    out = tmp_path / "crowded"
    generate_batch(out, SynthConfig(n_videos=1, seed=3, size=(64, 48), fps=5,
                                    actions=("put_onto",)))
    ann = pd.read_csv(out / "annotations.csv")
    assert len(ann) == 1 and (out / ann.loc[0, "file"]).is_file()
    assert seen[-1] == 0 and max(seen) > 0  # it tried the full scene first
