"""Interacted-objects assets (Sec. 3.4.1), commands (Eq. 3) and their BLEU (Tables 5-6)."""

import dataclasses
import json
from pathlib import Path

import cv2
import dagster as dg
import numpy as np
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_EVAL,
    GROUP_VIDEO,
    H2RPaths,
    H2RProfile,
    artifact_metadata,
    code_version,
    file_artifact_metadata,
    markdown_preview,
    reuse_stored,
    video_batches,
)
from h2r_pipeline.defs.held_out import HELD_OUT_CHECK, held_out_rows, write_trained_on
from h2r_pipeline.defs.reports import named_crops_metadata
from h2r_pipeline.ground_truth import with_ground_truth
from h2r_pipeline.model_store import committed_dir
from h2r_pipeline.splits import videos_trained_on
from h2r_pipeline.storage.artifacts import (
    atomic_dir,
    cache_key,
    content_digest,
    is_cached,
    read_records,
    write_records,
)
from h2r_pipeline.storage.atomic import atomic_write_text, sha256_file
from h2r_pipeline.video_understanding import (
    hoi,
    metrics,
    object_naming,
    object_selection,
    video2command,
)
from h2r_pipeline.video_understanding import interacted_objects as ioum
from h2r_pipeline.video_understanding.algorithm1 import Algorithm1, fuse_steps
from h2r_pipeline.video_understanding.captioning import CommandResult
from h2r_pipeline.video_understanding.clips import read_frame
from h2r_pipeline.video_understanding.landmark_hoi import LandmarkHOIDetector
from h2r_pipeline.video_understanding.object_selection import SelectionConfig
from h2r_pipeline.video_understanding.pretrained_namer import DEFAULT_HEAD, PretrainedNamer
from h2r_pipeline.vocabulary import ACTION_NAMES

HOI_VERSION = code_version("h2r_pipeline.video_understanding.hoi",
                           "h2r_pipeline.video_understanding.interacted_objects",
                           "h2r_pipeline.video_understanding.hands",
                           "h2r_pipeline.video_understanding.objectness",
                           "h2r_pipeline.video_understanding.landmark_hoi")
SELECTION_VERSION = code_version("h2r_pipeline.video_understanding.object_selection")
NAMING_VERSION = code_version("h2r_pipeline.video_understanding.object_naming",
                              "h2r_pipeline.video_understanding.pretrained_namer",
                              "h2r_pipeline.video_understanding.open_vocabulary",
                              "h2r_pipeline.video_understanding.efficientnet_lite")
CAPTION_VERSION = code_version(
    "h2r_pipeline.video_understanding.captioning", "h2r_pipeline.video_understanding.algorithm1",
    "h2r_pipeline.video_understanding.interacted_objects",
)
BLEU_VERSION = code_version(
    "h2r_pipeline.video_understanding.metrics", "h2r_pipeline.video_understanding.video2command",
    "h2r_pipeline.video_understanding.interacted_objects",
    "h2r_pipeline.video_understanding.algorithm1", "h2r_pipeline.ground_truth",
)
FRAME_TRUTH = "frame_truth.parquet"
DETECTION_COLUMNS = ["video_id", "frame_index", "kind", "x1", "y1", "x2", "y2", "score",
                     "contact", "crop_path"]
#: epochs of the attribute namer and steps of the Video2Command baseline per profile
NAMER_EPOCHS = {"smoke": 1, "quick": 15, "paper": 40}
V2C_STEPS = {"smoke": 5, "quick": 600, "paper": 5000}


class HOIParams(dg.Config):
    """The hand-object detector: ``auto`` (the default: ``landmarks`` for recorded footage,
    ``classical`` for a batch rendered by ``h2r synth``), ``landmarks`` (MediaPipe's
    pretrained palm and hand-landmark models, class-free object proposals, fingertip contact),
    ``classical`` (the weight-free detector tuned to the synthetic renders' colours) or
    ``torchvision`` (a Faster R-CNN checkpoint: ``checkpoint``, or when empty the one the
    ``hoi_detector_model`` asset trained or registered)."""

    backend: str = "auto"
    checkpoint: str = ""


#: the file ``h2r synth`` writes into every batch it renders (synthetic/generate.py)
RENDERED_BATCH_MARKER = "batch.json"


def resolve_backend(backend: str, batch_dir: Path | None = None) -> str:
    """The detector ``backend`` names for the batch in ``batch_dir``.

    ``auto`` is ``landmarks`` (pretrained on real hands) unless the batch was rendered by this
    project's generator: MediaPipe's palm model finds the renderer's flat cartoon hand in about
    a fifth of its frames, so rendered batches (the benchmark with ground truth) use the
    detector made for them, and every table records which one ran.
    """
    if backend != "auto":
        return backend
    rendered = batch_dir is not None and (batch_dir / RENDERED_BATCH_MARKER).is_file()
    return "classical" if rendered else "landmarks"


#: where ``hoi_detector_model`` records the checkpoint it trained or registered
HOI_DETECTOR_POINTER = "hoi_detector.json"


def hoi_detector_pointer(paths: H2RPaths) -> Path:
    return paths.data.artifact_dir("hoi_detector_model") / HOI_DETECTOR_POINTER


def hoi_checkpoint(params: HOIParams, paths: H2RPaths) -> str:
    """The torchvision checkpoint ``params`` select ("" for the classical backend).

    Read from the ``hoi_detector_model`` artifact rather than taken as a Dagster input, so the
    default (classical) chain neither needs nor trains the learned detector.
    """
    if params.backend != "torchvision" or params.checkpoint:
        return params.checkpoint if params.backend == "torchvision" else ""
    pointer = hoi_detector_pointer(paths)
    if not pointer.is_file():
        raise dg.Failure(f"HOI backend 'torchvision' without a checkpoint uses the "
                         f"hoi_detector_model artifact, but {pointer} does not exist: run "
                         f"hoi_detector_job first or set hand_object_crops.config.checkpoint")
    return str(json.loads(pointer.read_text())["checkpoint"])


def make_detector(params: HOIParams, checkpoint: str = "",
                  batch_dir: Path | None = None) -> hoi.HandObjectDetector:
    """The detector ``params`` select for the batch in ``batch_dir`` (see resolve_backend)."""
    backend = resolve_backend(params.backend, batch_dir)
    if backend == "landmarks":
        return LandmarkHOIDetector()
    if backend == "classical":
        return hoi.ClassicalHOIDetector()
    if backend == "torchvision":
        checkpoint = checkpoint or params.checkpoint
        if not checkpoint:
            raise dg.Failure("HOI backend 'torchvision' needs a checkpoint path")
        return hoi.TorchvisionHOIDetector.load(checkpoint)
    raise dg.Failure(f"unknown HOI backend {params.backend!r}: expected auto, landmarks, "
                     "classical or torchvision")


def _clip_frames(clips: pd.DataFrame, video_id: str) -> tuple[list[np.ndarray], list[int]]:
    g = clips[clips["video_id"] == video_id].sort_values("frame_index")
    return [read_frame(p) for p in g["path"]], [int(i) for i in g["frame_index"]]


def _lazy_clip(clips: pd.DataFrame, video_id: str) -> tuple[ioum.LazyFrames, list[int]]:
    """A clip's frames read from disk only where they are used (detection samples a few)."""
    g = clips[clips["video_id"] == video_id].sort_values("frame_index")
    return ioum.LazyFrames(list(g["path"]), read_frame), [int(i) for i in g["frame_index"]]


def _frame_truth(paths: H2RPaths, batch: str) -> pd.DataFrame | None:
    f = paths.data.batch_dir(batch) / FRAME_TRUTH
    return pd.read_parquet(f) if f.is_file() else None


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=HOI_VERSION)
def hand_object_crops(
    context: dg.AssetExecutionContext,
    config: HOIParams,
    paths: H2RPaths,
    downsampled_clips: pd.DataFrame,
    keyframes: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one hand or object box detected in a keyframe, with contact and its crop."""
    checkpoint = hoi_checkpoint(config, paths)
    # the clip frames' contents (a replaced video of the same length keeps its frame paths)
    contents = {str(v): content_digest(g.sort_values("frame_index")["path"])
                for v, g in downsampled_clips.groupby("video_id", sort=True)}
    if (hit := reuse_stored(context, files=[checkpoint] if checkpoint else [], sources={
            "downsampled_clips frames": cache_key(**contents)})) is not None:
        return hit
    batch = context.partition_key
    backend = resolve_backend(config.backend, paths.data.batch_dir(batch))
    detector = make_detector(config, checkpoint, paths.data.batch_dir(batch))
    detector_id = sha256_file(checkpoint) if checkpoint else backend
    rows, folders = [], []
    for video_id, kf in keyframes.groupby("video_id", sort=True):
        frames, indices = _lazy_clip(downsampled_clips, str(video_id))
        positions = [int(p) for p in kf.sort_values("position")["position"]]
        out_dir = paths.data.video_dir("hand_object_crops", batch, str(video_id))
        key = cache_key(frames=[str(i) for i in indices], positions=positions, cfg=config.dict(),
                        code=HOI_VERSION, detector=detector_id, contents=contents[str(video_id)])
        if is_cached(out_dir, key):
            video_rows = read_records(out_dir / "detections.json")
        else:
            dets = ioum.detect_interactions(detector, frames, indices, positions)
            video_rows = []
            with atomic_dir(out_dir, key) as tmp:
                for det, pos in zip(dets, positions, strict=True):
                    for k, rec in enumerate(det.to_records()):
                        name = f"{det.frame_index:06d}_{k}_{rec['kind']}.png"
                        cv2.imwrite(str(tmp / name), hoi.crop(frames[pos], (rec["x1"], rec["y1"],
                                                                            rec["x2"], rec["y2"])))
                        video_rows.append({"video_id": str(video_id), **rec,
                                           "crop_path": str(out_dir / name)})
                write_records(tmp / "detections.json", video_rows)
        rows.extend(video_rows)
        folders.append(out_dir)
    df = pd.DataFrame(rows, columns=DETECTION_COLUMNS)
    meta = {"detections": len(df), "hands": int((df["kind"] == "hand").sum()),
            "objects": int((df["kind"] == "object").sum()), "backend": backend,
            "backend_config": config.backend,
            "preview": markdown_preview(df.drop(columns=["crop_path"])),
            **artifact_metadata(folders)}
    return dg.Output(df, metadata=meta)


DETECTION_AP_COLUMNS = ["kind", "ap50", "videos", "keyframes"]


@dg.asset(partitions_def=video_batches, group_name=GROUP_EVAL, code_version=HOI_VERSION)
def detection_ap(
    context: dg.AssetExecutionContext, paths: H2RPaths, hand_object_crops: pd.DataFrame,
    keyframes: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is AP@0.5 of the batch's hand or object boxes on its keyframes, against the
    per-frame ground truth (frame_truth.parquet, which synthetic batches carry); no rows for a
    batch without it. Keyframes without a detection count as misses."""
    truth = _frame_truth(paths, context.partition_key)
    rows = []
    if truth is not None and len(keyframes):
        per_video = {}
        for video_id, kf in keyframes.groupby("video_id", sort=True):
            dets = hand_object_crops[hand_object_crops["video_id"] == video_id]
            found = {d.frame_index: d for d in hoi.detections_from_records(dets)}
            per_video[str(video_id)] = [found.get(int(i), hoi.FrameDetections(int(i)))
                                        for i in kf.sort_values("position")["frame_index"]]
        truth = truth[truth["video_id"].isin(per_video)]
        for kind in ("hand", "object"):
            ap = float(hoi.average_precision(per_video, truth, kind))
            rows.append({"kind": kind, "ap50": ap, "videos": len(per_video),
                         "keyframes": len(keyframes)})
            context.log.info(f"AP@0.5 {kind} against the per-frame ground truth: {ap:.3f}")
    df = pd.DataFrame(rows, columns=DETECTION_AP_COLUMNS)
    return dg.Output(df, metadata={
        "table": markdown_preview(df),
        **{f"ap50_{r.kind}": r.ap50 for r in df.itertuples()},
        "ground_truth": FRAME_TRUTH if truth is not None else f"none (no {FRAME_TRUTH})"})


SELECTED_COLUMNS = ["video_id", "role", "track_id", "frame_index", "x1", "y1", "x2", "y2", "blur",
                    "overlap", "score", "crop_path"]


class SelectionParams(dg.Config):
    """Object selection; ``enabled=False`` is the "w/o object selection" ablation."""

    enabled: bool = True
    blur_weight: float = SelectionConfig.blur_weight
    overlap_weight: float = SelectionConfig.overlap_weight

    def to_domain(self) -> SelectionConfig:
        return SelectionConfig(enabled=self.enabled, blur_weight=self.blur_weight,
                               overlap_weight=self.overlap_weight)


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=SELECTION_VERSION)
def selected_objects(
    context: dg.AssetExecutionContext,
    config: SelectionParams,
    paths: H2RPaths,
    hand_object_crops: pd.DataFrame,
    keyframes: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is the chosen instance of a video's pickable or placeable object (least blur,
    least hand overlap) with its crop."""
    if (hit := reuse_stored(context)) is not None:
        return hit
    batch = context.partition_key
    root = paths.data.artifact_dir("selected_objects", batch)
    root.mkdir(parents=True, exist_ok=True)
    cfg = config.to_domain()
    rows = []
    for video_id, kf in keyframes.groupby("video_id", sort=True):
        kf = kf.sort_values("position")
        dets_df = hand_object_crops[hand_object_crops["video_id"] == video_id]
        by_index = {d.frame_index: d for d in hoi.detections_from_records(dets_df)}
        dets = [by_index.get(int(i), hoi.FrameDetections(int(i))) for i in kf["frame_index"]]
        frames = [read_frame(p) for p in kf["path"]]
        for s in object_selection.select_objects(frames, dets, cfg):
            out = root / f"{video_id}_{s.role}.png"
            cv2.imwrite(str(out), s.crop)
            rows.append({"video_id": str(video_id), "role": s.role, "track_id": s.track_id,
                         "frame_index": s.frame_index, "x1": s.box[0], "y1": s.box[1],
                         "x2": s.box[2], "y2": s.box[3], "blur": s.blur, "overlap": s.overlap,
                         "score": s.score, "crop_path": str(out)})
    df = pd.DataFrame(rows, columns=SELECTED_COLUMNS)
    n_videos = keyframes["video_id"].nunique()
    context.log.info(f"{len(df)} objects selected in {n_videos} videos")
    return dg.Output(df, metadata={
        "selected": len(df), "videos": int(n_videos), "selection_enabled": cfg.enabled,
        "videos_with_pickable": int(df[df["role"] == "pickable"]["video_id"].nunique()),
        "videos_with_placeable": int(df[df["role"] == "placeable"]["video_id"].nunique()),
        "preview": markdown_preview(df.drop(columns=["crop_path"])),
        **file_artifact_metadata([Path(p) for p in df["crop_path"]]),
    })


class ModelParams(dg.Config):
    """Reuse a committed model from ``data/models/`` when present, else train on the batches'
    ``train`` split (synthetic batches carry per-frame ground truth)."""

    reuse_committed: bool = True
    train_batches: list[str] = []


def _train_videos(paths: H2RPaths, raw_videos: pd.DataFrame, batches: list[str]) -> pd.DataFrame:
    rv = raw_videos[raw_videos["split"] == "train"]
    if batches:
        rv = rv[rv["partition"].isin(batches)]
    return rv


@dg.asset(
    group_name=GROUP_VIDEO,
    code_version=NAMING_VERSION,
    ins={"raw_videos": dg.AssetIn(partition_mapping=dg.AllPartitionMapping())},
)
def object_namer_model(
    context: dg.AssetExecutionContext, config: ModelParams, paths: H2RPaths,
    profile: H2RProfile, raw_videos: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """One row: the embedded object namer (colour x category CNN) and its checkpoint."""
    prof = profile.value
    committed = committed_dir(paths.data, "object_namer_model", prof) / "model.pt"
    if config.reuse_committed and committed.is_file():
        checkpoint, source, n = committed, "committed", 0
    else:
        train = _train_videos(paths, raw_videos, list(config.train_batches))
        data = object_naming.LabelledCrops()
        for batch, group in train.groupby("partition"):
            truth = _frame_truth(paths, str(batch))
            if truth is None:
                continue
            for v in group.itertuples():
                data.extend(object_naming.crops_from_truth(v.path, truth[truth["video_id"] == v.video_id]))
        if not len(data):
            raise dg.Failure("object_namer_model: no training crops: needs a synthetic batch with "
                             f"a 'train' split and {FRAME_TRUTH}")
        out = paths.data.artifact_dir("object_namer_model") / "namer.pt"
        out.parent.mkdir(parents=True, exist_ok=True)
        epochs = NAMER_EPOCHS[prof]
        object_naming.train_attribute_namer(
            data.crops, data.colours, data.categories, epochs, out, seed=0,
            progress=lambda e, loss: context.log.info(f"namer epoch {e}/{epochs}: loss {loss:.3f}"))
        checkpoint, source, n = out, "trained", len(data)
        write_trained_on(out, videos_trained_on(train))
    card = pd.DataFrame([{"model": "attribute_namer", "source": source,
                          "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                          "train_crops": n, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_crops": n,
                                     **file_artifact_metadata([Path(checkpoint)])})


#: training steps of the torchvision hand-object detector per profile (quick: ~3 min on 2 cores)
HOI_DETECTOR_STEPS = {"smoke": 2, "quick": 60, "paper": 5000}
#: lowest box score that enters the AP of hoi_detector_model
AP_SCORE_THRESHOLD = 0.05


class HOIDetectorParams(dg.Config):
    """Train the torchvision hand-object detector on keyframes and their synthetic ground-truth
    boxes, or register a local checkpoint in ``hoi.train_hoi_detector``'s format (no training)."""

    checkpoint: str = ""
    #: batches whose ``train`` split trains and ``test`` split evaluates (empty: all)
    train_batches: list[str] = []
    #: training steps (0: the profile's)
    steps: int = 0
    #: at most this many keyframes train, and this many are evaluated (evenly spread)
    max_frames: int = 240
    #: training needs this (``hoi_detector_job`` sets it), so "Materialize all" does not train
    allow_training: bool = False


def _labelled_keyframes(paths: H2RPaths, raw_videos: pd.DataFrame, keyframes: pd.DataFrame,
                        split: str, limit: int) -> tuple[list[tuple[str, int, str]], pd.DataFrame]:
    """(clip key, frame index, keyframe image path) of a split's keyframes that have ground
    truth, evenly thinned to ``limit``, and that truth with the clip key in ``video_id``."""
    items, truths = [], []
    for batch, group in raw_videos[raw_videos["split"] == split].groupby("partition"):
        truth = _frame_truth(paths, str(batch))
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


@dg.asset(
    group_name=GROUP_VIDEO,
    code_version=HOI_VERSION,
    ins={name: dg.AssetIn(partition_mapping=dg.AllPartitionMapping())
         for name in ("raw_videos", "keyframes")},
)
def hoi_detector_model(
    context: dg.AssetExecutionContext, config: HOIDetectorParams, paths: H2RPaths,
    profile: H2RProfile, raw_videos: pd.DataFrame, keyframes: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """One row: the learned hand-object detector (torchvision Faster R-CNN, classes hand and
    object), its checkpoint and AP@0.5 on the test split's keyframes. ``hand_object_crops`` uses
    it with ``backend: torchvision`` and no checkpoint; the default chain does not."""
    prof = profile.value
    rv = raw_videos[raw_videos["partition"].isin(config.train_batches)] \
        if config.train_batches else raw_videos
    steps = config.steps or HOI_DETECTOR_STEPS[prof]
    if config.checkpoint:
        detector = hoi.TorchvisionHOIDetector.load(config.checkpoint)
        checkpoint, source, n = Path(config.checkpoint).resolve(), "local", 0
    elif not config.allow_training:
        raise dg.Failure("hoi_detector_model: training the detector needs allow_training: true "
                         "(hoi_detector_job sets it), or a checkpoint to register")
    else:
        train, truth = _labelled_keyframes(paths, rv, keyframes, "train", config.max_frames)
        if not train:
            raise dg.Failure(f"hoi_detector_model: no training keyframes: needs a batch with a "
                             f"'train' split, its keyframes and {FRAME_TRUTH}")
        by_key = {k: g for k, g in truth.groupby("video_id")}
        images = [read_frame(p) for _, _, p in train]
        targets = [hoi.detection_targets(by_key.get(k, truth.iloc[:0]), fi)
                   for k, fi, _ in train]
        checkpoint = paths.data.artifact_dir("hoi_detector_model") / "hoi_detector.pt"
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
        detector = hoi.train_hoi_detector(
            images, targets, steps, checkpoint, seed=0,
            progress=lambda s, loss: (s % 10 == 0 or s == steps - 1) and context.log.info(
                f"HOI detector step {s + 1}/{steps}: loss {loss:.3f}"))
        source, n = "trained", len(images)
        del images
    test, test_truth = _labelled_keyframes(paths, rv, keyframes, "test", config.max_frames)
    clips: dict[str, list[tuple[int, np.ndarray]]] = {}
    for key, fi, p in test:
        clips.setdefault(key, []).append((fi, read_frame(p)))
    # AP ranks all boxes down to a low score (VOC practice), not only those above the
    # detector's operating thresholds
    scoring = hoi.TorchvisionHOIDetector(detector.model, dataclasses.replace(
        detector.config, hand_threshold=AP_SCORE_THRESHOLD, object_threshold=AP_SCORE_THRESHOLD))
    ap = hoi.evaluate_frames(scoring, clips, test_truth) if clips else {
        "ap50_hand": float("nan"), "ap50_object": float("nan")}
    context.log.info(f"HOI detector AP@0.5 on {len(test)} test keyframes: hand "
                     f"{ap['ap50_hand']:.3f}, object {ap['ap50_object']:.3f}")
    sha = sha256_file(checkpoint)
    hoi_detector_pointer(paths).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(hoi_detector_pointer(paths), json.dumps(
        {"checkpoint": str(checkpoint), "sha256": sha, "source": source}))
    card = pd.DataFrame([{"model": "hoi_detector", "source": source, "checkpoint": str(checkpoint),
                          "checkpoint_sha256": sha, "train_frames": n,
                          "steps": steps if source == "trained" else 0, "test_frames": len(test),
                          **ap, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_frames": n,
                                     "test_frames": len(test), **ap,
                                     "ap_score_threshold": AP_SCORE_THRESHOLD,
                                     **file_artifact_metadata([Path(checkpoint)])})


NAME_COLUMNS = ["video_id", "role", "phrase", "score", "candidates"]


class NamerParams(dg.Config):
    """Which namer: ``pretrained`` (EfficientNet-Lite0 ImageNet features: the committed
    catalogue head fine-tuned on synthetic crops, plus open-vocabulary nouns from the ImageNet
    head, colour from the pixels), ``embedded`` (the ``object_namer_model`` CNN) or ``llava``
    (a local ``transformers`` LLaVA folder in ``llava_path``: model and processor, nothing
    downloaded). The default is ``pretrained``: on 192 held-out synthetic crops it named the
    category of 84% against the embedded CNN's 43%, and it can name objects outside the
    catalogue."""

    namer: str = "pretrained"
    llava_path: str = ""


def make_namer(params: NamerParams, namer_card: pd.DataFrame) -> object_naming.ObjectNamer:
    if params.namer == "pretrained":
        return PretrainedNamer.load_default()
    if params.namer == "embedded":
        return object_naming.AttributeNamer.load(namer_card.iloc[0]["checkpoint"])
    if params.namer == "llava":
        if not params.llava_path:
            raise dg.Failure("namer 'llava' needs llava_path: a local folder with the model "
                             "and processor (save_pretrained)")
        return object_naming.LlavaNamer.load(params.llava_path)
    raise dg.Failure(f"unknown namer {params.namer!r}: expected pretrained, embedded or llava")


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=NAMING_VERSION)
def object_names(
    context: dg.AssetExecutionContext, config: NamerParams, paths: H2RPaths,
    selected_objects: pd.DataFrame, object_namer_model: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row names a selected object, e.g. ``red block``, with the top-3 candidates (one,
    or none if unparsed, from LLaVA)."""
    llava = config.namer == "llava" and bool(config.llava_path)
    model_files = [] if llava else [str(DEFAULT_HEAD)] if config.namer == "pretrained" \
        else [object_namer_model.iloc[0]["checkpoint"]]
    hit = reuse_stored(context, files=model_files,
                       sources={"llava": object_naming.folder_fingerprint(config.llava_path)}
                       if llava else None)
    if hit is not None:
        return hit
    namer = make_namer(config, object_namer_model)
    rows = []
    if len(selected_objects):
        crops = [read_frame(p) for p in selected_objects["crop_path"]]
        cands = object_naming.name_candidates(namer, crops, k=3,
                                              roles=list(selected_objects["role"]))
        for r, c in zip(selected_objects.itertuples(), cands, strict=True):
            rows.append({"video_id": r.video_id, "role": r.role,
                         "phrase": c[0][0] if c else object_naming.UNNAMED,
                         "score": c[0][1] if c else 0.0, "candidates": json.dumps(c)})
    df = pd.DataFrame(rows, columns=NAME_COLUMNS)
    out = paths.data.artifact_dir("object_names", context.partition_key)
    return dg.Output(df, metadata={"named": len(df), "namer": config.namer,
                                   **named_crops_metadata(context, selected_objects, df, out),
                                   "unnamed": int((df["phrase"] == object_naming.UNNAMED).sum()),
                                   "preview": markdown_preview(df.drop(columns=["candidates"]))})


COMMAND_COLUMNS = ["video_id", "command", "score", "alternatives", "reason", "action",
                   "pickable", "placeable"]


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=CAPTION_VERSION)
def commands(
    context: dg.AssetExecutionContext, raw_videos: pd.DataFrame, action_labels: pd.DataFrame,
    object_names: pd.DataFrame, hand_object_crops: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one video's fused grammar-free command S = A + I (Eq. 3), e.g. ``put red
    block into yellow bowl``, with its score and top-3 alternatives (``none`` with a reason when
    no hand or object was found). Predicted from the video alone: command_bleu compares it with
    the ground truth."""
    if (hit := reuse_stored(context)) is not None:
        return hit
    rows = []
    probs_by_video = action_labels.set_index("video_id")
    for vid in sorted(raw_videos["video_id"]):
        names = object_names[object_names["video_id"] == vid]
        if vid not in probs_by_video.index:
            res, action = CommandResult.none("no action label (clip missing)"), None
        else:
            p = probs_by_video.loc[vid, [f"p_{a}" for a in ACTION_NAMES]].to_numpy(dtype=float)
            action = str(probs_by_video.loc[vid, "action"])
            cands = {r.role: [tuple(x) for x in json.loads(r.candidates)] for r in names.itertuples()}
            hand = ((hand_object_crops["video_id"] == vid)
                    & (hand_object_crops["kind"] == "hand")).any()
            res = fuse_steps(p, cands, bool(hand))
        picks = names[names["role"] == "pickable"]
        places = names[names["role"] == "placeable"]
        rows.append({"video_id": vid, "command": res.command, "score": res.score,
                     "alternatives": json.dumps(res.alternatives), "reason": res.reason,
                     "action": action,
                     "pickable": picks["phrase"].iloc[0] if len(picks) else None,
                     "placeable": places["phrase"].iloc[0] if len(places) else None})
    df = pd.DataFrame(rows, columns=COMMAND_COLUMNS)
    context.log.info(f"{len(df)} commands, {int((df['command'] == 'none').sum())} none")
    return dg.Output(df, metadata={"commands": len(df),
                                   "none": int((df["command"] == "none").sum()),
                                   "preview": markdown_preview(
                                       df[["video_id", "command", "score", "reason"]], 20)})


@dg.asset(
    group_name=GROUP_VIDEO,
    code_version=BLEU_VERSION,
    ins={name: dg.AssetIn(partition_mapping=dg.AllPartitionMapping())
         for name in ("annotations", "downsampled_clips")},
)
def video2command_model(
    context: dg.AssetExecutionContext, config: ModelParams, paths: H2RPaths,
    profile: H2RProfile, annotations: pd.DataFrame, downsampled_clips: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """One row: the Video2Command-style seq2seq baseline (CNN features + LSTM encoder-decoder)."""
    prof = profile.value
    committed = committed_dir(paths.data, "video2command_model", prof) / "model.pt"
    if config.reuse_committed and committed.is_file():
        checkpoint, source, n = committed, "committed", 0
    else:
        train = _train_videos(paths, annotations, list(config.train_batches)) \
            if len(annotations) else annotations
        train = train[train["command"] != ""] if len(train) else train
        if not len(train):
            raise dg.Failure("video2command_model: no video of split 'train' has a ground-truth "
                             "command")
        clips = [_clip_frames(downsampled_clips[downsampled_clips["partition"] == b], v)[0]
                 for b, v in zip(train["partition"], train["video_id"], strict=True)]
        out = paths.data.artifact_dir("video2command_model") / "video2command.pt"
        out.parent.mkdir(parents=True, exist_ok=True)
        steps = V2C_STEPS[prof]
        video2command.train_video2command(
            clips, list(train["command"]), steps, out, seed=0,
            progress=lambda s, loss: (s % 100 == 0) and context.log.info(
                f"video2command step {s}/{steps}: loss {loss:.3f}"))
        checkpoint, source, n = out, "trained", len(clips)
        write_trained_on(out, videos_trained_on(train))
    card = pd.DataFrame([{"model": "video2command", "source": source,
                          "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                          "train_clips": n, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_clips": n,
                                     **file_artifact_metadata([Path(checkpoint)])})


BLEU_SPLITS = {"test": "standard", "novel": "novel"}


class BLEUParams(dg.Config):
    """The backends of the ablations' Algorithm 1: set them as ``hand_object_crops`` and
    ``object_names`` were run (the asset fails when a batch's recorded backend differs)."""

    hoi: HOIParams = HOIParams()
    namer: NamerParams = NamerParams()


def _recorded_backends(context: dg.AssetExecutionContext, partitions: list[str]
                       ) -> list[tuple[str, str, str, str]]:
    """(batch, asset, metadata key, value) of the backends the batches' latest
    hand_object_crops and object_names materialisations recorded."""
    found = []
    for asset, key in (("hand_object_crops", "backend"), ("object_names", "namer")):
        for part in partitions:
            records = context.instance.fetch_materializations(
                dg.AssetRecordsFilter(asset_key=dg.AssetKey(asset), asset_partitions=[part]),
                limit=1).records
            meta = records[0].asset_materialization.metadata if records else {}
            if key in meta:
                found.append((part, asset, key, str(getattr(meta[key], "value", meta[key]))))
    return found


def backend_mismatch(recorded: list[tuple[str, str, str, str]], config: BLEUParams,
                     batch_dirs: dict[str, Path] | None = None) -> str | None:
    """Why the ablations' backends differ from those a batch's "ours" ran with, or None."""
    batch_dirs = batch_dirs or {}
    for part, asset, key, value in recorded:
        field_name, want = (
            ("hoi.backend", resolve_backend(config.hoi.backend, batch_dirs.get(part)))
            if asset == "hand_object_crops" else ("namer.namer", config.namer.namer))
        if value != want:
            return (f"command_bleu: batch {part!r} ran {asset} with {key} {value!r}, but the "
                    f"ablations are configured with {want!r}; set command_bleu's config "
                    f"{field_name} to {value!r} so that ours and its ablations use the same "
                    "backends")
    return None


#: the ablations of Tables 5-6: Algorithm 1 with one of its steps switched off
ABLATIONS = ("ours w/o key frame", "ours w/o object sel.")


def _ablations(config: BLEUParams, paths: H2RPaths, namer_card: pd.DataFrame,
               batch_dirs: dict[str, Path]) -> dict[str, dict[str, Algorithm1]]:
    """{detector backend: {ablation: Algorithm 1}} for the backends the batches resolve to."""
    namer, checkpoint = make_namer(config.namer, namer_card), hoi_checkpoint(config.hoi, paths)
    out: dict[str, dict[str, Algorithm1]] = {}
    for folder in batch_dirs.values():
        name = resolve_backend(config.hoi.backend, folder)
        if name not in out:
            ours = Algorithm1(make_detector(config.hoi, checkpoint, folder), namer)
            out[name] = dict(zip(ABLATIONS, (
                ours.ablated(use_keyframes=False),
                ours.ablated(selection=SelectionConfig(enabled=False))), strict=True))
    return out


@dg.asset(
    group_name=GROUP_EVAL,
    code_version=BLEU_VERSION,
    ins={name: dg.AssetIn(partition_mapping=dg.AllPartitionMapping())
         for name in ("annotations", "commands", "downsampled_clips", "keyframes",
                      "action_labels")},
    check_specs=[dg.AssetCheckSpec(
        HELD_OUT_CHECK, asset="command_bleu", blocking=True,
        description="No evaluated video comes from a split or a generator seed that trained "
                    "the TSM, the object namer or Video2Command; such videos are left out of "
                    "the table and named here.")],
)
def command_bleu(
    context: dg.AssetExecutionContext,
    config: BLEUParams,
    paths: H2RPaths,
    annotations: pd.DataFrame,
    commands: pd.DataFrame,
    downsampled_clips: pd.DataFrame,
    keyframes: pd.DataFrame,
    action_labels: pd.DataFrame,
    object_namer_model: pd.DataFrame,
    video2command_model: pd.DataFrame,
    tsm_model: pd.DataFrame,
):
    """Each row is BLEU-1..4 of one method on one split in one style, shaped like Tables 5-6:
    ours, ours w/o keyframes, ours w/o object selection (Algorithm 1 with the configured
    backends, one switch off), and the Video2Command baseline, over the videos whose ground
    truth has a command. Metadata adds each method's exact-match rate."""
    evaluated = with_ground_truth(commands[["partition", "video_id", "command"]]
                                  if len(commands) else commands, annotations, "command")
    evaluated = evaluated[evaluated["split"].isin(list(BLEU_SPLITS))].reset_index(drop=True)
    overlaps: list[str] = []
    namer_file = (DEFAULT_HEAD if config.namer.namer == "pretrained"  # the namer that ran
                  else object_namer_model.iloc[0]["checkpoint"])
    for model, checkpoint in (("the TSM", tsm_model.iloc[0]["checkpoint"]),
                              ("the object namer", namer_file),
                              ("Video2Command", video2command_model.iloc[0]["checkpoint"])):
        if config.namer.namer == "llava" and model == "the object namer":
            continue  # the user's own LLaVA weights: nothing of this project trained them
        evaluated, found = held_out_rows(evaluated, annotations, checkpoint, model)
        overlaps += found
    for msg in overlaps:
        context.log.error(f"command_bleu leaves out: {msg}")
    batch_dirs = {b: paths.data.batch_dir(b) for b in sorted(set(evaluated["partition"]))}
    why = backend_mismatch(_recorded_backends(context, sorted(batch_dirs)), config, batch_dirs)
    if why:
        raise dg.Failure(why)
    backend_of = {b: resolve_backend(config.hoi.backend, f) for b, f in batch_dirs.items()}
    per_backend = _ablations(config, paths, object_namer_model, batch_dirs)
    v2c = video2command.Video2Command.load(video2command_model.iloc[0]["checkpoint"])
    hyps: dict[str, dict[tuple, str]] = {m: {} for m in ["ours", *ABLATIONS, "video2command"]}
    labels = action_labels.set_index(["partition", "video_id"])
    for i, v in enumerate(evaluated.itertuples(), start=1):
        key = (v.partition, v.video_id)
        hyps["ours"][key] = v.command
        clip = downsampled_clips[downsampled_clips["partition"] == v.partition]
        frames, indices = _clip_frames(clip, v.video_id)
        if not frames or key not in labels.index:
            for m in [*ABLATIONS, "video2command"]:
                hyps[m][key] = "none"
            continue
        kf = keyframes[(keyframes["partition"] == v.partition) & (keyframes["video_id"] == v.video_id)]
        positions = sorted(int(p) for p in kf["position"])
        probs = labels.loc[key, [f"p_{a}" for a in ACTION_NAMES]].to_numpy(dtype=float)
        for name, method in per_backend[backend_of[v.partition]].items():
            hyps[name][key] = method.command(frames, indices, positions, probs).command
        hyps["video2command"][key] = v2c.generate([frames])[0]
        if i % 10 == 0:
            context.log.info(f"BLEU ablations: {i}/{len(evaluated)} videos")
    rows, exact = [], {}
    for split, split_name in BLEU_SPLITS.items():
        sub = evaluated[evaluated["split"] == split]
        if sub.empty:
            continue
        keys = list(zip(sub["partition"], sub["video_id"], strict=True))
        refs = list(sub["gt_command"])
        for method, h in hyps.items():
            rows.extend(metrics.bleu_rows(method, split_name, refs, [h[k] for k in keys]))
            exact[f"{method} / {split_name}"] = float(np.mean(
                [h[k] == r for k, r in zip(keys, refs, strict=True)]))
    df = pd.DataFrame(rows, columns=["method", "split", "style", "bleu1", "bleu2", "bleu3",
                                     "bleu4", "videos"])
    yield dg.Output(df, metadata={"table": markdown_preview(df, 40),
                                  "videos": len(evaluated),
                                  "videos_without_ground_truth": len(commands) - len(evaluated),
                                  "exact_match": dg.MetadataValue.json(exact),
                                  "backends": f"{config.hoi.backend} detector "
                                              f"({', '.join(f'{b}: {n}' for b, n in backend_of.items())}), "
                                              f"{config.namer.namer} namer"})
    yield dg.AssetCheckResult(check_name=HELD_OUT_CHECK, passed=not overlaps,
                              metadata={"overlaps": dg.MetadataValue.json(overlaps)})
