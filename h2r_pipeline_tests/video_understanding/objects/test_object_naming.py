import cv2
import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.objects.object_naming import (
    AttributeNamer,
    AttributeNamerConfig,
    LabelledCrops,
    crops_from_truth,
    naming_accuracy,
    train_attribute_namer,
)
from h2r_pipeline.video_understanding.video.video_io import write_video
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip

TRAIN_COLOURS = ("red", "green", "blue", "yellow")
SHAPES = {"block": "rect", "ball": "circle", "plate": "wide"}


def _draw_crop(colour: str, category: str, rng: np.random.Generator, size: int = 40):
    img = np.full((size, size, 3), 150, np.uint8)
    rgb = np.array(COLOURS[colour]) * 255 * rng.uniform(0.85, 1.0)
    bgr = tuple(int(v) for v in rgb[::-1])
    c = size // 2 + int(rng.integers(-2, 3))
    r = int(rng.integers(9, 13))
    shape = SHAPES[category]
    if shape == "rect":
        cv2.rectangle(img, (c - r, c - r), (c + r, c + r), bgr, -1)
    elif shape == "circle":
        cv2.circle(img, (c, c), r, bgr, -1)
    else:
        cv2.ellipse(img, (c, c), (r + 6, r - 5), 0, 0, 360, bgr, -1)
    return img


def _dataset(n: int, seed: int) -> LabelledCrops:
    rng = np.random.default_rng(seed)
    data = LabelledCrops()
    for i in range(n):
        colour = TRAIN_COLOURS[i % len(TRAIN_COLOURS)]
        category = list(SHAPES)[(i // len(TRAIN_COLOURS)) % len(SHAPES)]
        data.crops.append(_draw_crop(colour, category, rng))
        data.colours.append(colour)
        data.categories.append(category)
        data.frame_indices.append(i)
    return data


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    data = _dataset(120, seed=0)
    path = tmp_path_factory.mktemp("namer") / "namer.pt"
    losses = []
    cfg = AttributeNamerConfig(input_size=32, width=8, batch_size=32, learning_rate=1e-2)
    namer = train_attribute_namer(data.crops, data.colours, data.categories, epochs=12,
                                  out_path=path, seed=0, config=cfg,
                                  progress=lambda e, loss: losses.append(loss))
    return namer, path, losses


def test_attribute_namer_learns_colour_and_category_of_drawn_crops(trained):
    namer, _, losses = trained
    assert losses[-1] < losses[0]
    acc = naming_accuracy(namer, _dataset(24, seed=1))
    assert acc["colour"] >= 0.9
    assert acc["category"] >= 0.75


def test_attribute_namer_names_an_unseen_colour_category_combination(trained):
    namer, _, _ = trained
    # "yellow ball" never occurs together in training: colours and categories cycle apart
    rng = np.random.default_rng(5)
    crop = _draw_crop("yellow", "ball", rng)
    (phrase, score), = namer.name([crop])
    assert phrase.split()[0] == "yellow"
    assert 0.0 < score <= 1.0


def test_attribute_namer_role_restricts_categories_and_candidates_are_ranked(trained):
    namer, _, _ = trained
    crops = _dataset(4, seed=2).crops
    placeable = {c.name for c in CATEGORIES.values() if c.role == "placeable"}
    for phrase, _ in namer.name(crops, roles=["placeable"] * 4):
        assert phrase.split()[1] in placeable
    cands = namer.candidates(crops[:1], k=3)[0]
    assert len(cands) == 3 and cands[0][1] >= cands[1][1] >= cands[2][1]
    with pytest.raises(ValueError, match="roles for"):
        namer.name(crops, roles=["pickable"])


def test_attribute_namer_checkpoint_round_trip_and_bad_files(trained, tmp_path):
    namer, path, _ = trained
    loaded = AttributeNamer.load(path)
    crops = _dataset(6, seed=3).crops
    assert loaded.name(crops) == namer.name(crops)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        AttributeNamer.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"x": 1}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        AttributeNamer.load(bad)


def test_training_rejects_novel_or_unknown_labels(tmp_path):
    crop = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="banana"):
        train_attribute_namer([crop], ["yellow"], ["banana"], 1, tmp_path / "n.pt")
    with pytest.raises(ValueError, match="BGR"):
        train_attribute_namer([np.zeros((10, 10), np.uint8)], ["red"], ["block"], 1,
                              tmp_path / "n.pt")


def test_crops_from_truth_reads_labelled_crops_and_skips_occluded(tmp_path):
    frames, idx, truth = pick_and_place_clip(n=10, seed=0)
    video = tmp_path / "v0.mp4"
    write_video(video, frames, fps=10)
    data = crops_from_truth(video, truth, every=2)
    assert len(data) > 0
    assert set(data.frame_indices) <= {0, 2, 4, 6, 8}
    assert set(zip(data.colours, data.categories, strict=True)) <= {
        ("red", "block"), ("yellow", "bowl"), ("blue", "ball")}
    assert all(c.ndim == 3 and c.shape[2] == 3 for c in data.crops)
    # three objects on five frames; crops touched by the hand box are dropped when asked
    assert len(crops_from_truth(video, truth, every=2, max_hand_overlap=1.0)) == 15
    strict = crops_from_truth(video, truth, every=2, max_hand_overlap=0.0)
    assert 0 < len(strict) < 15
    assert strict.categories.count("ball") == 5
    with pytest.raises(ValueError, match="lacks columns"):
        crops_from_truth(video, truth.drop(columns=["label"]))
