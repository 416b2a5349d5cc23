"""TSM on EfficientNet-Lite0: temporal shift in the inverted-residual blocks, ImageNet weights
from the packaged state dict."""

import pytest
import torch

from h2r_pipeline.video_understanding.actions.tsm import (
    LITE_BACKBONE,
    PACKAGED_IMAGENET,
    TemporalShift,
    make_tsm,
    set_segments,
)
from h2r_pipeline.video_understanding.objects.efficientnet_lite import weights_path


@pytest.fixture(scope="module")
def model():
    torch.set_num_threads(1)
    return make_tsm(LITE_BACKBONE, 10, n_segments=4, pretrained_path=PACKAGED_IMAGENET).eval()


def test_packaged_imagenet_weights_are_loaded(model):
    state = torch.load(weights_path(), map_location="cpu", weights_only=True)
    assert torch.equal(model.base.net._conv_stem.weight, state["_conv_stem.weight"])
    assert torch.equal(model.base.net._blocks[15]._project_conv.weight,
                       state["_blocks.15._project_conv.weight"])
    assert model.fc.out_features == 10 and model.fc.in_features == 1280


def test_shift_sits_in_every_block_with_a_skip(model):
    blocks = list(model.base.net._blocks)
    shifted = [isinstance(b.pre, TemporalShift) for b in blocks]
    assert shifted == [b.residual for b in blocks]
    assert sum(shifted) == 9  # Lite0 has 9 inverted-residual blocks with an identity skip


def test_frames_exchange_information_only_with_the_shift(model):
    x = torch.randn(1, 4, 3, 64, 64)
    y = x.clone()
    y[0, 3] += 1.0  # change the last frame only
    with torch.no_grad():
        fa = model.base(x.flatten(0, 1))
        fb = model.base(y.flatten(0, 1))
    assert not torch.allclose(fa[0:3], fb[0:3])  # earlier frames see it through the shift
    tsn = make_tsm(LITE_BACKBONE, 10, n_segments=4, shift=False).eval()
    with torch.no_grad():
        ga, gb = tsn.base(x.flatten(0, 1)), tsn.base(y.flatten(0, 1))
    assert torch.allclose(ga[0:3], gb[0:3])


def test_clip_logits_and_segment_changes(model):
    with torch.no_grad():
        out = model(torch.randn(2, 4, 3, 64, 64))
    assert out.shape == (2, 10)
    m = make_tsm(LITE_BACKBONE, 10, n_segments=8, in_channels=5)
    set_segments(m, 2)
    assert all(t.n_segments == 2 for t in m.modules() if isinstance(t, TemporalShift))
    assert m(torch.randn(1, 2, 5, 32, 32)).shape == (1, 10)


def test_lite_backbone_refuses_a_foreign_weight_file(tmp_path):
    with pytest.raises(ValueError, match="imagenet"):
        make_tsm(LITE_BACKBONE, 10, pretrained_path=str(tmp_path / "resnet.pth"))
