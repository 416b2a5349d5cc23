"""The optional model paths of the interacted-objects chain, through real materialisations: the
learned hand-object detector (``hoi_detector_model``, used by ``hand_object_crops`` with backend
``torchvision``) and the LLaVA namer in ``object_names``."""

import json
import math
from pathlib import Path

import dagster as dg
import pandas as pd
import pytest
from tiny_llava import save_tiny_llava

from h2r_pipeline import splits
from h2r_pipeline.defs import actions, ingest, object_backends, object_models, objects, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.defs.held_out import held_out_rows
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager
from h2r_pipeline.synthetic import SynthConfig, generate_batch
from h2r_pipeline.video_understanding.hoi import detection_metrics
from h2r_pipeline.video_understanding.hoi import learned as hoi_learned
from h2r_pipeline.video_understanding.objects.llava_namer import LlavaNamer, parse_answer
from h2r_pipeline.video_understanding.video.clips import read_frame
from h2r_pipeline.vocabulary import categories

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
    res = _materialise(root, instance, ["raw_videos", "rejected_videos", "annotations",
                                        "downsampled_clips", "keyframes"], BATCH)
    assert res.success
    return root, instance


def test_torchvision_crops_need_then_use_the_trained_hoi_detector(prepared):
    root, instance = prepared
    tv = {"hand_object_crops": {"config": {"backend": "torchvision"}}}
    res = _materialise(root, instance, ["hand_object_crops"], BATCH, tv)
    assert not res.success and "hoi_detector_job" in _failure_text(res)

    res = _materialise(root, instance, ["hoi_detector_model"],
                       ops={"hoi_detector_model": {"config": {"allow_training": True}}})
    assert res.success
    meta = res.asset_materializations_for_node("hoi_detector_model")[0].metadata
    assert meta["source"].value == "trained" and meta["train_frames"].value > 0
    assert meta["test_frames"].value > 0
    card = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM hoi_detector_model")
    checkpoint = Path(card["checkpoint"][0])
    # the recorded AP is that of the saved checkpoint on the test split's keyframes, recomputed
    # here from the checkpoint (2 smoke steps leave it near 0: the number, not its size, is
    # what this checks); the test keyframes have hands and objects, so it is defined
    paths = H2RPaths(root=str(root))
    kf = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM keyframes")
    rv = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM raw_videos")
    test, truth = object_models.labelled_keyframes(paths, rv, kf, "test", 240)
    assert len(test) == meta["test_frames"].value
    clips = {}
    for key, fi, p in test:
        clips.setdefault(key, []).append((fi, read_frame(p)))
    det = hoi_learned.TorchvisionHOIDetector.load(checkpoint,
                                                  hand_threshold=object_models.AP_SCORE_THRESHOLD,
                                                  object_threshold=object_models.AP_SCORE_THRESHOLD)
    ap = detection_metrics.evaluate_frames(det, clips, truth)
    for kind in ("hand", "object"):
        assert not math.isnan(ap[f"ap50_{kind}"])
        assert meta[f"ap50_{kind}"].value == pytest.approx(ap[f"ap50_{kind}"], abs=1e-9)
    assert checkpoint.is_file() and "artifacts" in checkpoint.parts
    pointer = json.loads(object_backends.hoi_detector_pointer(H2RPaths(root=str(root))).read_text())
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

    llava = tmp_path / "llava"
    save_tiny_llava(llava, seed=1)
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
    # each stored phrase is what the model answered for that crop, parsed back: asked again
    # here, crop by crop, with the role's categories first and then all
    namer = LlavaNamer.load(llava)
    crops = [read_frame(p) for p in selected["crop_path"]]
    answers = namer.answer(crops, list(selected["role"]))
    by_crop = {(r.video_id, r.role): r for r in names.itertuples()}
    for s, (text, _) in zip(selected.itertuples(), answers, strict=True):
        r = by_crop[(s.video_id, s.role)]
        cats = [c.name for c in categories(role=s.role)]
        expected = parse_answer(text, cats) or parse_answer(text) or ""
        cands = json.loads(r.candidates)
        assert r.phrase == expected, f"{s.video_id} {s.role}: stored {r.phrase!r}, model said {text!r}"
        assert cands == ([[expected, pytest.approx(cands[0][1])]] if expected else [])

    res = _materialise(root, instance, ["object_names"], BATCH,
                       {"object_names": {"config": {"namer": "gpt"}}})
    assert not res.success and "unknown namer" in _failure_text(res)


def test_a_namer_trained_in_a_run_records_its_batches_and_generator_seeds(prepared):
    """The held-out check of command_bleu refuses a batch rendered with a seed the namer was
    trained on; it can only if the namer's trained_on.json carries those seeds (they live in
    the annotations asset, not in raw_videos)."""
    root, instance = prepared
    res = _materialise(root, instance, ["object_namer_model"],
                       ops={"object_namer_model": {"config": {"reuse_committed": False}}})
    assert res.success
    checkpoint = res.output_for_node("object_namer_model").iloc[0]["checkpoint"]
    labels = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM annotations")
    train = labels[labels["split"] == "train"]
    assert len(train)
    record = splits.read_trained_on(checkpoint)["batches"][BATCH]
    assert record["splits"] == ["train"]
    assert record["seeds"] == sorted({int(x) for x in train["seed"]})
    # another batch rendered with a training video's seed is not held out from the namer
    again = pd.DataFrame([{"partition": "again", "video_id": "x", "split": "test",
                           "seed": int(train["seed"].iloc[0])}])
    kept, overlaps = held_out_rows(again, again, checkpoint, "the object namer")
    assert kept.empty and "generator seed" in overlaps[0]
