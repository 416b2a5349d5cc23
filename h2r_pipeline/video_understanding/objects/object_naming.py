"""Object naming for the IOUM (Sec. 3.4.1): selected object crops -> phrases like ``red block``.

The paper feeds the top-ranked object features to a VLM (LLaVA). Two backends sit behind the
:class:`ObjectNamer` protocol (this module holds the protocol, the embedded backend and the
helpers every backend shares):

* :class:`AttributeNamer` - the embedded default: a small CNN with a colour head (over
  ``vocabulary.COLOURS``) and a category head (over the *standard* categories), trained on
  crops of synthetic standard objects. It composes ``<colour> <category>``, so unseen
  colour/category combinations are still named; novel *categories* cannot be (a closed
  classifier only knows the standard ones), while their colour still can.
* ``llava_namer.LlavaNamer`` - a ``transformers`` LLaVA model and processor from a local directory,
  asked the closed-vocabulary question of the authors ("the <colour> <object>"), greedy
  decoding, and the answer parsed back to the vocabulary.

A namer returns ``(phrase, score)`` per crop; ``phrase`` is ``UNNAMED`` ("") when the answer
cannot be parsed, which the captioner treats as a missing object.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.video_understanding.video.video_io import iter_frames
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS, categories

#: Phrase returned for a crop that could not be named.
UNNAMED = ""


class ObjectNamer(Protocol):
    """Names object crops (BGR uint8) with ``<colour> <category>`` phrases and a score in [0, 1].

    ``roles`` (optional, one per crop: "pickable"/"placeable") lets a namer restrict the
    categories it considers to those of the role.
    """

    def name(self, crops: Sequence[np.ndarray],
             roles: Sequence[str | None] | None = None) -> list[tuple[str, float]]:
        ...


def check_crops(crops: Sequence[np.ndarray]) -> None:
    for i, c in enumerate(crops):
        if not isinstance(c, np.ndarray) or c.ndim != 3 or c.shape[2] != 3 or c.size == 0:
            raise ValueError(f"crop {i} must be a non-empty BGR HxWx3 array, got "
                             f"{getattr(c, 'shape', type(c))}")


def crop_roles(roles: Sequence[str | None] | None, n: int) -> list[str | None]:
    if roles is None:
        return [None] * n
    if len(roles) != n:
        raise ValueError(f"{len(roles)} roles for {n} crops")
    return list(roles)


# --------------------------------------------------------------------------------------------
# training crops from the synthetic ground truth


@dataclass
class LabelledCrops:
    """Object crops with their colour and category labels (and where they came from)."""

    crops: list[np.ndarray] = field(default_factory=list)
    colours: list[str] = field(default_factory=list)
    categories: list[str] = field(default_factory=list)
    frame_indices: list[int] = field(default_factory=list)

    def extend(self, other: LabelledCrops) -> None:
        self.crops += other.crops
        self.colours += other.colours
        self.categories += other.categories
        self.frame_indices += other.frame_indices

    def __len__(self) -> int:
        return len(self.crops)


def crops_from_truth(video_path: str | Path, frame_truth_rows: pd.DataFrame, every: int = 5,
                     pad: float = 0.1, min_side: int = 8, max_hand_overlap: float = 0.3
                     ) -> LabelledCrops:
    """Harvest labelled object crops of one video from its ``frame_truth`` rows.

    Keeps visible ``object`` rows on every ``every``-th frame whose label is a vocabulary
    phrase, whose box is at least ``min_side`` pixels and at most ``max_hand_overlap`` covered
    by the hand (occluded crops make noisy labels).
    """
    from h2r_pipeline.video_understanding.hoi.detection import crop
    from h2r_pipeline.video_understanding.objects.object_selection import hand_overlap

    need = {"frame_index", "kind", "label", "x1", "y1", "x2", "y2"}
    missing = need - set(frame_truth_rows.columns)
    if missing:
        raise ValueError(f"frame truth for {video_path} lacks columns {sorted(missing)}")
    rows = frame_truth_rows
    if "visible" in rows.columns:
        rows = rows[rows["visible"].astype(bool)]
    rows = rows[rows["frame_index"] % max(1, every) == 0]
    by_frame = {int(k): g for k, g in rows.groupby("frame_index")}
    out = LabelledCrops()
    if not by_frame:
        return out
    last = max(by_frame)
    for idx, _, frame in iter_frames(video_path):
        if idx > last:
            break
        g = by_frame.get(idx)
        if g is None:
            continue
        hands = g[g["kind"] == "hand"][["x1", "y1", "x2", "y2"]].to_numpy(float).tolist()
        for r in g[g["kind"] == "object"].itertuples(index=False):
            parts = str(r.label).split()
            if len(parts) != 2 or parts[0] not in COLOURS or parts[1] not in CATEGORIES:
                continue
            box = (float(r.x1), float(r.y1), float(r.x2), float(r.y2))
            if min(box[2] - box[0], box[3] - box[1]) < min_side:
                continue
            if hands and hand_overlap(box, hands) > max_hand_overlap:
                continue
            try:
                c = crop(frame, box, pad=pad)
            except ValueError:
                continue
            out.crops.append(c)
            out.colours.append(parts[0])
            out.categories.append(parts[1])
            out.frame_indices.append(idx)
    return out


# --------------------------------------------------------------------------------------------
# embedded backend: colour + category CNN


@dataclass(frozen=True)
class AttributeNamerConfig:
    """Training settings of the attribute CNN."""

    #: side of the square network input (crops are padded to square, then resized)
    input_size: int = 48
    learning_rate: float = 3e-3
    batch_size: int = 64
    weight_decay: float = 1e-4
    #: width of the first conv layer (doubled twice)
    width: int = 16


#: The closed category list of the embedded namer: the standard set (Sec. 4.1).
STANDARD_CATEGORIES: tuple[str, ...] = tuple(c.name for c in categories("standard"))
COLOUR_NAMES: tuple[str, ...] = tuple(COLOURS)


def square_crop(img: np.ndarray, size: int) -> np.ndarray:
    """Pad a crop to a square with its border colour (keeps aspect ratio), then resize."""
    h, w = img.shape[:2]
    s = max(h, w)
    border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
    fill = np.median(border, axis=0).astype(np.uint8).tolist()
    top, left = (s - h) // 2, (s - w) // 2
    sq = cv2.copyMakeBorder(img, top, s - h - top, left, s - w - left, cv2.BORDER_CONSTANT,
                            value=fill)
    return cv2.resize(sq, (size, size), interpolation=cv2.INTER_AREA)


def _batch_tensor(crops: Sequence[np.ndarray], size: int):
    import torch

    arr = np.stack([cv2.cvtColor(square_crop(c, size), cv2.COLOR_BGR2RGB) for c in crops])
    t = torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)
    return (t - 0.5) / 0.25


def _build_attribute_net(n_colours: int, n_categories: int, width: int):
    from torch import nn

    class AttributeNet(nn.Module):
        """Conv trunk (3 stages) with a colour head and a category head."""

        def __init__(self) -> None:
            super().__init__()
            w = width
            layers: list[nn.Module] = []
            cin = 3
            for cout in (w, 2 * w, 4 * w):
                layers += [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                           nn.ReLU(inplace=True), nn.Conv2d(cout, cout, 3, padding=1, bias=False),
                           nn.BatchNorm2d(cout), nn.ReLU(inplace=True), nn.MaxPool2d(2)]
                cin = cout
            self.trunk = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.colour = nn.Linear(cin, n_colours)
            self.category = nn.Linear(cin, n_categories)

        def forward(self, x):
            f = self.trunk(x)
            return self.colour(f), self.category(f)

    return AttributeNet()


def _augment(batch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flips, brightness/contrast jitter and small shifts of a uint8 NHWC batch."""
    out = batch.astype(np.float32)
    flip = rng.random(len(out)) < 0.5
    out[flip] = out[flip, :, ::-1]
    gain = rng.uniform(0.8, 1.2, (len(out), 1, 1, 1))
    bias = rng.uniform(-15, 15, (len(out), 1, 1, 1))
    out = out * gain + bias
    s = out.shape[1]
    shift = max(1, s // 12)
    for i in range(len(out)):
        dx, dy = rng.integers(-shift, shift + 1, 2)
        out[i] = np.roll(out[i], (dy, dx), axis=(0, 1))
    return np.clip(out, 0, 255).astype(np.uint8)


def train_attribute_namer(crops: Sequence[np.ndarray], colour_labels: Sequence[str],
                          category_labels: Sequence[str], epochs: int, out_path: str | Path,
                          seed: int = 0, progress: Callable[[int, float], None] | None = None,
                          config: AttributeNamerConfig | None = None) -> AttributeNamer:
    """Train the two-head CNN on labelled crops of standard objects and save it atomically.

    Labels are colour words of ``vocabulary.COLOURS`` and standard category names.
    ``progress(epoch, mean loss)`` is called after each epoch.
    """
    import torch
    from torch import nn

    cfg = config or AttributeNamerConfig()
    check_crops(crops)
    if not (len(crops) == len(colour_labels) == len(category_labels)) or not crops:
        raise ValueError(f"need equally many crops, colour and category labels (got "
                         f"{len(crops)}, {len(colour_labels)}, {len(category_labels)})")
    bad = sorted({c for c in colour_labels if c not in COLOUR_NAMES}
                 | {c for c in category_labels if c not in STANDARD_CATEGORIES})
    if bad:
        raise ValueError(f"labels outside the colours / standard categories: {bad}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    imgs = np.stack([cv2.cvtColor(square_crop(c, cfg.input_size), cv2.COLOR_BGR2RGB) for c in crops])
    yc = torch.tensor([COLOUR_NAMES.index(c) for c in colour_labels])
    yk = torch.tensor([STANDARD_CATEGORIES.index(c) for c in category_labels])
    net = _build_attribute_net(len(COLOUR_NAMES), len(STANDARD_CATEGORIES), cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, int(np.ceil(len(imgs) / cfg.batch_size)))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.learning_rate,
                                                total_steps=max(1, epochs * steps_per_epoch))
    ce = nn.CrossEntropyLoss()
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(len(imgs))
        total = 0.0
        for s in range(steps_per_epoch):
            idx = order[s * cfg.batch_size:(s + 1) * cfg.batch_size]
            x = torch.from_numpy(_augment(imgs[idx], rng)).permute(0, 3, 1, 2).float()
            x = (x / 255.0 - 0.5) / 0.25
            lc, lk = net(x)
            loss = ce(lc, yc[idx]) + ce(lk, yk[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        if progress is not None:
            progress(epoch, total / len(imgs))
    net.eval()
    namer = AttributeNamer(net, cfg)
    namer.save(out_path)
    return namer


class AttributeNamer:
    """Embedded namer: colour head x category head, phrase ``<colour> <category>``.

    Score = p(colour) * p(category). With ``roles``, only categories of that role compete.
    """

    def __init__(self, net, config: AttributeNamerConfig | None = None,
                 colours: Sequence[str] = COLOUR_NAMES,
                 category_names: Sequence[str] = STANDARD_CATEGORIES) -> None:
        self.net = net.eval()
        self.config = config or AttributeNamerConfig()
        self.colours = tuple(colours)
        self.categories = tuple(category_names)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        atomic_torch_save({"state_dict": self.net.state_dict(), "config": asdict(self.config),
                            "colours": list(self.colours), "categories": list(self.categories)},
                           path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> AttributeNamer:
        """Load a checkpoint written by :func:`train_attribute_namer`."""
        import torch

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"attribute namer checkpoint {path} does not exist")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
            cfg = AttributeNamerConfig(**ck["config"])
            net = _build_attribute_net(len(ck["colours"]), len(ck["categories"]), cfg.width)
            net.load_state_dict(ck["state_dict"])
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"{path} is not an attribute namer checkpoint: {e}") from e
        return cls(net, cfg, ck["colours"], ck["categories"])

    def probabilities(self, crops: Sequence[np.ndarray], roles: Sequence[str | None] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(colour probs (N, n_colours), category probs (N, n_categories)), role-masked."""
        import torch

        check_crops(crops)
        rl = crop_roles(roles, len(crops))
        if not crops:
            return np.zeros((0, len(self.colours))), np.zeros((0, len(self.categories)))
        with torch.no_grad():
            lc, lk = self.net(_batch_tensor(crops, self.config.input_size))
        for i, r in enumerate(rl):
            if r is not None:
                allowed = [CATEGORIES[c].role == r for c in self.categories]
                if any(allowed):
                    lk[i, ~torch.tensor(allowed)] = float("-inf")
        return lc.softmax(1).numpy(), lk.softmax(1).numpy()

    def candidates(self, crops: Sequence[np.ndarray], k: int = 3,
                   roles: Sequence[str | None] | None = None) -> list[list[tuple[str, float]]]:
        """Top-k phrases per crop by p(colour) * p(category), best first."""
        pc, pk = self.probabilities(crops, roles)
        out = []
        for c, q in zip(pc, pk, strict=True):
            joint = np.outer(c, q)
            flat = np.argsort(-joint, axis=None)[:k]
            out.append([(f"{self.colours[i // joint.shape[1]]} {self.categories[i % joint.shape[1]]}",
                         float(joint.flat[i])) for i in flat])
        return out

    def name(self, crops: Sequence[np.ndarray],
             roles: Sequence[str | None] | None = None) -> list[tuple[str, float]]:
        return [c[0] for c in self.candidates(crops, 1, roles)]


def naming_accuracy(namer: ObjectNamer, data: LabelledCrops,
                    roles: Sequence[str | None] | None = None) -> dict[str, float]:
    """Phrase, colour and category accuracy of a namer on labelled crops."""
    if not len(data):
        raise ValueError("naming accuracy of an empty crop set is undefined")
    names = [p for p, _ in namer.name(data.crops, roles)]
    col = [n.split()[0] if n else "" for n in names]
    cat = [n.split()[-1] if n else "" for n in names]
    return {
        "phrase": float(np.mean([n == f"{a} {b}" for n, a, b in
                                 zip(names, data.colours, data.categories, strict=True)])),
        "colour": float(np.mean([a == b for a, b in zip(col, data.colours, strict=True)])),
        "category": float(np.mean([a == b for a, b in zip(cat, data.categories, strict=True)])),
        "crops": float(len(data)),
    }


def name_candidates(namer: ObjectNamer, crops: Sequence[np.ndarray], k: int = 3,
                    roles: Sequence[str | None] | None = None) -> list[list[tuple[str, float]]]:
    """Top-``k`` ``(phrase, score)`` per crop, best first: a namer's ``candidates`` when it has
    them (the embedded CNN), else its single answer (LLaVA); an unnamed crop gets ``[]``."""
    top_k = getattr(namer, "candidates", None)
    if callable(top_k):
        return top_k(crops, k=k, roles=roles)
    return [[(p, float(s))] if p else [] for p, s in namer.name(crops, roles=roles)]


def folder_fingerprint(folder: str | Path) -> str:
    """A cheap digest of a model folder (file names, sizes, modification times): large local
    weights (LLaVA is GBs) are not hashed on every run."""
    import hashlib

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"model folder {folder} does not exist")
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            st = p.stat()
            h.update(f"{p.relative_to(folder)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()
