"""Action Understanding Module assets: the TSM model, per-batch action labels, Table 3."""

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_ACTION,
    GROUP_EVAL,
    H2RPaths,
    H2RProfile,
    code_version,
    config_lineage,
    file_artifact_metadata,
    markdown_preview,
    picture_metadata,
    reuse_stored,
    video_batches,
)
from h2r_pipeline.defs.held_out import HELD_OUT_CHECK, held_out_rows, write_trained_on
from h2r_pipeline.ground_truth import with_ground_truth
from h2r_pipeline.model_store import committed_dir
from h2r_pipeline.splits import videos_trained_on

TSM_VERSION = code_version(*(f"h2r_pipeline.video_understanding.actions.{name}" for name in (
    "tsm", "clip_records", "clip_dataset", "tsm_config", "tsm_training", "tsm_inference",
    "tsm_plots")))
#: columns of the tsm_model card (``tsm_training.TSMFit.card``)
MODEL_CARD_COLUMNS = [
    "model", "source", "checkpoint", "checkpoint_sha256", "backbone", "n_segments", "size",
    "epochs", "steps", "val_top1", "train_clips", "val_clips", "train_seconds", "profile",
]


class TSMParams(dg.Config):
    """How ``tsm_model`` is obtained: reuse the committed checkpoint, or train on the batches."""

    #: reuse ``data/models/tsm_<profile>/model.pt`` when it exists instead of training
    reuse_committed: bool = True
    #: batches whose ``train`` split trains the model (empty: all); the ``test`` split is never
    #: seen in training, it is what ``action_accuracy`` reports
    train_batches: list[str] = []
    #: share of the train clips held out to validate each epoch and pick the best one
    val_fraction: float = 0.1
    #: override the profile's epoch count (0 keeps it)
    epochs: int = 0
    #: local torchvision ImageNet weights for a ResNet backbone (no download ever); empty keeps
    #: the profile's (``imagenet``: the packaged EfficientNet-Lite0 weights of ``quick``)
    pretrained_path: str = ""
    #: central share of each frame the network sees, for a camera that frames the workspace
    #: (0 keeps the profile's whole frame)
    roi: float = 0.0


def _records(annotations: pd.DataFrame, clips: pd.DataFrame, batches: list[str]):
    """Clip records of the labelled videos (action and split from the ground truth)."""
    from h2r_pipeline.video_understanding.actions.clip_records import records_from_index

    if annotations.empty:  # no batch has labels yet
        return []
    if batches:
        annotations = annotations[annotations["partition"].isin(batches)]
        clips = clips[clips["partition"].isin(batches)]
    return records_from_index(clips, annotations[annotations["action"] != ""], missing="skip")


def _train_config(params: TSMParams, profile: str):
    """The profile's TrainConfig with the asset config's overrides (0 / empty: the profile's)."""
    from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig

    overrides = {"epochs": params.epochs, "pretrained_path": params.pretrained_path,
                 "roi": params.roi}
    return TrainConfig.profile(profile, **{k: v for k, v in overrides.items() if v})


@dg.asset(
    group_name=GROUP_ACTION,
    code_version=TSM_VERSION,
    ins={
        "annotations": dg.AssetIn(partition_mapping=dg.AllPartitionMapping()),
        "downsampled_clips": dg.AssetIn(partition_mapping=dg.AllPartitionMapping()),
    },
)
def tsm_model(
    context: dg.AssetExecutionContext,
    config: TSMParams,
    paths: H2RPaths,
    profile: H2RProfile,
    annotations: pd.DataFrame,
    downsampled_clips: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """One row: the TSM action classifier (Sec. 3.4.2), its checkpoint and validation accuracy."""
    from h2r_pipeline.video_understanding.actions import tsm_training as aum  # torch: lazy
    from h2r_pipeline.video_understanding.actions.tsm_plots import plot_training_curve

    prof, out_dir = profile.value, paths.data.artifact_dir("tsm_model")
    committed = committed_dir(paths.data, "tsm_model", prof) / "model.pt"
    out_dir.mkdir(parents=True, exist_ok=True)
    if config.reuse_committed and committed.is_file():
        context.log.info(f"reusing committed TSM checkpoint {committed}")
        fit = aum.committed_tsm(committed)
    else:
        cfg = _train_config(config, prof)
        records = _records(annotations, downsampled_clips, list(config.train_batches))
        try:
            fit = aum.train_tsm_model(records, cfg, config.val_fraction, out_dir, TSM_VERSION,
                                      lambda e: context.log.info(aum.epoch_summary(e, cfg.epochs)))
        except aum.NoTrainingClips as e:
            raise dg.Failure(f"tsm_model: {e}; render a training batch (h2r synth) or keep "
                             "reuse_committed") from e
        trained_on = videos_trained_on(annotations, config.train_batches or None)
        write_trained_on(fit.checkpoint, trained_on)
    curve = (plot_training_curve(fit.history, out_dir / "training_curve.png")
             if fit.history else None)
    meta = {"source": fit.source, "checkpoint": dg.MetadataValue.path(str(fit.checkpoint)),
            "backbone": fit.config.backbone, "val_top1": float(fit.val_top1),
            "config": dg.MetadataValue.json(fit.config.to_dict()),
            **file_artifact_metadata([fit.checkpoint] + ([curve] if curve else [])),
            **config_lineage(context)}
    if curve:
        meta["training_curve"] = picture_metadata(context, curve)
    return dg.Output(pd.DataFrame([fit.card(prof)], columns=MODEL_CARD_COLUMNS), metadata=meta)


@dg.asset(
    partitions_def=video_batches,
    group_name=GROUP_ACTION,
    code_version=TSM_VERSION,
)
def action_labels(
    context: dg.AssetExecutionContext,
    tsm_model: pd.DataFrame,
    downsampled_clips: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one video: its top-5 action classes with probabilities and the robot primitive
    (predicted from the clip alone; the ground truth is compared in action_accuracy)."""
    if (hit := reuse_stored(context, files=[tsm_model.iloc[0]["checkpoint"]])) is not None:
        return hit
    from h2r_pipeline.video_understanding.actions.tsm_inference import label_clips  # torch: lazy

    df = label_clips(tsm_model.iloc[0]["checkpoint"], downsampled_clips, batch_size=4)
    context.log.info(f"{len(df)} clips labelled by the TSM")
    return dg.Output(
        df,
        metadata={
            "videos": len(df),
            "actions": dg.MetadataValue.json(df["action"].value_counts().to_dict()),
            "preview": markdown_preview(df[["video_id", "action", "confidence", "primitive"]]),
        },
    )


@dg.asset(
    group_name=GROUP_EVAL,
    code_version=TSM_VERSION,
    ins={name: dg.AssetIn(partition_mapping=dg.AllPartitionMapping())
         for name in ("action_labels", "annotations")},
    check_specs=[dg.AssetCheckSpec(
        HELD_OUT_CHECK, asset="action_accuracy", blocking=True,
        description="No evaluated video comes from a split or a generator seed that trained "
                    "the TSM (its manifest's or run's trained_on); such videos are left out "
                    "of the table and named here.")],
)
def action_accuracy(
    context: dg.AssetExecutionContext, paths: H2RPaths, tsm_model: pd.DataFrame,
    action_labels: pd.DataFrame, annotations: pd.DataFrame,
):
    """Each row is one (backbone, test set): top-1 and top-5 accuracy, shaped like Table 3,
    over the videos whose ground truth has an action and that nothing which trained the TSM
    touched."""
    from h2r_pipeline.video_understanding.actions.tsm_inference import TEST_SETS, accuracy_table

    labelled = with_ground_truth(action_labels, annotations, "action").rename(
        columns={"gt_action": "true_action"})
    # only the test splits are scored (a batch's train videos are never evaluated)
    labelled = labelled[labelled["split"].isin([split for *_, split in TEST_SETS])]
    labelled, overlaps = held_out_rows(labelled, annotations, tsm_model.iloc[0]["checkpoint"],
                                       "the TSM")
    for msg in overlaps:
        context.log.error(f"action_accuracy leaves out: {msg}")
    df, cms = accuracy_table(labelled, str(tsm_model.iloc[0]["backbone"]),
                             paths.data.artifact_dir("action_accuracy"))
    # not evaluated: no action label, a train split, or left out by the held-out check
    # short keys: the page's key column is as wide as its longest key (pictures beside it)
    meta = {"table": markdown_preview(df), "evaluated": len(labelled),
            "not_evaluated": len(action_labels) - len(labelled),
            **file_artifact_metadata(cms)}
    for png in cms:
        meta[png.stem.replace("confusion_", "cm_")] = picture_metadata(context, png)
    yield dg.Output(df, metadata=meta)
    yield dg.AssetCheckResult(check_name=HELD_OUT_CHECK, passed=not overlaps,
                              metadata={"overlaps": dg.MetadataValue.json(overlaps)})
