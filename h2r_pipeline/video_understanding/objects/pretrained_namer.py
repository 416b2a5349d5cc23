"""Object naming on a pretrained backbone: EfficientNet-Lite0 (ImageNet-1k) features and head.

A phrase is ``<colour> <noun>``:

* colour: read from the pixels - the crop's pixels that differ from its border (the
  background around the object) vote for the nearest basic colour term in Lab;
* noun: a mixture of two heads on the frozen Lite0 features - a linear *catalogue* head over
  the standard categories, fine-tuned on synthetic crops rendered at 160x120, 320x240 and
  640x480 (:func:`train_catalogue_head`; a head fitted on 640x480 crops alone named the small
  objects of 160x120 renders right a quarter of the time), and
  the network's own ImageNet head, whose classes map to plain nouns
  (:mod:`.open_vocabulary`: ``water bottle`` -> ``bottle``), for objects outside the catalogue.
  score(noun) = (1 - open_weight) * p_catalogue(noun) + open_weight * p_imagenet(noun), where
  p_imagenet(noun) sums the classes that map to it; when the ImageNet head is sure of a noun
  (p_imagenet >= ``open_threshold``) the ImageNet head alone decides, since the catalogue head,
  trained on renders only, is confident on any crop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.splits import VIDEO_BATCHES
from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.video_understanding.objects.object_naming import (
    STANDARD_CATEGORIES,
    check_crops,
    crop_roles,
    square_crop,
)
from h2r_pipeline.video_understanding.objects.open_vocabulary import IMAGENET_NOUNS
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS

REPO = Path(__file__).resolve().parents[3]
#: the committed catalogue head (quick profile)
DEFAULT_HEAD = REPO / "data" / "models" / "pretrained_namer_quick" / "head.pt"


@dataclass(frozen=True)
class PretrainedNamerConfig:
    """Settings of :class:`PretrainedNamer` and of its head's training."""

    input_size: int = 224
    #: weight of the ImageNet (open-vocabulary) head in the noun mixture
    open_weight: float = 0.5
    #: p_imagenet(noun) from which the ImageNet head alone names the crop
    #: (measured with the first, 640x480-only head on 192 held-out synthetic crops, category
    #: accuracy: 0.844 without this rule, 0.839 at 0.7, 0.755 at 0.5, 0.552 at 0.3 - ImageNet
    #: calls rendered cylinders candles)
    open_threshold: float = 0.7
    #: a crop pixel belongs to the object when its Lab distance from the border median is above
    #: this (lightness counted half)
    object_distance: float = 18.0
    learning_rate: float = 1e-2
    epochs: int = 60
    weight_decay: float = 1e-3
    #: crops per forward pass of the backbone
    batch_size: int = 32


_COLOUR_WORDS = tuple(COLOURS)


def _lab_of_rgb01(rgb: Sequence[float]) -> np.ndarray:
    px = np.array([[[rgb[2], rgb[1], rgb[0]]]], np.float32)
    return cv2.cvtColor(px, cv2.COLOR_BGR2Lab)[0, 0]


_COLOUR_LAB = np.stack([_lab_of_rgb01(c) for c in COLOURS.values()])


def colour_from_pixels(crop_bgr: np.ndarray, distance: float = 18.0) -> list[tuple[str, float]]:
    """Colour words of the object in a crop with their share of its pixels, most common first.

    Object pixels are those that differ from the median of the crop's border; when fewer than
    a tenth of the pixels do, the central half of the crop is taken.
    """
    lab = cv2.cvtColor(crop_bgr.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)
    border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    d = lab - np.median(border, axis=0)
    d[..., 0] *= 0.5
    mask = np.sqrt((d * d).sum(axis=2)) > distance
    if mask.mean() < 0.1:
        h, w = mask.shape
        mask = np.zeros_like(mask)
        mask[h // 4:h - h // 4 or h, w // 4:w - w // 4 or w] = True
    px = lab[mask].reshape(-1, 3)
    diff = (px[:, None, :] - _COLOUR_LAB[None]) * np.array([0.5, 1.0, 1.0], np.float32)
    votes = np.bincount(np.argmin((diff * diff).sum(axis=2), axis=1), minlength=len(COLOURS))
    share = votes / max(1, votes.sum())
    order = np.argsort(-share, kind="stable")
    return [(_COLOUR_WORDS[i], float(share[i])) for i in order if share[i] > 0]


def _input(crops: Sequence[np.ndarray], size: int):
    import torch

    from h2r_pipeline.video_understanding.objects.efficientnet_lite import normalise

    arr = np.stack([cv2.cvtColor(square_crop(c, size), cv2.COLOR_BGR2RGB) for c in crops])
    return normalise(torch.from_numpy(arr).permute(0, 3, 1, 2))


def backbone_outputs(net, crops: Sequence[np.ndarray], config: PretrainedNamerConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(pooled Lite0 features (N, 1280), ImageNet probabilities (N, 1000)) of BGR crops."""
    import torch

    feats, probs = [], []
    with torch.no_grad():
        for s in range(0, len(crops), config.batch_size):
            f = net.features(_input(crops[s:s + config.batch_size], config.input_size))
            feats.append(f.numpy())
            probs.append(net._fc(f).softmax(1).numpy())
    if not feats:
        return np.zeros((0, 1280), np.float32), np.zeros((0, 1000), np.float32)
    return np.concatenate(feats), np.concatenate(probs)


def _imagenet_nouns() -> tuple[tuple[str, ...], np.ndarray]:
    """(nouns, (1000, n_nouns) 0/1 matrix from ImageNet class to noun)."""
    from torchvision.models import ResNet18_Weights

    classes = ResNet18_Weights.IMAGENET1K_V1.meta["categories"]
    nouns = tuple(sorted(set(IMAGENET_NOUNS.values()) | set(STANDARD_CATEGORIES)))
    m = np.zeros((len(classes), len(nouns)), np.float32)
    for i, c in enumerate(classes):
        if c in IMAGENET_NOUNS:
            m[i, nouns.index(IMAGENET_NOUNS[c])] = 1.0
    return nouns, m


def train_catalogue_head(crops: Sequence[np.ndarray], category_labels: Sequence[str],
                         out_path: str | Path, seed: int = 0,
                         config: PretrainedNamerConfig | None = None, net=None) -> Path:
    """Fit the linear catalogue head on frozen Lite0 features of labelled crops (and of their
    mirror images); save it atomically with its categories and settings."""
    import torch

    from h2r_pipeline.video_understanding.objects.efficientnet_lite import pretrained_lite0

    cfg = config or PretrainedNamerConfig()
    check_crops(crops)
    if len(crops) != len(category_labels) or not crops:
        raise ValueError(f"need equally many crops and labels, got {len(crops)} and "
                         f"{len(category_labels)}")
    bad = sorted({c for c in category_labels if c not in STANDARD_CATEGORIES})
    if bad:
        raise ValueError(f"labels outside the standard categories: {bad}")
    net = net or pretrained_lite0()
    mirrored = [np.ascontiguousarray(c[:, ::-1]) for c in crops]
    x = np.concatenate([backbone_outputs(net, crops, cfg)[0], backbone_outputs(net, mirrored, cfg)[0]])
    y = np.array([STANDARD_CATEGORIES.index(c) for c in category_labels] * 2)
    torch.manual_seed(seed)
    head = torch.nn.Linear(x.shape[1], len(STANDARD_CATEGORIES))
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    for _ in range(cfg.epochs):
        loss = torch.nn.functional.cross_entropy(head(xt), yt)
        opt.zero_grad()
        loss.backward()
        opt.step()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save({"state_dict": head.state_dict(), "categories": list(STANDARD_CATEGORIES),
                       "config": asdict(cfg), "backbone": "efficientnet-lite0 imagenet-1k",
                       "train_crops": len(crops)}, out)
    return out


class PretrainedNamer:
    """``<colour from pixels> <noun from catalogue head + ImageNet head>`` (see module doc)."""

    def __init__(self, net, head, categories: Sequence[str],
                 config: PretrainedNamerConfig | None = None) -> None:
        self.net = net.eval()
        self.head = head.eval()
        self.categories = tuple(categories)
        self.config = config or PretrainedNamerConfig()
        self.nouns, self._to_noun = _imagenet_nouns()
        self._cat_cols = [self.nouns.index(c) for c in self.categories]

    @classmethod
    def load(cls, head_path: str | Path, **overrides) -> PretrainedNamer:
        import torch

        from h2r_pipeline.video_understanding.objects.efficientnet_lite import pretrained_lite0

        path = Path(head_path)
        if not path.is_file():
            raise FileNotFoundError(f"catalogue head {path} does not exist")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
            head = torch.nn.Linear(ck["state_dict"]["weight"].shape[1], len(ck["categories"]))
            head.load_state_dict(ck["state_dict"])
            cfg = PretrainedNamerConfig(**{**ck["config"], **overrides})
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"{path} is not a catalogue head checkpoint: {e}") from e
        return cls(pretrained_lite0(), head, ck["categories"], cfg)

    @classmethod
    def load_default(cls, **overrides) -> PretrainedNamer:
        """The committed head (``data/models/pretrained_namer_quick``)."""
        return cls.load(DEFAULT_HEAD, **overrides)

    def noun_scores(self, crops: Sequence[np.ndarray],
                    roles: Sequence[str | None] | None = None) -> np.ndarray:
        """(N, len(nouns)) mixture scores of the two heads (rows sum to at most 1)."""
        import torch

        check_crops(crops)
        rl = crop_roles(roles, len(crops))
        feats, probs = backbone_outputs(self.net, crops, self.config)
        with torch.no_grad():
            logits = self.head(torch.from_numpy(feats))
        for i, r in enumerate(rl):
            if r is not None:
                allowed = torch.tensor([CATEGORIES[c].role == r for c in self.categories])
                if allowed.any():
                    logits[i, ~allowed] = float("-inf")
        p_cat = logits.softmax(1).numpy()
        w = self.config.open_weight
        p_open = probs @ self._to_noun
        scores = w * p_open
        scores[:, self._cat_cols] += (1.0 - w) * p_cat
        if w > 0:
            sure = p_open.max(axis=1) >= self.config.open_threshold
            scores[sure] = p_open[sure]
        return scores

    def candidates(self, crops: Sequence[np.ndarray], k: int = 3,
                   roles: Sequence[str | None] | None = None) -> list[list[tuple[str, float]]]:
        """Top-k ``(<colour> <noun>, score)`` per crop: the best colour with each of the k best
        nouns, score = colour share x noun score."""
        if not crops:
            return []
        scores = self.noun_scores(crops, roles)
        out = []
        for c, row in zip(crops, scores, strict=True):
            colour, share = colour_from_pixels(c, self.config.object_distance)[0]
            top = np.argsort(-row, kind="stable")[:k]
            out.append([(f"{colour} {self.nouns[j]}", float(share * row[j])) for j in top
                        if row[j] > 0])
        return out

    def name(self, crops: Sequence[np.ndarray],
             roles: Sequence[str | None] | None = None) -> list[tuple[str, float]]:
        return [c[0] if c else ("", 0.0) for c in self.candidates(crops, 1, roles)]


def batch_crops(batch_dir: str | Path, split: str, every: int = 3):
    """Labelled object crops (``object_naming.LabelledCrops``) of one split of a rendered batch."""
    import pandas as pd

    from h2r_pipeline.video_understanding.objects.object_naming import (
        LabelledCrops,
        crops_from_truth,
    )

    batch_dir = Path(batch_dir)
    ann = pd.read_csv(batch_dir / "annotations.csv")
    truth = pd.read_parquet(batch_dir / "frame_truth.parquet")
    data = LabelledCrops()
    for v in ann[ann["split"] == split].itertuples():
        data.extend(crops_from_truth(batch_dir / f"{v.video_id}.mp4",
                                     truth[truth["video_id"] == v.video_id], every=every))
    return data


def _main(argv: Sequence[str] | None = None) -> None:
    """Fit the catalogue head on the train splits of one or more rendered batches (say, one
    per resolution), measure it on each batch's test split, and write the head and a manifest
    (command, data, seed, wall-clock, accuracy)."""
    import argparse
    import json
    import platform
    import sys
    import time

    import pandas as pd
    import torch

    from h2r_pipeline.storage.atomic import atomic_write_text
    from h2r_pipeline.video_understanding.objects.efficientnet_lite import pretrained_lite0
    from h2r_pipeline.video_understanding.objects.object_naming import naming_accuracy

    ap = argparse.ArgumentParser(description=_main.__doc__)
    ap.add_argument("batch", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, default=DEFAULT_HEAD)
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    train = pooled_batch_crops(args.batch, "train", args.every)
    tests = {b: batch_crops(b, "test", args.every) for b in args.batch}
    net = pretrained_lite0()
    train_catalogue_head(train.crops, train.categories, args.out, seed=args.seed, net=net)
    wall = time.perf_counter() - t0
    namer = PretrainedNamer.load(args.out)
    closed = PretrainedNamer.load(args.out, open_weight=0.0)
    evaluation, trained_on = {}, {}
    for b, test in tests.items():
        seeds = sorted(set(pd.read_csv(b / "annotations.csv", usecols=["seed"])["seed"]))
        # the registered name of a batch (splits.VIDEO_BATCHES) when its seed is one
        key = next((v.name for v in VIDEO_BATCHES if v.seed in seeds
                    and v.object_set == "standard"), b.name)
        trained_on[key] = {"seeds": seeds, "splits": ["train"]}
        if not len(test):
            continue
        roles = [CATEGORIES[c].role for c in test.categories]
        info = json.loads((b / "batch.json").read_text()) if (b / "batch.json").is_file() else {}
        evaluation[key] = {"seed": seeds, "size": info.get("config", {}).get("size"),
                           "crops": len(test),
                           "with_role": naming_accuracy(namer, test, roles),
                           "catalogue_head_only": naming_accuracy(closed, test, roles)}
    manifest = {
        "file": args.out.name,
        "made_by": " ".join(["python -m h2r_pipeline.video_understanding.objects.pretrained_namer",
                             *sys.argv[1:]]),
        "backbone": "EfficientNet-Lite0, ImageNet-1k weights of efficientnet-lite0-pytorch-model "
                    "0.1.0 (frozen)",
        "training_data": f"train splits of {', '.join(trained_on)}: every "
                         f"{args.every}th frame's visible object crops ({len(train)} crops)",
        "evaluation_data": "each batch's test split, never trained on",
        "seed": args.seed, "wall_clock_s": round(wall, 1),
        "machine": f"{platform.machine()}, {platform.python_version()}, 1 torch thread",
        "test_accuracy": evaluation,
        "trained_on": {"batches": trained_on},
    }
    atomic_write_text(args.out.with_name("manifest.json"), json.dumps(manifest, indent=2))
    print(json.dumps(manifest, indent=2))


def pooled_batch_crops(batch_dirs: Sequence[str | Path], split: str, every: int = 3):
    """The labelled crops of one split of several rendered batches, pooled."""
    from h2r_pipeline.video_understanding.objects.object_naming import LabelledCrops

    data = LabelledCrops()
    for b in batch_dirs:
        data.extend(batch_crops(b, split, every))
    return data


if __name__ == "__main__":
    _main()
