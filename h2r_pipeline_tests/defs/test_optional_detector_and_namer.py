"""The optional model paths of the interacted-objects chain, through real materialisations: the
learned hand-object detector (``hoi_detector_model``, used by ``hand_object_crops`` with backend
``torchvision``) and the LLaVA namer in ``object_names``."""

import json
from pathlib import Path

import dagster as dg
import pytest

from h2r_pipeline.defs import actions, ingest, objects, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager
from h2r_pipeline.synthetic import SynthConfig, generate_batch
from h2r_pipeline.video_understanding.object_naming import closed_vocabulary_prompt, parse_answer
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS

BATCH = "mini"
ASSETS = dg.load_assets_from_modules([ingest, video, actions, objects])


def _materialise(root: Path, instance, names: list[str], partition: str | None = None,
                 ops: dict | None = None):
    return dg.materialize(
        ASSETS, selection=dg.AssetSelection.assets(*names), partition_key=partition,
        instance=instance, raise_on_error=False,
        resources={"io_manager": ParquetIOManager(root=str(root)),
                   "paths": H2RPaths(root=str(root)), "profile": H2RProfile(name="smoke")},
        run_config={"ops": ops} if ops else None,
    )


def _failure_text(res) -> str:
    """The messages of the failed steps' errors and of their causes."""
    texts = []
    for e in res.all_events:
        if e.event_type_value == "STEP_FAILURE":
            err = e.event_specific_data.error
            while err is not None:
                texts.append(str(err.message))
                err = err.cause
    return " ".join(texts)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("optional") / "data"
    generate_batch(root / "raw" / BATCH, SynthConfig(n_videos=6, seed=4, size=(160, 120), fps=10,
                                                     test_fraction=0.5))
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [BATCH])
    res = _materialise(root, instance, ["raw_videos", "rejected_videos", "downsampled_clips",
                                        "keyframes"], BATCH)
    assert res.success
    return root, instance


def test_torchvision_crops_need_then_use_the_trained_hoi_detector(prepared):
    root, instance = prepared
    tv = {"hand_object_crops": {"config": {"backend": "torchvision"}}}
    res = _materialise(root, instance, ["hand_object_crops"], BATCH, tv)
    assert not res.success and "hoi_detector_job" in _failure_text(res)

    res = _materialise(root, instance, ["hoi_detector_model"])
    assert res.success
    meta = res.asset_materializations_for_node("hoi_detector_model")[0].metadata
    assert meta["source"].value == "trained" and meta["train_frames"].value > 0
    assert meta["test_frames"].value > 0
    for kind in ("hand", "object"):
        assert 0.0 <= meta[f"ap50_{kind}"].value <= 1.0
    card = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM hoi_detector_model")
    checkpoint = Path(card["checkpoint"][0])
    assert checkpoint.is_file() and "artifacts" in checkpoint.parts
    pointer = json.loads(objects.hoi_detector_pointer(H2RPaths(root=str(root))).read_text())
    assert pointer["checkpoint"] == str(checkpoint)

    res = _materialise(root, instance, ["hand_object_crops"], BATCH, tv)
    assert res.success
    crops = res.asset_materializations_for_node("hand_object_crops")[0].metadata
    assert crops["backend"].value == "torchvision"

    # a user's local checkpoint is registered instead of training
    res = _materialise(root, instance, ["hoi_detector_model"],
                       ops={"hoi_detector_model": {"config": {"checkpoint": str(checkpoint)}}})
    assert res.success
    meta = res.asset_materializations_for_node("hoi_detector_model")[0].metadata
    assert meta["source"].value == "local" and meta["train_frames"].value == 0

    res = _materialise(root, instance, ["hoi_detector_model"],
                       ops={"hoi_detector_model": {"config": {"checkpoint": str(root / "no.pt")}}})
    assert not res.success and "no.pt" in _failure_text(res)


def _tiny_llava(folder: Path) -> Path:
    """A randomly initialised LLaVA with a word-level tokenizer over the prompt's words."""
    import torch
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
        PreTrainedTokenizerFast,
    )

    torch.manual_seed(1)
    words = ["<unk>", "<pad>", "<s>", "</s>", "<image>", "USER:", "ASSISTANT:", "the"]
    words += closed_vocabulary_prompt().replace(",", " ").replace(".", " ").split()
    words += [*COLOURS, *CATEGORIES]
    vocab = {w: i for i, w in enumerate(dict.fromkeys(words))}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>",
                                        pad_token="<pad>", bos_token="<s>", eos_token="</s>",
                                        extra_special_tokens={"image_token": "<image>"})
    processor = LlavaProcessor(
        image_processor=CLIPImageProcessor(size={"shortest_edge": 16},
                                           crop_size={"height": 16, "width": 16}),
        tokenizer=tokenizer, patch_size=8, vision_feature_select_strategy="default",
        num_additional_image_tokens=1)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=8, intermediate_size=16, num_hidden_layers=1,
                                       num_attention_heads=2, image_size=16, patch_size=8),
        text_config=LlamaConfig(vocab_size=len(vocab), hidden_size=8, intermediate_size=16,
                                num_hidden_layers=1, num_attention_heads=2,
                                num_key_value_heads=2, max_position_embeddings=256),
        image_token_id=vocab["<image>"], vision_feature_layer=-1,
        vision_feature_select_strategy="default")
    LlavaForConditionalGeneration(config).save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


def test_object_names_with_a_local_llava(prepared, tmp_path):
    root, instance = prepared
    res = _materialise(root, instance, ["hand_object_crops", "selected_objects"], BATCH)
    assert res.success
    res = _materialise(root, instance, ["object_namer_model"],
                       ops={"object_namer_model": {"config": {"reuse_committed": False}}})
    assert res.success

    res = _materialise(root, instance, ["object_names"], BATCH,
                       {"object_names": {"config": {"namer": "llava"}}})
    assert not res.success and "llava_path" in _failure_text(res)

    llava = _tiny_llava(tmp_path / "llava")
    res = _materialise(root, instance, ["object_names"], BATCH,
                       {"object_names": {"config": {"namer": "llava",
                                                    "llava_path": str(llava)}}})
    assert res.success
    meta = res.asset_materializations_for_node("object_names")[0].metadata
    assert meta["namer"].value == "llava"
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    names = cat.query("SELECT * FROM object_names")
    selected = cat.query("SELECT * FROM selected_objects")
    assert len(names) == len(selected) > 0
    for r in names.itertuples():
        cands = json.loads(r.candidates)
        assert len(cands) <= 1  # LLaVA gives one answer, or none when it does not parse
        assert (r.phrase == "" and not cands) or (parse_answer(r.phrase) == r.phrase
                                                  and cands[0][0] == r.phrase)

    res = _materialise(root, instance, ["object_names"], BATCH,
                       {"object_names": {"config": {"namer": "gpt"}}})
    assert not res.success and "unknown namer" in _failure_text(res)
