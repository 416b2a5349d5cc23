"""The learned hand-object detector backend: a torchvision Faster R-CNN (Sec. 3.4.1).

:class:`TorchvisionHOIDetector` (classes background / hand / object, MobileNetV3-Large FPN, no
pretrained weights) loads a local checkpoint that :func:`train_hoi_detector` wrote, e.g. one
trained on the synthetic batches' ground-truth boxes; contact is hand-object box adjacency.
:func:`roi_features` is the paper's ROI pooling of box features (feature set I).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.video_understanding.hoi.detection import (
    Detection,
    FrameDetections,
    boxes_touch,
    scaled_size,
)

#: Label ids of the learned detector (0 is background).
HAND_LABEL, OBJECT_LABEL = 1, 2


@dataclass(frozen=True)
class TorchvisionHOIConfig:
    """Settings of the torchvision Faster R-CNN backend (MobileNetV3-Large FPN, no pretrained weights)."""

    #: shorter and longer side the model resizes images to
    min_size: int = 240
    max_size: int = 320
    #: score thresholds for hands and objects (the 100DOH defaults)
    hand_threshold: float = 0.5
    object_threshold: float = 0.5
    #: a hand box within this many pixels of an object box counts as contact
    contact_margin: float = 2.0
    learning_rate: float = 0.01
    batch_size: int = 4
    #: region proposals kept per image when training / detecting, and sampled ROIs per training
    #: image: a scene has a few hands and objects, and torchvision's defaults (2000 / 1000 / 512)
    #: make the box head ~4x slower on a CPU
    rpn_proposals_train: int = 300
    rpn_proposals_test: int = 150
    box_batch_size: int = 128
    #: torch CPU threads while training or detecting (None leaves torch's setting); on a
    #: shared CPU one thread is faster than two (threads that lose their core spin)
    num_threads: int | None = 1


def _build_frcnn(cfg: TorchvisionHOIConfig):
    from torchvision.models.detection import fasterrcnn_mobilenet_v3_large_fpn

    return fasterrcnn_mobilenet_v3_large_fpn(
        weights=None, weights_backbone=None, num_classes=3, min_size=cfg.min_size,
        max_size=cfg.max_size, rpn_pre_nms_top_n_train=cfg.rpn_proposals_train,
        rpn_post_nms_top_n_train=cfg.rpn_proposals_train,
        rpn_pre_nms_top_n_test=cfg.rpn_proposals_test,
        rpn_post_nms_top_n_test=cfg.rpn_proposals_test,
        box_batch_size_per_image=cfg.box_batch_size)


def _set_threads(cfg: TorchvisionHOIConfig) -> None:
    import torch

    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)


def _to_tensor(frame: np.ndarray):
    import torch

    rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


def detection_targets(truth: pd.DataFrame, frame_index: int) -> dict[str, np.ndarray]:
    """Training target of one frame from ``frame_truth`` rows of its video: visible boxes with
    labels 1 = hand, 2 = object (the format :func:`train_hoi_detector` takes)."""
    t = truth[truth["frame_index"] == frame_index]
    if "visible" in t.columns:
        t = t[t["visible"].astype(bool)]
    return {"boxes": t[["x1", "y1", "x2", "y2"]].to_numpy(np.float32).reshape(-1, 4),
            "labels": np.where(t["kind"].to_numpy() == "hand", HAND_LABEL, OBJECT_LABEL)
            .astype(np.int64)}


def train_hoi_detector(images: Sequence[np.ndarray], targets: Sequence[Mapping[str, np.ndarray]],
                       steps: int, out_path: str | Path, seed: int = 0,
                       config: TorchvisionHOIConfig | None = None,
                       progress: Callable[[int, float], None] | None = None) -> TorchvisionHOIDetector:
    """Train the torchvision detector on BGR frames with ground-truth boxes; save a checkpoint.

    ``targets[i]`` has ``boxes`` (N, 4) corner pixels and ``labels`` (N,) with 1 = hand,
    2 = object (images without boxes are allowed). ``progress(step, loss)`` is called per step.
    """
    import torch

    cfg = config or TorchvisionHOIConfig()
    if len(images) != len(targets) or not images:
        raise ValueError(f"need matching non-empty images and targets, got {len(images)} and "
                         f"{len(targets)}")
    _set_threads(cfg)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = _build_frcnn(cfg)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=cfg.learning_rate, momentum=0.9, weight_decay=1e-4)
    # the model resizes every image to at most max_size anyway; shrinking first keeps a few
    # hundred training frames in a few hundred MB
    tensors, scales = [], []
    for im in images:
        s = min(1.0, cfg.max_size / max(im.shape[:2]))
        if s < 1.0:
            im = cv2.resize(im, scaled_size(im.shape[0], im.shape[1], s),
                            interpolation=cv2.INTER_AREA)
        tensors.append(_to_tensor(im))
        scales.append(s)
    tgts = []
    for t, s in zip(targets, scales, strict=True):
        boxes = torch.as_tensor(np.asarray(t["boxes"], np.float32).reshape(-1, 4) * s)
        labels = torch.as_tensor(np.asarray(t["labels"], np.int64).reshape(-1))
        tgts.append({"boxes": boxes, "labels": labels})
    for step in range(steps):
        idx = rng.choice(len(tensors), size=min(cfg.batch_size, len(tensors)), replace=False)
        losses = model([tensors[i] for i in idx], [tgts[i] for i in idx])
        loss = sum(losses.values())
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        if progress is not None:
            progress(step, float(loss.detach()))
    model.eval()
    out_path = Path(out_path)
    atomic_torch_save({"state_dict": model.state_dict(), "config": asdict(cfg)}, out_path)
    return TorchvisionHOIDetector(model, cfg)


class TorchvisionHOIDetector:
    """Faster R-CNN (torchvision) hand/object detector; contact from hand-object box adjacency."""

    def __init__(self, model, config: TorchvisionHOIConfig | None = None) -> None:
        self.model = model.eval()
        self.config = config or TorchvisionHOIConfig()

    @classmethod
    def load(cls, path: str | Path, **overrides) -> TorchvisionHOIDetector:
        """Load a checkpoint written by :func:`train_hoi_detector` (config fields may be overridden)."""
        import torch

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"HOI detector checkpoint {path} does not exist")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
            cfg = TorchvisionHOIConfig(**{**ckpt["config"], **overrides})
            model = _build_frcnn(cfg)
            model.load_state_dict(ckpt["state_dict"])
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"{path} is not a torchvision HOI checkpoint: {e}") from e
        return cls(model, cfg)

    def detect(self, frames: Sequence[np.ndarray],
               frame_indices: Sequence[int]) -> list[FrameDetections]:
        import torch

        if len(frames) != len(frame_indices):
            raise ValueError(f"{len(frames)} frames but {len(frame_indices)} frame indices")
        cfg = self.config
        _set_threads(cfg)
        out = []
        with torch.no_grad():
            for start in range(0, len(frames), 8):
                batch = [_to_tensor(f) for f in frames[start:start + 8]]
                preds = self.model(batch)
                for p, fi in zip(preds, frame_indices[start:start + 8], strict=True):
                    hands, objects = [], []
                    for b, lab, s in zip(p["boxes"].tolist(), p["labels"].tolist(),
                                         p["scores"].tolist(), strict=True):
                        if lab == HAND_LABEL and s >= cfg.hand_threshold:
                            hands.append(Detection("hand", tuple(b), float(s)))
                        elif lab == OBJECT_LABEL and s >= cfg.object_threshold:
                            objects.append(Detection("object", tuple(b), float(s)))
                    contact = [any(boxes_touch(o.box, h.box, cfg.contact_margin) for h in hands)
                               for o in objects]
                    out.append(FrameDetections(int(fi), hands, objects, contact))
        return out

    def region_features(self, frame: np.ndarray, boxes: Sequence[Sequence[float]],
                        output_size: int = 7):
        """ROI-pooled backbone features (K, C, output_size, output_size) of boxes in ``frame``."""
        import torch

        with torch.no_grad():
            images, _ = self.model.transform([_to_tensor(frame)])
            feats = self.model.backbone(images.tensors)
            fmap = feats["0"] if isinstance(feats, Mapping) else feats
            # boxes are in original pixels; the transform resized the image first
            rh, rw = images.image_sizes[0]
            scale_box = rw / frame.shape[1]
            spatial_scale = fmap.shape[-1] / images.tensors.shape[-1]
            b = torch.as_tensor(np.asarray(boxes, np.float32).reshape(-1, 4)) * scale_box
            return roi_features(fmap, b, output_size=output_size, spatial_scale=spatial_scale)


def roi_features(feature_map, boxes, output_size: int = 7, spatial_scale: float = 1.0,
                 mode: Literal["align", "pool"] = "align"):
    """Fixed-size features of each box by ROI pooling on a feature map (Sec. 3.4.1, feature set I).

    ``feature_map``: (C, H, W) or (1, C, H, W) tensor (a backbone map, or an image tensor);
    ``boxes``: (K, 4) corner boxes in input pixels; ``spatial_scale`` maps input pixels to
    feature-map cells (e.g. 1/16). Returns (K, C, output_size, output_size).
    """
    import torch
    from torchvision.ops import roi_align, roi_pool

    fmap = torch.as_tensor(feature_map)
    if fmap.dim() == 3:
        fmap = fmap.unsqueeze(0)
    if fmap.dim() != 4 or fmap.shape[0] != 1:
        raise ValueError(f"feature map must be (C,H,W) or (1,C,H,W), got {tuple(fmap.shape)}")
    b = torch.as_tensor(boxes, dtype=fmap.dtype).reshape(-1, 4)
    rois = torch.cat([torch.zeros(len(b), 1, dtype=fmap.dtype), b], dim=1)
    if mode == "align":
        return roi_align(fmap, rois, output_size=output_size, spatial_scale=spatial_scale,
                         sampling_ratio=2, aligned=True)
    if mode == "pool":
        return roi_pool(fmap, rois, output_size=output_size, spatial_scale=spatial_scale)
    raise ValueError(f"mode must be 'align' or 'pool', got {mode!r}")
