"""Action Understanding Module assets: the TSM model, per-batch action labels, Table 3."""

from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_ACTION,
    GROUP_EVAL,
    H2RPaths,
    H2RProfile,
    code_version,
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
from h2r_pipeline.storage.artifacts import cache_key
from h2r_pipeline.storage.atomic import sha256_file
from h2r_pipeline.vocabulary import ACTION_NAMES

TSM_VERSION = code_version(
    "h2r_pipeline.video_understanding.tsm", "h2r_pipeline.video_understanding.action_understanding"
)
#: columns of aum.action_label_rows
LABEL_COLUMNS = ["video_id", "action", "primitive", "confidence", "top_actions", "top_probs",
                 "true_action", "split"]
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
    #: local torchvision ImageNet weights for the backbone (no download ever)
    pretrained_path: str = ""
    #: central share of each frame the network sees, for a camera that frames the workspace
    #: (0 keeps the profile's whole frame)
    roi: float = 0.0


def _records(annotations: pd.DataFrame, clips: pd.DataFrame, batches: list[str]):
    """Clip records of the labelled videos (action and split from the ground truth)."""
    from h2r_pipeline.video_understanding import action_understanding as aum  # torch: lazy

    if annotations.empty:  # no batch has labels yet
        return []
    if batches:
        annotations = annotations[annotations["partition"].isin(batches)]
        clips = clips[clips["partition"].isin(batches)]
    return aum.records_from_index(clips, annotations[annotations["action"] != ""],
                                  missing="skip")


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
    from h2r_pipeline.video_understanding import action_understanding as aum  # torch: lazy

    prof = profile.value
    committed = committed_dir(paths.data, "tsm_model", prof) / "model.pt"
    out_dir = paths.data.artifact_dir("tsm_model")
    out_dir.mkdir(parents=True, exist_ok=True)
    if config.reuse_committed and committed.is_file():
        model, meta = aum.load_tsm(committed, device="cpu")
        cfg, history = meta["config"], meta.get("history", [])
        checkpoint, source = committed, "committed"
        steps, seconds = int(meta.get("steps", 0)), float(meta.get("train_seconds", 0.0))
        n_train, n_val = int(meta.get("train_clips", 0)), int(meta.get("val_clips", 0))
        context.log.info(f"reusing committed TSM checkpoint {committed}")
        del model
    else:
        records = _records(annotations, downsampled_clips, list(config.train_batches))
        train, val = aum.holdout_split(
            [r for r in records if r.split == "train" and r.label is not None], config.val_fraction)
        if not train:
            raise dg.Failure("tsm_model: no clips with split 'train' in the selected batches; "
                             "render a training batch (h2r synth) or keep reuse_committed")
        overrides = {"epochs": config.epochs} if config.epochs else {}
        if config.pretrained_path:
            overrides["pretrained_path"] = config.pretrained_path
        if config.roi:
            overrides["roi"] = config.roi
        cfg = aum.TrainConfig.profile(prof, **overrides)
        key = cache_key(clips=sorted(r.video_id for r in train), config=cfg.to_dict(),
                        code=TSM_VERSION)
        run_dir = out_dir / f"run-{key}"

        def log_epoch(e: dict) -> None:
            context.log.info(
                f"epoch {e['epoch']}/{cfg.epochs}: loss {e['train_loss']:.3f} "
                f"train acc {e['train_acc']:.3f} val top-1 {e.get('val_top1', float('nan')):.3f} "
                f"({e['seconds']:.0f} s)"
            )

        result = aum.train_tsm(train, val, cfg, run_dir, progress=log_epoch)
        checkpoint, source, history = result.best_checkpoint, "trained", result.history
        write_trained_on(checkpoint, videos_trained_on(annotations, config.train_batches or None))
        steps, seconds, n_train, n_val = result.steps, result.seconds, len(train), len(val)
    val_top1 = max((h.get("val_top1", 0.0) for h in history), default=float("nan"))
    curve = aum.plot_training_curve(history, out_dir / "training_curve.png") if history else None
    card = pd.DataFrame(
        [
            {
                "model": "tsm", "source": source, "checkpoint": str(checkpoint),
                "checkpoint_sha256": sha256_file(checkpoint), "backbone": cfg.backbone,
                "n_segments": cfg.n_segments, "size": cfg.size, "epochs": len(history),
                "steps": steps, "val_top1": val_top1, "train_clips": n_train,
                "val_clips": n_val,
                "train_seconds": seconds, "profile": prof,
            }
        ],
        columns=MODEL_CARD_COLUMNS,
    )
    meta = {
        "source": source,
        "checkpoint": dg.MetadataValue.path(str(checkpoint)),
        "backbone": cfg.backbone,
        "val_top1": float(val_top1),
        "config": dg.MetadataValue.json(cfg.to_dict()),
        **file_artifact_metadata([Path(checkpoint)] + ([curve] if curve else [])),
    }
    if curve:
        meta["training_curve"] = picture_metadata(context, curve)
    return dg.Output(card, metadata=meta)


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
    from h2r_pipeline.video_understanding import action_understanding as aum  # torch: lazy

    checkpoint = tsm_model.iloc[0]["checkpoint"]
    model, meta = aum.load_tsm(checkpoint)
    cfg = meta["config"]
    records = aum.records_from_index(downsampled_clips, None)
    probs = aum.predict(model, records, cfg, batch_size=4)
    rows = aum.action_label_rows(records, probs, cfg.class_names)
    df = pd.DataFrame(rows, columns=LABEL_COLUMNS).drop(columns=["true_action", "split"])
    for i, name in enumerate(cfg.class_names):
        df[f"p_{name}"] = probs[:, i] if len(rows) else []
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
    from h2r_pipeline.video_understanding import action_understanding as aum  # torch: lazy

    backbone = str(tsm_model.iloc[0]["backbone"])
    labelled = with_ground_truth(action_labels, annotations, "action").rename(
        columns={"gt_action": "true_action"})
    # only the test splits are scored (a batch's train videos are never evaluated)
    labelled = labelled[labelled["split"].isin(["test", "novel"])]
    labelled, overlaps = held_out_rows(labelled, annotations, tsm_model.iloc[0]["checkpoint"],
                                       "the TSM")
    for msg in overlaps:
        context.log.error(f"action_accuracy leaves out: {msg}")
    rows, cms = [], []
    for test_set, name, mask in [
        ("test set 1", "standard test split", labelled["split"] == "test"),
        ("test set 2", "novel-object split", labelled["split"] == "novel"),
    ]:
        sub = labelled[mask]
        if sub.empty:
            continue
        labels = [ACTION_NAMES.index(a) for a in sub["true_action"]]
        probs = sub[[f"p_{n}" for n in ACTION_NAMES]].to_numpy()
        acc = aum.topk_accuracy(probs, labels, ks=(1, 5))
        rows.append({"backbone": backbone, "test_set": test_set, "description": name,
                     "top1": 100 * acc["top1"], "top5": 100 * acc["top5"], "clips": len(sub)})
        cm = aum.confusion_matrix(probs, labels, len(ACTION_NAMES))
        png = paths.data.artifact_dir("action_accuracy") / f"confusion_{test_set.replace(' ', '_')}.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        aum.plot_confusion_matrix(cm, list(ACTION_NAMES), png)
        cms.append(png)
    df = pd.DataFrame(rows, columns=["backbone", "test_set", "description", "top1", "top5", "clips"])
    # not evaluated: no action label, a train split, or left out by the held-out check
    meta = {"table": markdown_preview(df), "videos_evaluated": len(labelled),
            "videos_not_evaluated": len(action_labels) - len(labelled),
            **file_artifact_metadata(cms)}
    for png in cms:
        meta[png.stem] = picture_metadata(context, png)
    yield dg.Output(df, metadata=meta)
    yield dg.AssetCheckResult(check_name=HELD_OUT_CHECK, passed=not overlaps,
                              metadata={"overlaps": dg.MetadataValue.json(overlaps)})
