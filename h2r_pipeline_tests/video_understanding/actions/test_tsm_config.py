"""Tests of the TSM run configuration (tsm_config.py) and its profiles (settings.TSM_PROFILES)."""

from __future__ import annotations

from dataclasses import fields, replace

import pytest

from h2r_pipeline.settings import PROFILES, TSM_PROFILES, TSMProfile
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig


def test_profiles_follow_the_issue_and_scale_lr_with_the_batch():
    quick = TrainConfig.profile("quick")
    assert (quick.backbone, quick.size, quick.n_segments) == ("efficientnet_lite0", 112, 8)
    assert (quick.pretrained_path, quick.modality) == ("imagenet", "rgb_diff")
    paper = TrainConfig.profile("paper")
    assert (paper.backbone, paper.size, paper.n_segments) == ("resnet50", 224, 8)
    assert paper.lr == pytest.approx(0.01) and paper.lr_steps == (20, 40) and paper.epochs == 50
    assert (paper.weight_decay, paper.dropout, paper.clip_grad) == (1e-4, 0.5, 20.0)
    assert (paper.optimizer, paper.momentum, paper.bf16) == ("sgd", 0.9, False)
    assert replace(paper, batch_size=16).lr == pytest.approx(0.0025)
    assert TrainConfig.profile("paper", backbone="resnet101").backbone == "resnet101"
    with pytest.raises(ValueError, match="unknown profile"):
        TrainConfig.profile("huge")
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")
    assert TrainConfig.from_dict(quick.to_dict()) == quick


def test_an_epochs_override_keeps_the_profiles_share_of_coarse_epochs():
    assert TrainConfig.profile("quick").coarse_epochs == 3
    assert TrainConfig.profile("quick", epochs=2).coarse_epochs == 1  # the demo's short run
    assert TrainConfig.profile("quick", epochs=1).coarse_epochs == 0
    assert TrainConfig.profile("quick", epochs=28).coarse_epochs == 8
    assert TrainConfig.profile("quick", epochs=5, coarse_epochs=0).coarse_epochs == 0
    assert TrainConfig.profile("paper", epochs=3).coarse_epochs == 0


def test_profile_registry_names_every_run_profile_and_sets_only_trainconfig_fields():
    assert tuple(TSM_PROFILES) == PROFILES
    types = {f.name: f.type for f in fields(TrainConfig)}
    for key, annotation in TSMProfile.__annotations__.items():  # typed as TrainConfig types it
        assert types[key] == getattr(annotation, "__forward_arg__", annotation), key
    reference = TrainConfig()
    for name, prof in TSM_PROFILES.items():
        config = TrainConfig.profile(name)
        assert all(getattr(config, k) == v for k, v in prof.items()), name
        unset = set(types) - set(prof) - {"class_names"}  # every other field: the reference
        assert all(getattr(config, k) == getattr(reference, k) for k in unset), name
    with pytest.raises(TypeError):
        TSM_PROFILES["quick"]["epochs"] = 3  # type: ignore[index]


def test_bf16_autocast_runs_only_where_the_hardware_computes_bf16(monkeypatch):
    import torch

    from h2r_pipeline.video_understanding.actions import tsm_config

    cpu = torch.device("cpu")
    quick, paper = TrainConfig.profile("quick"), TrainConfig.profile("paper")
    assert quick.bf16 and not paper.bf16
    net = torch.nn.Linear(4, 2)
    x = torch.ones(1, 4)
    for native in (False, True):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda n=native: n)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
        assert tsm_config.native_bf16(cpu) is native
        assert tsm_config.use_bf16(quick, cpu) is native and not tsm_config.use_bf16(paper, cpu)
        with tsm_config.autocast(quick, cpu):
            # emulated bf16 (no AMX, no AVX-512 BF16) is far slower than fp32: stay in fp32
            assert net(x).dtype == (torch.bfloat16 if native else torch.float32)
        with tsm_config.autocast(paper, cpu):
            assert net(x).dtype == torch.float32
    assert not tsm_config.native_bf16(torch.device("meta"))


def test_the_quick_profile_builds_its_lite0_tsm_for_the_rgb_diff_input():
    import torch

    from h2r_pipeline.video_understanding.actions.clip_dataset import MODALITY_CHANNELS
    from h2r_pipeline.video_understanding.actions.tsm_config import build_model

    cfg = TrainConfig.profile("quick")
    model = build_model(cfg).eval()
    assert (model.backbone, model.shift) == ("efficientnet_lite0", True)
    x = torch.zeros(2 * cfg.n_segments, MODALITY_CHANNELS[cfg.modality], 64, 64)
    with torch.no_grad():
        assert model(x).shape == (2, len(cfg.class_names))
    with pytest.raises(RuntimeError):  # a 3-channel clip does not fit the widened stem
        model(torch.zeros(cfg.n_segments, 3, 64, 64))
