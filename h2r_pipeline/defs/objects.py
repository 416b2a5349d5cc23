"""Interacted-objects assets (Sec. 3.4.1), commands (Eq. 3) and their BLEU (Tables 5-6).

Each asset runs one step of Algorithm 1 (``video_understanding/language/algorithm1.py``) or trains a
model of it; which detector and namer run is chosen in ``object_backends``.
"""

import json
from pathlib import Path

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
    config_lineage,
    file_artifact_metadata,
    markdown_preview,
    reuse_stored,
    video_batches,
)
from h2r_pipeline.defs.held_out import HELD_OUT_CHECK, held_out_rows, write_trained_on
from h2r_pipeline.defs.object_backends import (
    RENDERED_BATCH_MARKER,
    ActionSourceParams,
    BLEUParams,
    HOIParams,
    NamerParams,
    ablations_by_backend,
    backend_mismatch,
    hoi_checkpoint,
    hoi_detector_pointer,
    make_detector,
    make_namer,
    recorded_backends,
    resolve_action_source,
    resolve_backend,
)
from h2r_pipeline.defs.object_models import (
    AP_SCORE_THRESHOLD,
    FRAME_TRUTH,
    ap_on_test_split,
    frame_truth,
    namer_crops,
    train_detector,
    train_videos,
    with_seeds,
)
from h2r_pipeline.defs.reports import named_crops_metadata
from h2r_pipeline.ground_truth import with_ground_truth
from h2r_pipeline.model_store import committed_dir
from h2r_pipeline.settings import OBJECT_PROFILES
from h2r_pipeline.splits import videos_trained_on
from h2r_pipeline.storage.artifacts import cache_key, content_digests, per_video_records
from h2r_pipeline.storage.atomic import atomic_write_text, sha256_file
from h2r_pipeline.video_understanding.hoi import detection_metrics
from h2r_pipeline.video_understanding.hoi.detection import keyframe_detections
from h2r_pipeline.video_understanding.language import command_evaluation, video2command
from h2r_pipeline.video_understanding.language.algorithm1 import command_table
from h2r_pipeline.video_understanding.objects import interacted_objects as ioum
from h2r_pipeline.video_understanding.objects import object_naming, object_selection
from h2r_pipeline.video_understanding.objects.object_selection import SelectionConfig
from h2r_pipeline.video_understanding.objects.pretrained_namer import DEFAULT_HEAD
from h2r_pipeline.video_understanding.video.clips import read_frame

HOI_VERSION = code_version("h2r_pipeline.video_understanding.hoi.detection",
                           "h2r_pipeline.video_understanding.hoi.classical",
                           "h2r_pipeline.video_understanding.hoi.learned",
                           "h2r_pipeline.video_understanding.hoi.detection_metrics",
                           "h2r_pipeline.video_understanding.objects.interacted_objects",
                           "h2r_pipeline.video_understanding.hoi.hands",
                           "h2r_pipeline.video_understanding.objects.objectness",
                           "h2r_pipeline.video_understanding.hoi.landmarks")
SELECTION_VERSION = code_version("h2r_pipeline.video_understanding.objects.object_selection")
NAMING_VERSION = code_version("h2r_pipeline.video_understanding.objects.object_naming",
                              "h2r_pipeline.video_understanding.objects.pretrained_namer",
                              "h2r_pipeline.video_understanding.objects.open_vocabulary",
                              "h2r_pipeline.video_understanding.objects.efficientnet_lite")
CAPTION_VERSION = code_version(
    "h2r_pipeline.video_understanding.language.captioning", "h2r_pipeline.video_understanding.language.algorithm1",
    "h2r_pipeline.video_understanding.objects.interacted_objects",
)
PHYSICAL_VERSION = code_version(
    "h2r_pipeline.video_understanding.actions.physical_interaction",
    "h2r_pipeline.video_understanding.hoi.arm_region",
    "h2r_pipeline.video_understanding.hoi.hands", "h2r_pipeline.video_understanding.objects.objectness",
    "h2r_pipeline.video_understanding.hoi.landmarks",
    "h2r_pipeline.video_understanding.language.captioning",
    "h2r_pipeline.video_understanding.objects.pretrained_namer",
    "h2r_pipeline.video_understanding.objects.open_vocabulary",
)
BLEU_VERSION = code_version(
    "h2r_pipeline.video_understanding.language.metrics", "h2r_pipeline.video_understanding.language.video2command",
    "h2r_pipeline.video_understanding.objects.interacted_objects",
    "h2r_pipeline.video_understanding.language.algorithm1",
    "h2r_pipeline.video_understanding.language.command_evaluation", "h2r_pipeline.ground_truth",
)
DETECTION_COLUMNS = ["video_id", "frame_index", "kind", "x1", "y1", "x2", "y2", "score",
                     "contact", "crop_path"]
#: the rows of one video's detections, beside its crops
DETECTIONS_JSON = "detections.json"


def _clip_frames(clips: pd.DataFrame, video_id: str) -> tuple[list[np.ndarray], list[int]]:
    g = clips[clips["video_id"] == video_id].sort_values("frame_index")
    return [read_frame(p) for p in g["path"]], [int(i) for i in g["frame_index"]]


def _lazy_clip(clips: pd.DataFrame, video_id: str) -> tuple[ioum.LazyFrames, list[int]]:
    """A clip's frames read from disk only where they are used (detection samples a few)."""
    g = clips[clips["video_id"] == video_id].sort_values("frame_index")
    return ioum.LazyFrames(list(g["path"]), read_frame), [int(i) for i in g["frame_index"]]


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
    contents = content_digests(downsampled_clips)  # a replaced video keeps its frame paths
    if (hit := reuse_stored(context, files=[checkpoint] if checkpoint else [], sources={
            "downsampled_clips frames": cache_key(**contents)})) is not None:
        return hit
    batch_dir = paths.data.batch_dir(context.partition_key)
    backend = resolve_backend(config.backend, batch_dir)
    detector = make_detector(config, checkpoint, batch_dir)
    items, positions = _crop_items(context.partition_key, config, paths, downsampled_clips,
                                   keyframes, sha256_file(checkpoint) if checkpoint else backend,
                                   contents)
    made = per_video_records(items, lambda v, tmp, folder: ioum.detect_and_crop(
        detector, *_lazy_clip(downsampled_clips, v), positions[v], v, tmp, folder),
        DETECTIONS_JSON, context.log.info)
    df = pd.DataFrame(made.rows, columns=DETECTION_COLUMNS)
    return dg.Output(df, metadata={
        "detections": len(df), "hands": int((df["kind"] == "hand").sum()),
        "objects": int((df["kind"] == "object").sum()), "backend": backend,
        "backend_config": config.backend,
        "preview": markdown_preview(df.drop(columns=["crop_path"])),
        **artifact_metadata(made.folders)})


def _crop_items(batch: str, config: HOIParams, paths: H2RPaths, downsampled_clips: pd.DataFrame,
                keyframes: pd.DataFrame, detector_id: str, contents: dict[str, str]
                ) -> tuple[dict[str, tuple[Path, str]], dict[str, list[int]]]:
    """Per video: (crop folder, cache key), and the keyframes' positions in its clip."""
    items, positions = {}, {}
    for video_id, kf in keyframes.groupby("video_id", sort=True):
        v = str(video_id)
        positions[v] = [int(p) for p in kf.sort_values("position")["position"]]
        indices = downsampled_clips.loc[downsampled_clips["video_id"] == video_id, "frame_index"]
        key = cache_key(frames=[str(int(i)) for i in sorted(indices)], positions=positions[v],
                        cfg=config.dict(), code=HOI_VERSION, detector=detector_id,
                        contents=contents[v])
        items[v] = (paths.data.video_dir("hand_object_crops", batch, v), key)
    return items, positions


DETECTION_AP_COLUMNS = ["kind", "ap50", "videos", "keyframes"]


@dg.asset(partitions_def=video_batches, group_name=GROUP_EVAL, code_version=HOI_VERSION)
def detection_ap(
    context: dg.AssetExecutionContext, paths: H2RPaths, hand_object_crops: pd.DataFrame,
    keyframes: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is AP@0.5 of the batch's hand or object boxes on its keyframes, against the
    per-frame ground truth (frame_truth.parquet, which synthetic batches carry); no rows for a
    batch without it. Keyframes without a detection count as misses."""
    truth = frame_truth(paths, context.partition_key)
    rows = []
    if truth is not None and len(keyframes):
        per_video = keyframe_detections(hand_object_crops, keyframes)
        truth = truth[truth["video_id"].isin(per_video)]
        for kind in ("hand", "object"):
            ap = float(detection_metrics.average_precision(per_video, truth, kind))
            rows.append({"kind": kind, "ap50": ap, "videos": len(per_video),
                         "keyframes": len(keyframes)})
            context.log.info(f"AP@0.5 {kind} against the per-frame ground truth: {ap:.3f}")
    df = pd.DataFrame(rows, columns=DETECTION_AP_COLUMNS)
    return dg.Output(df, metadata={
        "table": markdown_preview(df),
        **{f"ap50_{r.kind}": r.ap50 for r in df.itertuples()},
        "ground_truth": FRAME_TRUTH if truth is not None else f"none (no {FRAME_TRUTH})"})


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
    root = paths.data.artifact_dir("selected_objects", context.partition_key)
    root.mkdir(parents=True, exist_ok=True)
    cfg = config.to_domain()
    df = object_selection.selection_table(
        keyframe_detections(hand_object_crops, keyframes), keyframes, read_frame, cfg, root)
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


@dg.asset(
    group_name=GROUP_VIDEO,
    code_version=NAMING_VERSION,
    ins={name: dg.AssetIn(partition_mapping=dg.AllPartitionMapping())
         for name in ("raw_videos", "annotations")},
)
def object_namer_model(
    context: dg.AssetExecutionContext, config: ModelParams, paths: H2RPaths,
    profile: H2RProfile, raw_videos: pd.DataFrame, annotations: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """One row: the embedded object namer (colour x category CNN) and its checkpoint. Trained
    in a run, its ``trained_on.json`` names the batches, splits and generator seeds."""
    prof = profile.value
    committed = committed_dir(paths.data, "object_namer_model", prof) / "model.pt"
    if config.reuse_committed and committed.is_file():
        checkpoint, source, n = committed, "committed", 0
    else:
        train = with_seeds(train_videos(raw_videos, list(config.train_batches)), annotations)
        data = namer_crops(paths, train)
        if not len(data):
            raise dg.Failure("object_namer_model: no training crops: needs a synthetic batch with "
                             f"a 'train' split and {FRAME_TRUTH}")
        checkpoint = paths.data.artifact_dir("object_namer_model") / "namer.pt"
        epochs = OBJECT_PROFILES[prof].namer_epochs
        object_naming.train_attribute_namer(
            data.crops, data.colours, data.categories, epochs, checkpoint, seed=0,
            progress=lambda e, loss: context.log.info(f"namer epoch {e}/{epochs}: loss {loss:.3f}"))
        source, n = "trained", len(data)
        write_trained_on(checkpoint, videos_trained_on(train))
    card = pd.DataFrame([{"model": "attribute_namer", "source": source,
                          "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                          "train_crops": n, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_crops": n,
                                     **file_artifact_metadata([Path(checkpoint)]),
                                     **config_lineage(context)})


class HOIDetectorParams(dg.Config):
    """Train the torchvision hand-object detector on keyframes and their synthetic ground-truth
    boxes, or register a local checkpoint in ``hoi_learned.train_hoi_detector``'s format (no
    training)."""

    checkpoint: str = ""
    #: batches whose ``train`` split trains and ``test`` split evaluates (empty: all)
    train_batches: list[str] = []
    #: training steps (0: the profile's)
    steps: int = 0
    #: at most this many keyframes train, and this many are evaluated (evenly spread)
    max_frames: int = 240
    #: training needs this (``hoi_detector_job`` sets it), so "Materialize all" does not train
    allow_training: bool = False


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
    steps = config.steps or OBJECT_PROFILES[prof].hoi_detector_steps
    detector, checkpoint, source, n = train_detector(context, config, paths, rv, keyframes, steps)
    ap, n_test = ap_on_test_split(detector, paths, rv, keyframes, config.max_frames)
    context.log.info(f"HOI detector AP@0.5 on {n_test} test keyframes: hand "
                     f"{ap['ap50_hand']:.3f}, object {ap['ap50_object']:.3f}")
    sha = sha256_file(checkpoint)
    atomic_write_text(hoi_detector_pointer(paths), json.dumps(
        {"checkpoint": str(checkpoint), "sha256": sha, "source": source}))
    card = pd.DataFrame([{"model": "hoi_detector", "source": source, "checkpoint": str(checkpoint),
                          "checkpoint_sha256": sha, "train_frames": n,
                          "steps": steps if source == "trained" else 0, "test_frames": n_test,
                          **ap, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_frames": n,
                                     "test_frames": n_test, **ap,
                                     "ap_score_threshold": AP_SCORE_THRESHOLD,
                                     **file_artifact_metadata([Path(checkpoint)]),
                                     **config_lineage(context)})


NAME_COLUMNS = ["video_id", "role", "phrase", "score", "candidates"]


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
    crops = [read_frame(p) for p in selected_objects["crop_path"]]
    cands = object_naming.name_candidates(namer, crops, k=3, roles=list(
        selected_objects["role"])) if crops else []
    df = pd.DataFrame([
        {"video_id": r.video_id, "role": r.role,
         "phrase": c[0][0] if c else object_naming.UNNAMED, "score": c[0][1] if c else 0.0,
         "candidates": json.dumps(c)}
        for r, c in zip(selected_objects.itertuples(), cands, strict=True)], columns=NAME_COLUMNS)
    out = paths.data.artifact_dir("object_names", context.partition_key)
    return dg.Output(df, metadata={"named": len(df), "namer": config.namer,
                                   **named_crops_metadata(context, selected_objects, df, out),
                                   "unnamed": int((df["phrase"] == object_naming.UNNAMED).sum()),
                                   "preview": markdown_preview(df.drop(columns=["candidates"]))})


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=PHYSICAL_VERSION)
def physical_interactions(
    context: dg.AssetExecutionContext, config: ActionSourceParams, paths: H2RPaths,
    downsampled_clips: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one video of recorded footage: what the tracked hand and the object did
    (carried in or out, the touched place changed or not, where it came to rest), the robot
    action that follows, the command with open-vocabulary names, and why. Empty for a batch
    whose actions come from the TSM (``config.source``; ``auto``: rendered batches)."""
    contents = content_digests(downsampled_clips)
    if (hit := reuse_stored(context, sources={
            "downsampled_clips frames": cache_key(**contents)})) is not None:
        return hit
    from h2r_pipeline.video_understanding.actions.physical_interaction import (
        PhysicalConfig,
        physical_table,
    )
    from h2r_pipeline.video_understanding.hoi.hands import HandLandmarker, HandLandmarkerConfig
    from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer

    source = resolve_action_source(config.source, paths.data.batch_dir(context.partition_key),
                                   config.detector)
    videos = sorted(downsampled_clips["video_id"].unique()) if source == "physical" else []
    # names from the open vocabulary on recorded footage; a batch rendered by `h2r synth` is a
    # catalogue domain, named as its TSM path names it (the catalogue head and the open
    # vocabulary mixed by the head's own weighting)
    rendered = (paths.data.batch_dir(context.partition_key) / RENDERED_BATCH_MARKER).is_file()
    # with every object's colour word, as the paper's commands say it; recorded footage
    # names the colour only where it tells the objects apart (PhysicalConfig.colour_words)
    namer_kw = {} if rendered else {"open_weight": 1.0}
    df = physical_table(
        videos, lambda v: _clip_frames(downsampled_clips, v)[0],
        HandLandmarker(HandLandmarkerConfig(tiles=True)) if videos else None,
        PretrainedNamer.load_default(**namer_kw) if videos else None,
        PhysicalConfig(colour_words="always" if rendered else "distinguish"),
        log=context.log.info)
    return dg.Output(df, metadata={
        "source": source, "videos": len(df),
        "actions": dg.MetadataValue.json(df["action"].fillna("none").value_counts().to_dict()),
        "preview": markdown_preview(df.drop(columns=["facts"]), 20)})


@dg.asset(partitions_def=video_batches, group_name=GROUP_VIDEO, code_version=CAPTION_VERSION)
def commands(
    context: dg.AssetExecutionContext, raw_videos: pd.DataFrame, action_labels: pd.DataFrame,
    object_names: pd.DataFrame, hand_object_crops: pd.DataFrame,
    physical_interactions: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one video's fused grammar-free command S = A + I (Eq. 3), e.g. ``put red
    block into yellow bowl``, with its score and top-3 alternatives (``none`` with a reason when
    no hand or object was found). Predicted from the video alone: command_bleu compares it with
    the ground truth."""
    if (hit := reuse_stored(context)) is not None:
        return hit
    df = command_table(list(raw_videos["video_id"]), action_labels, object_names,
                       hand_object_crops, physical_interactions)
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
        train = train_videos(annotations, list(config.train_batches)) \
            if len(annotations) else annotations
        train = train[train["command"] != ""] if len(train) else train
        if not len(train):
            raise dg.Failure("video2command_model: no video of split 'train' has a ground-truth "
                             "command")
        clips = [_clip_frames(downsampled_clips[downsampled_clips["partition"] == b], v)[0]
                 for b, v in zip(train["partition"], train["video_id"], strict=True)]
        checkpoint = paths.data.artifact_dir("video2command_model") / "video2command.pt"
        steps = OBJECT_PROFILES[prof].v2c_steps
        video2command.train_video2command(
            clips, list(train["command"]), steps, checkpoint, seed=0,
            progress=lambda s, loss: (s % 100 == 0) and context.log.info(
                f"video2command step {s}/{steps}: loss {loss:.3f}"))
        source, n = "trained", len(clips)
        write_trained_on(checkpoint, videos_trained_on(train))
    card = pd.DataFrame([{"model": "video2command", "source": source,
                          "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                          "train_clips": n, "profile": prof}])
    return dg.Output(card, metadata={"source": source, "train_clips": n,
                                     **file_artifact_metadata([Path(checkpoint)]),
                                     **config_lineage(context)})


BLEU_SPLITS = {"test": "standard", "novel": "novel"}
#: the ablations of Tables 5-6 (``command_evaluation``)
ABLATIONS = command_evaluation.ABLATIONS


def _held_out(evaluated: pd.DataFrame, annotations: pd.DataFrame, config: BLEUParams,
              models: dict[str, pd.DataFrame]) -> tuple[pd.DataFrame, list[str]]:
    """The evaluated rows held out from every model that ran, and the named overlaps."""
    namer_file = (DEFAULT_HEAD if config.namer.namer == "pretrained"  # the namer that ran
                  else models["the object namer"].iloc[0]["checkpoint"])
    overlaps: list[str] = []
    for model, card in models.items():
        if config.namer.namer == "llava" and model == "the object namer":
            continue  # the user's own LLaVA weights: nothing of this project trained them
        checkpoint = namer_file if model == "the object namer" else card.iloc[0]["checkpoint"]
        evaluated, found = held_out_rows(evaluated, annotations, checkpoint, model)
        overlaps += found
    return evaluated, overlaps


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
    context: dg.AssetExecutionContext, config: BLEUParams, paths: H2RPaths,
    annotations: pd.DataFrame, commands: pd.DataFrame, downsampled_clips: pd.DataFrame,
    keyframes: pd.DataFrame, action_labels: pd.DataFrame, object_namer_model: pd.DataFrame,
    video2command_model: pd.DataFrame, tsm_model: pd.DataFrame,
):
    """Each row is BLEU-1..4 of one method on one split in one style, shaped like Tables 5-6:
    ours, ours w/o keyframes, ours w/o object selection (Algorithm 1 with the configured
    backends, one switch off), and the Video2Command baseline, over the videos whose ground
    truth has a command. Metadata adds each method's exact-match rate."""
    evaluated = with_ground_truth(commands[["partition", "video_id", "command"]]
                                  if len(commands) else commands, annotations, "command")
    evaluated, overlaps = _held_out(
        evaluated[evaluated["split"].isin(list(BLEU_SPLITS))].reset_index(drop=True),
        annotations, config, {"the TSM": tsm_model, "the object namer": object_namer_model,
                              "Video2Command": video2command_model})
    for msg in overlaps:
        context.log.error(f"command_bleu leaves out: {msg}")
    batch_dirs = {b: paths.data.batch_dir(b) for b in sorted(set(evaluated["partition"]))}
    if why := backend_mismatch(recorded_backends(context, sorted(batch_dirs)), config, batch_dirs):
        raise dg.Failure(why)
    backend_of = {b: resolve_backend(config.hoi.backend, f) for b, f in batch_dirs.items()}
    per_backend = ablations_by_backend(config, paths, object_namer_model, batch_dirs)
    hyps = command_evaluation.hypotheses(
        evaluated, lambda b, v: _clip_frames(downsampled_clips[downsampled_clips["partition"] == b], v),
        keyframes, action_labels, lambda b: per_backend[backend_of[b]],
        video2command.Video2Command.load(video2command_model.iloc[0]["checkpoint"]),
        context.log.info)
    df, exact = command_evaluation.bleu_table(evaluated, hyps, BLEU_SPLITS)
    yield dg.Output(df, metadata={
        **config_lineage(context), "table": markdown_preview(df, 40), "videos": len(evaluated),
        "videos_without_ground_truth": len(commands) - len(evaluated),
        "exact_match": dg.MetadataValue.json(exact),
        "backends": f"{config.hoi.backend} detector "
                    f"({', '.join(f'{b}: {n}' for b, n in backend_of.items())}), "
                    f"{config.namer.namer} namer"})
    yield dg.AssetCheckResult(check_name=HELD_OUT_CHECK, passed=not overlaps,
                              metadata={"overlaps": dg.MetadataValue.json(overlaps)})
