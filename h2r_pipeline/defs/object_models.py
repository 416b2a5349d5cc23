"""Training data and training of the object chain's models (the embedded namer and the
learned hand-object detector), for the ``object_namer_model`` and ``hoi_detector_model``
assets: which videos train, their crops and keyframes with ground truth, and the test AP."""

import dataclasses
from pathlib import Path

import dagster as dg
import numpy as np
import pandas as pd

from h2r_pipeline.defs.common import H2RPaths
from h2r_pipeline.video_understanding.hoi import detection_metrics
from h2r_pipeline.video_understanding.hoi import learned as hoi_learned
from h2r_pipeline.video_understanding.objects import object_naming
from h2r_pipeline.video_understanding.video.clips import read_frame

#: per-frame ground truth that synthetic batches carry
FRAME_TRUTH = "frame_truth.parquet"


def frame_truth(paths: H2RPaths, batch: str) -> pd.DataFrame | None:
    """The batch's per-frame ground-truth boxes, or None for a batch without them."""
    f = paths.data.batch_dir(batch) / FRAME_TRUTH
    return pd.read_parquet(f) if f.is_file() else None


def train_videos(videos: pd.DataFrame, batches: list[str]) -> pd.DataFrame:
    """The ``train`` split's rows of ``batches`` (all batches when empty)."""
    rv = videos[videos["split"] == "train"]
    if batches:
        rv = rv[rv["partition"].isin(batches)]
    return rv


def with_seeds(raw_videos: pd.DataFrame, annotations: pd.DataFrame) -> pd.DataFrame:
    """``raw_videos`` with each video's generator ``seed`` from ``annotations`` (the held-out
    check needs the seeds a model was trained on; raw_videos carries no labels)."""
    rv = raw_videos.drop(columns=["seed"], errors="ignore")
    if "seed" not in annotations or annotations.empty:
        return rv.assign(seed=pd.NA)
    seeds = annotations[["partition", "video_id", "seed"]].drop_duplicates(
        ["partition", "video_id"])
    return rv.merge(seeds, on=["partition", "video_id"], how="left")


def namer_crops(paths: H2RPaths, train: pd.DataFrame) -> object_naming.LabelledCrops:
    """Labelled object crops of the training videos, from their batches' frame truth."""
    data = object_naming.LabelledCrops()
    for batch, group in train.groupby("partition"):
        truth = frame_truth(paths, str(batch))
        if truth is None:
            continue
        for v in group.itertuples():
            data.extend(object_naming.crops_from_truth(v.path, truth[truth["video_id"] == v.video_id]))
    return data


#: lowest box score that enters the AP of hoi_detector_model
AP_SCORE_THRESHOLD = 0.05


def labelled_keyframes(paths: H2RPaths, raw_videos: pd.DataFrame, keyframes: pd.DataFrame,
                       split: str, limit: int) -> tuple[list[tuple[str, int, str]], pd.DataFrame]:
    """(clip key, frame index, keyframe image path) of a split's keyframes that have ground
    truth, evenly thinned to ``limit``, and that truth with the clip key in ``video_id``."""
    items, truths = [], []
    for batch, group in raw_videos[raw_videos["split"] == split].groupby("partition"):
        truth = frame_truth(paths, str(batch))
        if truth is None:
            continue
        kf = keyframes[(keyframes["partition"] == batch)
                       & keyframes["video_id"].isin(set(group["video_id"]))]
        for r in kf.sort_values(["video_id", "frame_index"]).itertuples():
            items.append((f"{batch}/{r.video_id}", int(r.frame_index), str(r.path)))
        t = truth[truth["video_id"].isin(set(group["video_id"]))]
        truths.append(t.assign(video_id=str(batch) + "/" + t["video_id"].astype(str)))
    if len(items) > limit:
        items = [items[i] for i in np.linspace(0, len(items) - 1, limit).round().astype(int)]
    return items, (pd.concat(truths, ignore_index=True) if truths else pd.DataFrame())


def train_detector(context: dg.AssetExecutionContext, config,
                    paths: H2RPaths, rv: pd.DataFrame, keyframes: pd.DataFrame, steps: int):
    """(detector, checkpoint, source, training frames): the registered checkpoint, or one
    trained on the train split's keyframes and their ground-truth boxes."""
    if config.checkpoint:
        return (hoi_learned.TorchvisionHOIDetector.load(config.checkpoint),
                Path(config.checkpoint).resolve(), "local", 0)
    if not config.allow_training:
        raise dg.Failure("hoi_detector_model: training the detector needs allow_training: true "
                         "(hoi_detector_job sets it), or a checkpoint to register")
    train, truth = labelled_keyframes(paths, rv, keyframes, "train", config.max_frames)
    if not train:
        raise dg.Failure(f"hoi_detector_model: no training keyframes: needs a batch with a "
                         f"'train' split, its keyframes and {FRAME_TRUTH}")
    by_key = {k: g for k, g in truth.groupby("video_id")}
    images = [read_frame(p) for _, _, p in train]
    targets = [hoi_learned.detection_targets(by_key.get(k, truth.iloc[:0]), fi)
               for k, fi, _ in train]
    checkpoint = paths.data.artifact_dir("hoi_detector_model") / "hoi_detector.pt"
    detector = hoi_learned.train_hoi_detector(
        images, targets, steps, checkpoint, seed=0,
        progress=lambda s, loss: (s % 10 == 0 or s == steps - 1) and context.log.info(
            f"HOI detector step {s + 1}/{steps}: loss {loss:.3f}"))
    return detector, checkpoint, "trained", len(images)


def ap_on_test_split(detector, paths: H2RPaths, rv: pd.DataFrame, keyframes: pd.DataFrame,
             limit: int) -> tuple[dict[str, float], int]:
    """AP@0.5 of hands and objects on the test split's keyframes, and how many there were.
    AP ranks all boxes down to a low score (VOC practice), not only those above the
    detector's operating thresholds."""
    test, test_truth = labelled_keyframes(paths, rv, keyframes, "test", limit)
    clips: dict[str, list[tuple[int, np.ndarray]]] = {}
    for key, fi, p in test:
        clips.setdefault(key, []).append((fi, read_frame(p)))
    scoring = hoi_learned.TorchvisionHOIDetector(detector.model, dataclasses.replace(
        detector.config, hand_threshold=AP_SCORE_THRESHOLD, object_threshold=AP_SCORE_THRESHOLD))
    ap = detection_metrics.evaluate_frames(scoring, clips, test_truth) if clips else {
        "ap50_hand": float("nan"), "ap50_object": float("nan")}
    return ap, len(test)
