"""Temporal Shift Module on torchvision ResNets: the network of the Action Understanding Module.

Sec. 3.4.2 of the paper: a 2D ResNet whose residual branches shift part of their channels along
time (Lin et al., "TSM: Temporal Shift Module for Efficient Video Understanding", 2019), so that
neighbouring frames exchange information at zero extra parameters and almost zero extra FLOPs.
Per-frame logits are averaged over the ``T`` segments (the TSN consensus). With ``shift=False`` the
same code is the TSN baseline, which is what Table 3's TSM is compared against.

ImageNet initialisation comes from a local torchvision-format state dict; nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from torch import nn
from torchvision.models import resnet

Backbone = Literal["resnet18", "resnet34", "resnet50", "resnet101"]

#: torchvision constructors by name; each is called with ``weights=None`` (no download, ever).
BACKBONES = {
    "resnet18": resnet.resnet18,
    "resnet34": resnet.resnet34,
    "resnet50": resnet.resnet50,
    "resnet101": resnet.resnet101,
}

#: A layer with at least this many blocks gets a shift in every second block only when
#: ``shift_every_other_in_layer3`` is set (ResNet-101's layer 3 has 23 blocks).
_LONG_LAYER_BLOCKS = 23


def temporal_shift(x: torch.Tensor, n_segments: int, fold_div: int = 8) -> torch.Tensor:
    """Shift ``C // fold_div`` channels one frame back in time and as many one frame forward.

    ``x`` is ``(N*T, C, H, W)`` with the ``T = n_segments`` frames of each clip adjacent. Channels
    ``[0, fold)`` of frame ``t`` take frame ``t+1``'s values (shift left), channels
    ``[fold, 2*fold)`` take frame ``t-1``'s (shift right), the rest stay; the frames that have no
    neighbour get zeros. Returns a new tensor of the same shape; ``x`` is left untouched.
    """
    nt, c, h, w = x.shape
    if n_segments < 1 or nt % n_segments:
        raise ValueError(f"temporal_shift: batch of {nt} frames is not a multiple of "
                         f"n_segments={n_segments}")
    fold = c // fold_div
    x5 = x.view(nt // n_segments, n_segments, c, h, w)
    out = torch.empty_like(x5)
    # shift left: frame t sees frame t+1; the last frame has none
    out[:, :-1, :fold] = x5[:, 1:, :fold]
    out[:, -1:, :fold] = 0
    # shift right: frame t sees frame t-1; the first frame has none
    out[:, 1:, fold:2 * fold] = x5[:, :-1, fold:2 * fold]
    out[:, :1, fold:2 * fold] = 0
    # keep
    out[:, :, 2 * fold:] = x5[:, :, 2 * fold:]
    return out.view(nt, c, h, w)


def shifted_pointwise_conv(x: torch.Tensor, weight: torch.Tensor, n_segments: int,
                           fold_div: int = 8) -> torch.Tensor:
    """``conv1x1(temporal_shift(x), weight)`` without materialising the shifted tensor.

    A 1x1 convolution of a channels-last tensor is a matrix product ``X (pixels, C) @ W.T``, and
    it is linear in the channels: the unshifted channels are multiplied in place (a strided view,
    no copy) and each shifted fold adds its product into the output rows of the neighbouring
    frame. Same FLOPs as the plain convolution, no copy of the input; the result is channels-last.
    """
    nt, c, h, w = x.shape
    t, hw, fold = n_segments, h * w, c // fold_div
    out_channels = weight.shape[0]
    w2 = weight.reshape(out_channels, c)
    pixels = x.permute(0, 2, 3, 1).reshape(nt * hw, c)  # a view for channels-last input
    y = pixels[:, 2 * fold:] @ w2[:, 2 * fold:].t()  # keep
    if fold:
        left, right = w2[:, :fold].t(), w2[:, fold:2 * fold].t()
        clip = t * hw
        for start in range(0, nt * hw, clip):
            # shift left: frame f's output gets frame f+1's first fold; the last frame gets none
            y[start:start + clip - hw].addmm_(pixels[start + hw:start + clip, :fold], left)
            # shift right: frame f's output gets frame f-1's second fold; the first gets none
            y[start + hw:start + clip].addmm_(pixels[start:start + clip - hw, fold:2 * fold], right)
    return y.view(nt, h, w, out_channels).permute(0, 3, 1, 2)


def _is_plain_pointwise(conv: nn.Module) -> bool:
    return (isinstance(conv, nn.Conv2d) and conv.kernel_size == (1, 1) and conv.stride == (1, 1)
            and conv.padding == (0, 0) and conv.groups == 1 and conv.bias is None)


class TemporalShift(nn.Module):
    """A module ``net`` (a residual block's conv1) applied to the temporally shifted input.

    Placed inside the residual branch, so the identity path still carries the unshifted features
    (the paper's "residual shift", which keeps the 2D backbone's spatial features intact). When
    ``net`` is a 1x1 convolution (ResNet-50/101 bottlenecks) and the input is channels-last, the
    shift is fused into the convolution (:func:`shifted_pointwise_conv`), which saves the copy.
    """

    def __init__(self, net: nn.Module, n_segments: int, fold_div: int = 8, fused: bool = True):
        super().__init__()
        self.net = net
        self.n_segments = n_segments
        self.fold_div = fold_div
        self.fused = fused and _is_plain_pointwise(net)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (self.fused and x.is_contiguous(memory_format=torch.channels_last)
                and x.shape[0] % self.n_segments == 0):
            return shifted_pointwise_conv(x, self.net.weight, self.n_segments, self.fold_div)
        return self.net(temporal_shift(x, self.n_segments, self.fold_div))

    def extra_repr(self) -> str:
        return f"n_segments={self.n_segments}, fold_div={self.fold_div}"


def insert_temporal_shift(
    backbone: resnet.ResNet,
    n_segments: int,
    fold_div: int = 8,
    shift_every_other_in_layer3: bool = False,
) -> int:
    """Wrap conv1 of every residual block of layers 1-4 in a :class:`TemporalShift`, in place.

    With ``shift_every_other_in_layer3`` a layer of 23 blocks or more (ResNet-101's layer 3) gets
    the shift in every second block only, as in the reference code. Returns the number of shifts.
    """
    count = 0
    for name in ("layer1", "layer2", "layer3", "layer4"):
        blocks = list(getattr(backbone, name).children())
        sparse = shift_every_other_in_layer3 and len(blocks) >= _LONG_LAYER_BLOCKS
        for i, block in enumerate(blocks):
            if sparse and i % 2:
                continue
            block.conv1 = TemporalShift(block.conv1, n_segments, fold_div)
            count += 1
    return count


class TSM(nn.Module):
    """A ResNet with temporal shifts, dropout, a linear classifier and average consensus.

    Input ``(N, T, C, H, W)`` or ``(N*T, C, H, W)`` with ``T = n_segments``; output the logits
    ``(N, num_classes)``, the mean over the ``T`` per-frame logits (TSN consensus).
    """

    def __init__(
        self,
        base: resnet.ResNet,
        num_classes: int,
        n_segments: int,
        dropout: float,
        backbone: str,
        shift: bool,
    ):
        super().__init__()
        feature_dim = base.fc.in_features
        base.fc = nn.Identity()
        self.base = base
        self.dropout = nn.Dropout(p=dropout)
        self.fc = nn.Linear(feature_dim, num_classes)
        # as the reference TSM: a near-zero classifier, so training starts at the uniform
        # prediction (loss ln(classes)) instead of confidently wrong logits
        nn.init.normal_(self.fc.weight, 0.0, 0.001)
        nn.init.zeros_(self.fc.bias)
        self.n_segments = n_segments
        self.num_classes = num_classes
        self.backbone = backbone
        self.shift = shift

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = self.n_segments
        if x.dim() == 5:
            if x.shape[1] != t:
                raise ValueError(f"TSM expects {t} segments per clip, got input {tuple(x.shape)}")
            x = x.flatten(0, 1)
        elif x.dim() != 4 or x.shape[0] % t:
            raise ValueError(f"TSM expects (N, {t}, C, H, W) or (N*{t}, C, H, W), "
                             f"got {tuple(x.shape)}")
        frame_logits = self.fc(self.dropout(self.base(x)))
        return frame_logits.view(-1, t, self.num_classes).mean(dim=1)


def set_segments(model: TSM, n_segments: int) -> None:
    """Make a TSM take clips of ``n_segments`` frames from now on (the weights do not depend on T).

    Used by coarse-to-fine training, whose early epochs see fewer frames per clip.
    """
    if n_segments < 1:
        raise ValueError(f"n_segments must be positive, got {n_segments}")
    model.n_segments = n_segments
    for module in model.modules():
        if isinstance(module, TemporalShift):
            module.n_segments = n_segments


def load_imagenet_state_dict(base: resnet.ResNet, path: str | Path) -> None:
    """Load a torchvision-format ResNet state dict from ``path`` into ``base``, strictly but for fc.

    Raises ValueError naming the file when it is not a state dict or its keys or shapes do not
    match the backbone (for example weights of another depth).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ImageNet weights {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for a corrupt file
        raise ValueError(f"ImageNet weights {path}: cannot be read as a torch state dict ({e})") from e
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"ImageNet weights {path}: expected a state dict, got {type(state).__name__}")
    state = {k.removeprefix("module."): v for k, v in state.items() if not k.startswith("fc.")}
    expected = {k: v.shape for k, v in base.state_dict().items() if not k.startswith("fc.")}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k]))
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})")
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} shape mismatches (e.g. {k}: file {tuple(state[k].shape)} "
                         f"vs model {tuple(expected[k])})")
        raise ValueError(f"ImageNet weights {path} do not fit this backbone: " + "; ".join(parts))
    base.load_state_dict(state, strict=False)


#: the EfficientNet-Lite0 backbone (ImageNet weights from its wheel with
#: ``pretrained_path=PACKAGED_IMAGENET``), beside the ResNets
LITE_BACKBONE = "efficientnet_lite0"
PACKAGED_IMAGENET = "imagenet"


class LiteBackbone(nn.Module):
    """EfficientNet-Lite0 as a TSM base: ``fc`` (replaced by the TSM's own classifier) over the
    pooled features, like a torchvision ResNet."""

    def __init__(self, pretrained: bool) -> None:
        super().__init__()
        from h2r_pipeline.video_understanding.objects.efficientnet_lite import (
            EfficientNetLite0,
            pretrained_lite0,
        )

        self.net = pretrained_lite0() if pretrained else EfficientNetLite0()
        self.fc: nn.Module = self.net._fc
        self.net._fc = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.net.features(x))


def insert_lite_temporal_shift(base: LiteBackbone, n_segments: int, fold_div: int = 8) -> int:
    """Temporal shift at the input of the residual branch of every inverted-residual block
    that has a skip connection (as the TSM paper does for MobileNetV2). Returns the count."""
    count = 0
    for block in base.net._blocks:
        if block.residual:
            block.pre = TemporalShift(nn.Identity(), n_segments, fold_div, fused=False)
            count += 1
    return count


def _widen_lite_stem(base: LiteBackbone, in_channels: int) -> None:
    """``widen_stem`` for the Lite0 stem (RGB filters kept, extra channels their mean)."""
    if in_channels < 3:
        raise ValueError(f"in_channels must be at least 3, got {in_channels}")
    from h2r_pipeline.video_understanding.objects.efficientnet_lite import SameConv2d

    old = base.net._conv_stem
    new = SameConv2d(in_channels, old.out_channels, old.kernel_size, old.stride, bias=False)
    with torch.no_grad():
        new.weight[:, :3] = old.weight
        new.weight[:, 3:] = old.weight.mean(dim=1, keepdim=True)
    base.net._conv_stem = new


def _make_lite_tsm(num_classes: int, n_segments: int, shift: bool, dropout: float,
                   pretrained_path: str | Path | None, fold_div: int, in_channels: int) -> TSM:
    if pretrained_path not in (None, PACKAGED_IMAGENET):
        raise ValueError(f"{LITE_BACKBONE} takes its ImageNet weights from its package: "
                         f"pretrained_path must be {PACKAGED_IMAGENET!r} or None, got "
                         f"{pretrained_path!r}")
    base = LiteBackbone(pretrained=pretrained_path == PACKAGED_IMAGENET)
    if in_channels != 3:
        _widen_lite_stem(base, in_channels)
    if shift:
        insert_lite_temporal_shift(base, n_segments, fold_div)
    return TSM(base, num_classes, n_segments, dropout, LITE_BACKBONE, shift)


def make_tsm(
    backbone: str,
    num_classes: int,
    n_segments: int = 8,
    shift: bool = True,
    dropout: float = 0.5,
    pretrained_path: str | Path | None = None,
    fold_div: int = 8,
    shift_every_other_in_layer3: bool = False,
    zero_init_residual: bool = False,
    in_channels: int = 3,
) -> TSM:
    """Build a TSM (``shift=True``) or its TSN baseline (``shift=False``) on a torchvision ResNet.

    ``backbone`` is one of ``resnet18``, ``resnet34``, ``resnet50``, ``resnet101`` or
    ``efficientnet_lite0`` (shifts in its inverted-residual blocks; ``pretrained_path`` then
    ``"imagenet"`` for the packaged weights);
    ``n_segments`` is the frames per clip (8 in the paper, 16 in the authors' SSv2 model);
    ``pretrained_path`` is an optional local torchvision ImageNet state dict (the fc is skipped);
    ``zero_init_residual`` starts each residual branch's last BN at zero (every block begins as
    the identity: Goyal et al., 2017), which speeds up training from scratch. ``in_channels``
    other than 3 widens the stem for inputs such as RGB plus frame differences; ImageNet weights
    then fill the RGB channels and the extra ones get their mean (TSN's cross-modality init).
    """
    if num_classes < 1 or n_segments < 1:
        raise ValueError(f"num_classes and n_segments must be positive, got {num_classes}, {n_segments}")
    if backbone == LITE_BACKBONE:
        return _make_lite_tsm(num_classes, n_segments, shift, dropout, pretrained_path, fold_div,
                              in_channels)
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; expected one of "
                         f"{', '.join([*BACKBONES, LITE_BACKBONE])}")
    base = BACKBONES[backbone](weights=None, zero_init_residual=zero_init_residual)
    if pretrained_path is not None:
        load_imagenet_state_dict(base, pretrained_path)
    if in_channels != 3:
        widen_stem(base, in_channels)
    if shift:
        insert_temporal_shift(base, n_segments, fold_div, shift_every_other_in_layer3)
    return TSM(base, num_classes, n_segments, dropout, backbone, shift)


def widen_stem(base: resnet.ResNet, in_channels: int) -> None:
    """Give the ResNet's first convolution ``in_channels`` inputs, keeping its RGB filters.

    Channels beyond the third start as the mean of the RGB filters (TSN's cross-modality
    initialisation), so ImageNet weights still help a network fed extra channels.
    """
    if in_channels < 3:
        raise ValueError(f"in_channels must be at least 3, got {in_channels}")
    old = base.conv1
    new = nn.Conv2d(in_channels, old.out_channels, old.kernel_size, old.stride, old.padding,
                    bias=old.bias is not None)
    with torch.no_grad():
        new.weight[:, :3] = old.weight
        new.weight[:, 3:] = old.weight.mean(dim=1, keepdim=True)
    base.conv1 = new


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
