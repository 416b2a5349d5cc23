"""The pretrained namer: EfficientNet-Lite0 with the wheel's ImageNet weights, the catalogue head
fitted on crops, open-vocabulary nouns and colour read from pixels."""

import cv2
import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.language.captioning import fuse_command, is_phrase
from h2r_pipeline.video_understanding.objects.efficientnet_lite import (
    EfficientNetLite0,
    SameConv2d,
    pretrained_lite0,
    weights_path,
)
from h2r_pipeline.video_understanding.objects.open_vocabulary import IMAGENET_NOUNS, plain_noun
from h2r_pipeline.video_understanding.objects.pretrained_namer import (
    DEFAULT_HEAD,
    PretrainedNamer,
    colour_from_pixels,
    train_catalogue_head,
)

BGR = {"red": (30, 30, 210), "blue": (210, 60, 25), "green": (40, 160, 30),
       "yellow": (30, 215, 240)}


@pytest.fixture(scope="module")
def lite0():
    torch.set_num_threads(1)
    return pretrained_lite0()


def _drawn(shape: str, colour: str, rng: np.random.Generator) -> np.ndarray:
    """A crop of one object on a table: a block (square), ball (disc) or plate (flat ellipse)."""
    s = int(rng.integers(48, 72))
    table = np.array([150, 150, 150]) + rng.integers(-20, 20, 3)
    img = np.full((s, s, 3), table, np.uint8)
    c = (s // 2 + int(rng.integers(-3, 4)), s // 2 + int(rng.integers(-3, 4)))
    r = int(s * rng.uniform(0.28, 0.36))
    if shape == "block":
        cv2.rectangle(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), BGR[colour], -1)
    elif shape == "ball":
        cv2.circle(img, c, r, BGR[colour], -1)
    else:
        cv2.ellipse(img, c, (int(r * 1.4), int(r * 0.45)), 0, 0, 360, BGR[colour], -1)
    noise = rng.integers(-6, 7, img.shape)
    return np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)


def test_wheel_weights_fit_the_network_exactly():
    net = EfficientNetLite0()
    state = torch.load(weights_path(), map_location="cpu", weights_only=True)
    missing, unexpected = net.load_state_dict(state, strict=True)
    assert not missing and not unexpected
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(4.65e6, rel=0.02)


def test_same_padding_keeps_tensorflow_output_sizes():
    conv = SameConv2d(3, 4, 3, stride=2, bias=False)
    for n in (224, 223, 7):
        assert conv(torch.zeros(1, 3, n, n)).shape[-1] == -(-n // 2)


def test_imagenet_head_gives_a_distribution_and_features(lite0):
    x = torch.zeros(2, 3, 224, 224)
    with torch.no_grad():
        logits = lite0(x)
        feats = lite0.features(x)
    assert logits.shape == (2, 1000) and feats.shape == (2, 1280)
    assert torch.isfinite(logits).all()


def test_open_vocabulary_maps_kinds_to_plain_nouns():
    from torchvision.models import ResNet18_Weights

    classes = set(ResNet18_Weights.IMAGENET1K_V1.meta["categories"])
    assert set(IMAGENET_NOUNS) <= classes
    assert plain_noun("water bottle") == "bottle"
    assert plain_noun("coffee mug") == "mug"
    assert plain_noun("ballpoint") == "pen"
    assert plain_noun("tabby") is None  # a cat is not an object a command names
    assert all(" " not in n for n in IMAGENET_NOUNS.values())


def test_open_nouns_are_phrases_the_captioner_keeps():
    # open vocabulary (issue 13): any 1-3 plain words, colour optional
    assert is_phrase("white pillow") and is_phrase("red block") and is_phrase("pillow")
    assert not is_phrase("big old white pillow") and not is_phrase("pillow into bowl")
    cmd = fuse_command({"pick": 1.0}, {"pickable": [("white pillow", 0.9)]})
    assert cmd.command == "pick white pillow up"


@pytest.mark.parametrize("colour", sorted(BGR))
def test_colour_is_read_from_the_object_pixels(colour):
    crop = _drawn("ball", colour, np.random.default_rng(1))
    assert colour_from_pixels(crop)[0][0] == colour


def test_catalogue_head_learns_shapes_from_frozen_features(lite0, tmp_path):
    rng = np.random.default_rng(0)
    cats = {"block": "block", "ball": "ball", "plate": "plate"}
    train, labels = [], []
    for shape, cat in cats.items():
        for i in range(12):
            train.append(_drawn(shape, sorted(BGR)[i % 4], rng))
            labels.append(cat)
    path = train_catalogue_head(train, labels, tmp_path / "head.pt", net=lite0)
    namer = PretrainedNamer.load(path, open_weight=0.0)
    test, truth = [], []
    for shape, cat in cats.items():
        for i in range(6):
            test.append(_drawn(shape, sorted(BGR)[(i + 1) % 4], rng))
            truth.append(cat)
    names = namer.name(test)
    cat_acc = np.mean([n.split()[1] == t for (n, _), t in zip(names, truth, strict=True)])
    assert cat_acc >= 0.8
    # with the role, placeables are named only as placeable categories
    placeable = namer.name(test[:3], roles=["placeable"] * 3)
    assert all(p.split()[1] in ("bowl", "plate", "tray") for p, _ in placeable)
    top = namer.candidates(test[:1], k=3)[0]
    assert len(top) == 3 and top[0][1] >= top[1][1] >= top[2][1] > 0


def test_committed_head_loads_and_names_a_crop():
    namer = PretrainedNamer.load_default()
    assert DEFAULT_HEAD.is_file()
    (phrase, score), = namer.name([_drawn("block", "red", np.random.default_rng(3))])
    assert is_phrase(phrase) and phrase.startswith("red ") and 0 < score <= 1


def test_the_head_is_fitted_on_several_rendered_batches_and_measured_on_each(tmp_path):
    """``python -m ...pretrained_namer A B``: one head from the train splits of batches at two
    resolutions, accuracy per batch's test split and what trained it in the manifest."""
    import json

    from h2r_pipeline.synthetic import SynthConfig, generate_batch
    from h2r_pipeline.video_understanding.objects.pretrained_namer import _main

    batches = []
    for name, seed, size in (("small", 101, (96, 72)), ("large", 102, (192, 144))):
        generate_batch(tmp_path / name, SynthConfig(
            n_videos=4, seed=seed, size=size, fps=6, duration_s=1.0,
            actions=("pick", "move"), test_fraction=0.5))
        batches.append(str(tmp_path / name))
    out = tmp_path / "head" / "head.pt"
    _main([*batches, "--out", str(out), "--every", "3"])
    manifest = json.loads(out.with_name("manifest.json").read_text())
    assert set(manifest["test_accuracy"]) == {"small", "large"}
    assert manifest["test_accuracy"]["small"]["size"] == [96, 72]
    for acc in manifest["test_accuracy"].values():
        assert 0.0 <= acc["with_role"]["category"] <= 1.0 and acc["crops"] > 0
    assert manifest["trained_on"] == {"batches": {
        "small": {"seeds": [101], "splits": ["train"]},
        "large": {"seeds": [102], "splits": ["train"]}}}
    assert PretrainedNamer.load(out).categories
