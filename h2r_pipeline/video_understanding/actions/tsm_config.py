"""What defines a TSM run of the Action Understanding Module: :class:`TrainConfig` and its network.

Defaults are the TSM reference recipe (SGD, lr 0.01 per 64 clips scaled linearly, weight decay
1e-4, dropout 0.5, gradient clip 20, step or cosine schedule). The named run sizes (``smoke``,
``quick``, ``paper``) live in :data:`h2r_pipeline.settings.TSM_PROFILES`; the ``quick`` CPU
profile fine-tunes ImageNet EfficientNet-Lite0 and deviates where measurements said so (AdamW,
coarse-to-fine epochs, lighter augmentation, the rgb_diff input).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import torch

from h2r_pipeline.settings import TSM_PROFILES
from h2r_pipeline.video_understanding.actions.clip_dataset import MODALITIES, MODALITY_CHANNELS
from h2r_pipeline.video_understanding.actions.tsm import TSM, make_tsm
from h2r_pipeline.vocabulary import ACTION_NAMES


@dataclass
class TrainConfig:
    """Everything that defines a TSM training run; defaults are the reference recipe (paper).

    Use :meth:`profile` for the named run sizes of ``settings.TSM_PROFILES`` (``smoke`` for
    tests, ``quick`` for a CPU demo, ``paper`` for the paper's settings on a GPU).
    """

    #: torchvision ResNet depth (Table 3 compares resnet34/50/101), or ``efficientnet_lite0``
    #: (temporal shift in its inverted-residual blocks)
    backbone: str = "resnet50"
    #: frames per clip T (the paper samples 8)
    n_segments: int = 8
    #: square input side in pixels
    size: int = 224
    #: temporal shift on (TSM) or off (TSN baseline)
    shift: bool = True
    #: channel fraction 1/fold_div shifted each way
    fold_div: int = 8
    #: ResNet-101 variant: shift only every second block of layer 3
    shift_every_other_in_layer3: bool = False
    #: dropout before the classifier
    dropout: float = 0.5
    #: local torchvision ImageNet state dict, or ``imagenet`` for EfficientNet-Lite0's packaged
    #: weights; None trains from scratch
    pretrained_path: str | None = None
    #: zero-initialise the last BN of each residual branch (helps training from scratch)
    zero_init_residual: bool = False
    epochs: int = 50
    #: coarse-to-fine training, after the long cycle of multigrid training (Wu et al., CVPR
    #: 2020): the first ``coarse_epochs`` epochs see clips of ``coarse_shape`` = (segments, size),
    #: a fraction of the cost, and learn the coarse motion; the rest, and every validation, run
    #: at the full (n_segments, size). 0 trains at the full shape throughout (the reference)
    coarse_epochs: int = 0
    coarse_shape: tuple[int, int] = (4, 80)
    batch_size: int = 64
    #: learning rate for a batch of ``lr_reference_batch`` clips, scaled linearly to batch_size
    base_lr: float = 0.01
    lr_reference_batch: int = 64
    #: "sgd" (the reference recipe, momentum below) or "adamw" (a documented deviation for
    #: training from scratch on a CPU budget, where SGD needs far more epochs)
    optimizer: str = "sgd"
    momentum: float = 0.9
    weight_decay: float = 1e-4
    #: gradient norm clip
    clip_grad: float = 20.0
    #: "step" (x lr_gamma at each of lr_steps epochs) or "cosine" (to 0 over the run)
    schedule: str = "step"
    lr_steps: tuple[int, ...] = (20, 40)
    lr_gamma: float = 0.1
    #: linear warm-up from 0, in epochs (0 = none)
    warmup_epochs: float = 0.0
    #: training augmentation: smallest crop area fraction, aspect jitter, colour jitter strength
    min_crop_area: float = 0.6
    max_aspect_jitter: float = 4 / 3
    colour_jitter: float = 0.3
    #: test views per video: clips x (3 crops if three_crop)
    test_clips: int = 1
    three_crop: bool = False
    seed: int = 0
    #: CPU threads for torch (None leaves torch's default). On a CPU shared with other jobs one
    #: thread is faster than two: OpenMP threads that lose their core spin at every barrier
    num_threads: int | None = 2
    #: DataLoader worker processes (0 reads clips in the training process)
    num_workers: int = 0
    #: decoded frames kept in memory across epochs, in MiB (0: decode every read). Decoding and
    #: converting JPEGs was a third of a quick-profile step; 1600 clips of luma take ~0.7 GiB.
    #: Only without DataLoader workers: a worker's cache would be dropped after every epoch
    frame_cache_mb: int = 2048
    #: channels-last memory format (faster convolutions on CPU)
    channels_last: bool = True
    #: bfloat16 autocast for the forward pass where the hardware computes bf16 natively (about
    #: 2x faster on CPUs with AMX or AVX-512 BF16, and on CUDA); weights, optimiser state and
    #: the loss stay float32. Elsewhere it is ignored (:func:`native_bf16`): emulated bf16 on an
    #: AVX2 CPU made a quick-profile training step 12x slower and inference 12x slower too
    bf16: bool = False
    #: network input (see MODALITIES): the paper's ``rgb``, or ``gray_diff`` / ``rgb_diff`` for
    #: CPU training from scratch
    modality: str = "rgb"
    #: centre region of every frame the network sees, as a fraction of width and height (1.0: the
    #: whole frame, the reference); training crops are taken within it. On the synthetic batches
    #: 0.65 keeps the manipulated object and its target whole in 94% of the videos but did not
    #: raise the quick profile's accuracy (71.6% top-1 after 12 epochs), so no profile sets it
    roi: float = 1.0
    #: class names, in label order
    class_names: tuple[str, ...] = field(default=ACTION_NAMES)

    def __post_init__(self) -> None:
        if self.optimizer not in ("sgd", "adamw"):
            raise ValueError(f"optimizer must be 'sgd' or 'adamw', got {self.optimizer!r}")
        if self.modality not in MODALITIES:
            raise ValueError(f"modality must be one of {', '.join(MODALITIES)}, "
                             f"got {self.modality!r}")
        if self.schedule not in ("step", "cosine"):
            raise ValueError(f"schedule must be 'step' or 'cosine', got {self.schedule!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be positive, got {self.epochs}, "
                             f"{self.batch_size}")
        if not 0.0 < self.roi <= 1.0:
            raise ValueError(f"roi must be in (0, 1], got {self.roi}")
        self.coarse_shape = tuple(int(v) for v in self.coarse_shape)
        if not 0 <= self.coarse_epochs < self.epochs or len(self.coarse_shape) != 2 or min(
                self.coarse_shape) < 1:
            raise ValueError(f"coarse_epochs must be in [0, epochs) and coarse_shape a (segments, "
                             f"size) pair, got {self.coarse_epochs}, {self.coarse_shape}")
        self.lr_steps = tuple(self.lr_steps)
        self.class_names = tuple(self.class_names)

    def epoch_shape(self, epoch: int) -> tuple[int, int]:
        """(segments, size) of the training clips of a 0-based epoch (coarse-to-fine)."""
        return self.coarse_shape if epoch < self.coarse_epochs else (self.n_segments, self.size)

    @property
    def lr(self) -> float:
        """The learning rate for this batch size (linear scaling rule)."""
        return self.base_lr * self.batch_size / self.lr_reference_batch

    @classmethod
    def profile(cls, name: str, **overrides: Any) -> TrainConfig:
        """A named configuration (``settings.TSM_PROFILES``), with optional field overrides.

        Overriding ``epochs`` alone scales the profile's ``coarse_epochs`` with it.
        """
        if name not in TSM_PROFILES:
            *others, last = TSM_PROFILES
            raise ValueError(f"unknown profile {name!r}; expected {', '.join(others)} or {last}")
        base = cls(**TSM_PROFILES[name])
        if "epochs" in overrides and "coarse_epochs" not in overrides and base.coarse_epochs:
            # a shorter or longer run keeps the profile's share of coarse epochs
            share = base.coarse_epochs / base.epochs
            overrides["coarse_epochs"] = min(round(share * overrides["epochs"]),
                                             max(overrides["epochs"] - 1, 0))
        return replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["lr_steps"] = list(self.lr_steps)
        d["coarse_shape"] = list(self.coarse_shape)
        d["class_names"] = list(self.class_names)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def build_model(config: TrainConfig) -> TSM:
    """The TSM (or TSN) network a config describes."""
    return make_tsm(config.backbone, len(config.class_names), config.n_segments, config.shift,
                    config.dropout, config.pretrained_path, config.fold_div,
                    config.shift_every_other_in_layer3, config.zero_init_residual,
                    MODALITY_CHANNELS[config.modality])




def default_device() -> torch.device:
    """CUDA when there is a GPU, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 in hardware: a CUDA GPU that supports it, or a CPU
    with AMX tiles or AVX-512 BF16 (elsewhere torch emulates bf16, far slower than fp32)."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    checks = [getattr(torch.cpu, name, None)
              for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(bool(check()) for check in checks if check is not None)


def use_bf16(config: TrainConfig, device: torch.device) -> bool:
    """``config.bf16`` where the device has native bf16 (:func:`native_bf16`), else False."""
    return bool(config.bf16) and native_bf16(device)


def autocast(config: TrainConfig, device: torch.device):
    """bf16 autocast context when ``config.bf16`` and the device computes bf16 natively (a
    no-op context otherwise)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16(config, device))
