"""Tests of the temporal shift and the TSM / TSN factory (tsm.py)."""

from __future__ import annotations

import math

import pytest
import torch
from torchvision.models import resnet18, resnet34

from h2r_pipeline.video_understanding.actions.tsm import (
    TemporalShift,
    count_parameters,
    insert_temporal_shift,
    make_tsm,
    set_segments,
    shifted_pointwise_conv,
    temporal_shift,
)


def _clip_tensor(n: int, t: int, c: int) -> torch.Tensor:
    """(N*T, C, 1, 1) whose value encodes (clip, frame, channel) as 100*clip + 10*frame + channel."""
    x = torch.zeros(n, t, c, 1, 1)
    for i in range(n):
        for f in range(t):
            for ch in range(c):
                x[i, f, ch] = 100 * i + 10 * f + ch
    return x.view(n * t, c, 1, 1)


def test_temporal_shift_moves_one_fold_each_way_with_zero_ends():
    n, t, c = 2, 4, 16  # fold = 2: channels 0-1 from t+1, 2-3 from t-1, 4-15 unchanged
    x = _clip_tensor(n, t, c)
    y = temporal_shift(x, n_segments=t, fold_div=8).view(n, t, c)
    x5 = x.view(n, t, c)
    for i in range(n):
        for f in range(t):
            for ch in range(2):
                expect = x5[i, f + 1, ch] if f < t - 1 else torch.tensor(0.0)
                assert y[i, f, ch] == expect
            for ch in range(2, 4):
                expect = x5[i, f - 1, ch] if f > 0 else torch.tensor(0.0)
                assert y[i, f, ch] == expect
            assert torch.equal(y[i, f, 4:], x5[i, f, 4:])
    # clips never exchange frames: clip 1's values all lie in [100, 200)
    assert ((y[1] == 0) | (y[1] >= 100)).all()
    assert x.view(n, t, c)[0, 0, 0] == 0 and x.view(n, t, c)[0, 1, 0] == 10  # input untouched


def test_temporal_shift_gradient_reaches_every_used_input_and_not_the_dropped_ones():
    n, t, c = 1, 3, 8  # fold = 1
    x = torch.randn(n * t, c, 2, 2, requires_grad=True)
    temporal_shift(x, t, fold_div=8).sum().backward()
    g = x.grad.view(n, t, c, 2, 2)
    assert torch.all(g[0, 0, 0] == 0)  # frame 0's channel 0 is shifted out to the left
    assert torch.all(g[0, -1, 1] == 0)  # the last frame's channel 1 is shifted out to the right
    assert torch.all(g[0, 1:, 0] == 1) and torch.all(g[0, :-1, 1] == 1)
    assert torch.all(g[0, :, 2:] == 1)


def test_temporal_shift_rejects_a_batch_that_is_not_whole_clips():
    with pytest.raises(ValueError, match="not a multiple"):
        temporal_shift(torch.zeros(7, 8, 1, 1), n_segments=4)


def test_fused_pointwise_shift_matches_shift_then_conv_in_outputs_and_gradients():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(32, 8, 1, bias=False)
    x = torch.randn(2 * 4, 32, 5, 3).contiguous(memory_format=torch.channels_last)
    x_plain = x.detach().clone().requires_grad_(True)
    x_fused = x.detach().clone().requires_grad_(True)
    plain = conv(temporal_shift(x_plain, 4))
    g = torch.randn_like(plain)
    (plain * g).sum().backward()
    w_grad_plain = conv.weight.grad.clone()
    conv.weight.grad = None
    fused = shifted_pointwise_conv(x_fused, conv.weight, 4)
    (fused * g).sum().backward()
    assert torch.allclose(fused, plain, atol=1e-5)
    assert torch.allclose(x_fused.grad, x_plain.grad, atol=1e-5)
    assert torch.allclose(conv.weight.grad, w_grad_plain, atol=1e-4)
    # the module takes the fused path for channels-last input and gives the same result
    module = TemporalShift(conv, 4)
    assert module.fused
    with torch.no_grad():
        assert torch.allclose(module(x), conv(temporal_shift(x, 4)), atol=1e-5)
    assert not TemporalShift(torch.nn.Conv2d(32, 8, 3, padding=1), 4).fused


def test_shift_wraps_conv1_of_every_block_and_every_other_block_in_long_layers():
    m18 = make_tsm("resnet18", 10)
    shifts = [m for m in m18.modules() if isinstance(m, TemporalShift)]
    assert len(shifts) == 8  # 2 blocks in each of layers 1-4
    assert all(isinstance(blk.conv1, TemporalShift) for blk in m18.base.layer3)
    assert not isinstance(m18.base.conv1, TemporalShift)  # the stem is not shifted
    from torchvision.models import resnet101

    base = resnet101(weights=None)
    assert insert_temporal_shift(base, 8, shift_every_other_in_layer3=True) == 3 + 4 + 12 + 3


def test_tsm_and_tsn_have_the_same_parameters():
    tsm = make_tsm("resnet18", 10, shift=True)
    tsn = make_tsm("resnet18", 10, shift=False)
    assert count_parameters(tsm) == count_parameters(tsn)
    assert not any(isinstance(m, TemporalShift) for m in tsn.modules())


@pytest.mark.parametrize("segments", [8, 16])
def test_forward_gives_consensus_logits_per_clip(segments):
    torch.manual_seed(0)
    model = make_tsm("resnet18", 10, n_segments=segments).eval()
    x = torch.randn(2, segments, 3, 32, 32)
    with torch.no_grad():
        out5 = model(x)
        out4 = model(x.flatten(0, 1))
    assert out5.shape == (2, 10)
    assert torch.allclose(out5, out4)
    with pytest.raises(ValueError, match=f"{segments} segments"):
        model(torch.randn(1, segments // 2, 3, 32, 32))


def test_tsm_sees_frame_order_and_tsn_does_not():
    torch.manual_seed(0)
    x = torch.randn(1, 8, 3, 32, 32)
    reverse = x.flip(1)
    tsn = make_tsm("resnet18", 10, shift=False).eval()
    tsm = make_tsm("resnet18", 10, shift=True).eval()
    with torch.no_grad():  # per-frame features, as the new classifier starts near zero
        f_tsn, f_tsn_rev = tsn.base(x.flatten(0, 1)), tsn.base(reverse.flatten(0, 1))
        f_tsm, f_tsm_rev = tsm.base(x.flatten(0, 1)), tsm.base(reverse.flatten(0, 1))
    assert torch.allclose(f_tsn.mean(0), f_tsn_rev.mean(0), atol=1e-5)
    assert not torch.allclose(f_tsm.mean(0), f_tsm_rev.mean(0), atol=1e-3)


def test_set_segments_makes_a_model_act_as_one_built_for_that_clip_length():
    torch.manual_seed(0)
    long = make_tsm("resnet18", 10, n_segments=8).eval()
    short = make_tsm("resnet18", 10, n_segments=4).eval()
    short.load_state_dict(long.state_dict())
    x = torch.randn(2, 4, 3, 32, 32)
    with pytest.raises(ValueError, match="8 segments"):
        long(x)
    set_segments(long, 4)
    assert all(m.n_segments == 4 for m in long.modules() if isinstance(m, TemporalShift))
    with torch.no_grad():
        assert torch.allclose(long(x), short(x), atol=1e-6)
    with pytest.raises(ValueError, match="positive"):
        set_segments(long, 0)


def test_new_classifier_starts_at_the_uniform_prediction():
    # the reference TSM initialises its new fc with std 0.001: the first loss is ln(classes),
    # not the confidently wrong ~2.5-3 of a default-initialised head on a from-scratch backbone
    torch.manual_seed(0)
    model = make_tsm("resnet18", 10, n_segments=4).train()
    assert model.fc.weight.std() < 0.002 and torch.all(model.fc.bias == 0)
    x = torch.randn(3, 4, 3, 32, 32)
    with torch.no_grad():
        loss = torch.nn.functional.cross_entropy(model(x), torch.tensor([0, 4, 9]))
    assert loss.item() == pytest.approx(math.log(10), abs=0.02)


def test_zero_init_residual_makes_every_block_start_as_the_identity():
    model = make_tsm("resnet18", 10, zero_init_residual=True)
    assert all(torch.all(blk.bn2.weight == 0) for layer in
               (model.base.layer1, model.base.layer2, model.base.layer3, model.base.layer4)
               for blk in layer)
    assert torch.all(make_tsm("resnet18", 10).base.layer1[0].bn2.weight == 1)


def test_imagenet_state_dict_from_a_local_file_initialises_the_backbone(tmp_path):
    torch.manual_seed(123)
    donor = resnet18(weights=None)
    path = tmp_path / "resnet18-imagenet.pth"
    torch.save(donor.state_dict(), path)
    model = make_tsm("resnet18", 10, pretrained_path=path)
    assert torch.equal(model.base.conv1.weight, donor.conv1.weight)
    assert torch.equal(model.base.layer2[1].conv1.net.weight, donor.layer2[1].conv1.weight)
    assert torch.equal(model.base.layer4[0].bn2.running_var, donor.layer4[0].bn2.running_var)
    assert model.fc.out_features == 10  # the ImageNet classifier is not loaded


def test_a_wider_stem_keeps_the_imagenet_rgb_filters_and_averages_them_for_extra_channels(
        tmp_path):
    torch.manual_seed(5)
    donor = resnet18(weights=None)
    path = tmp_path / "resnet18-imagenet.pth"
    torch.save(donor.state_dict(), path)
    model = make_tsm("resnet18", 10, n_segments=2, pretrained_path=path, in_channels=5)
    w = model.base.conv1.weight
    assert w.shape == (64, 5, 7, 7)
    assert torch.equal(w[:, :3], donor.conv1.weight)
    mean = donor.conv1.weight.mean(dim=1)
    assert torch.allclose(w[:, 3], mean) and torch.allclose(w[:, 4], mean)
    assert model(torch.randn(1, 2, 5, 32, 32)).shape == (1, 10)
    with pytest.raises(ValueError, match="in_channels"):
        make_tsm("resnet18", 10, in_channels=1)


def test_wrong_imagenet_file_fails_naming_the_file(tmp_path):
    wrong = tmp_path / "resnet34-imagenet.pth"
    torch.save(resnet34(weights=None).state_dict(), wrong)
    with pytest.raises(ValueError, match="resnet34-imagenet.pth.*do not fit"):
        make_tsm("resnet18", 10, pretrained_path=wrong)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pth"):
        make_tsm("resnet18", 10, pretrained_path=junk)
    with pytest.raises(FileNotFoundError, match="absent.pth"):
        make_tsm("resnet18", 10, pretrained_path=tmp_path / "absent.pth")


def test_unknown_backbone_is_rejected():
    with pytest.raises(ValueError, match="resnet18"):
        make_tsm("vgg16", 10)
