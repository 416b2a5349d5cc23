"""The Dagster Definitions of h2r_pipeline: assets, checks, jobs, schedules, sensors, resources."""

import dagster as dg

from h2r_pipeline.defs import (
    actions,
    checks,
    drl_comparison,
    ingest,
    objects,
    reports,
    robot,
    video,
)
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, robot_actions, video_batches
from h2r_pipeline.defs.conventions import apply_conventions, evaluation_automation_sensor
from h2r_pipeline.defs.sensors import make_batch_sensor
from h2r_pipeline.storage.io_manager import ParquetIOManager

#: modules whose assets are all partitioned by video batch, or that feed them
BATCH_ASSET_MODULES = [ingest, video]
ALL_MODULES = [ingest, video, actions, objects, robot, drl_comparison, reports]

#: kinds, owners, tags and automation conditions are set in one place (defs/conventions.py)
all_assets = apply_conventions(dg.load_assets_from_modules(ALL_MODULES))

per_batch = dg.AssetSelection.assets(
    *[a for a in all_assets if a.partitions_def == video_batches]
)
#: the assets that only read the raw files: what a batch needs before any model is involved
video_prep = dg.AssetSelection.assets(*dg.load_assets_from_modules(BATCH_ASSET_MODULES))
#: models trained on the batches' train splits (or reused from data/models/)
models = dg.AssetSelection.assets(
    actions.tsm_model, objects.object_namer_model, objects.video2command_model
)
video_evaluation = dg.AssetSelection.assets(actions.action_accuracy, objects.command_bleu)

video_batch_job = dg.define_asset_job(
    "video_batch_job",
    selection=per_batch,
    partitions_def=video_batches,
    description="All per-batch assets of one video batch: ingest (videos, rejections, ground "
    "truth), clips, keyframes, hand-object crops, selected objects, names, action labels, "
    "commands, their execution, and detection AP where the batch has per-frame truth. Needs "
    "the models (models_job).",
)
video_prep_job = dg.define_asset_job(
    "video_prep_job",
    selection=video_prep,
    partitions_def=video_batches,
    description="Ingest, downsampled clips and keyframes of one batch (no model needed).",
)
models_job = dg.define_asset_job(
    "models_job", selection=models,
    description="Train (or reuse committed) TSM, object namer and Video2Command baseline.",
)
hoi_detector_job = dg.define_asset_job(
    "hoi_detector_job", selection=dg.AssetSelection.assets(objects.hoi_detector_model),
    config={"ops": {"hoi_detector_model": {"config": {"allow_training": True}}}},
    description="Train the learned hand-object detector (torchvision) on the batches' keyframes, "
    "or register a local checkpoint; used by hand_object_crops with backend 'torchvision'.",
)
video_evaluation_job = dg.define_asset_job(
    "video_evaluation_job", selection=video_evaluation,
    description="Table 3 (action accuracy) and Tables 5-6 (command BLEU) over all batches.",
)

td3_policies_job = dg.define_asset_job(
    "td3_policies_job", selection=dg.AssetSelection.assets(robot.td3_policies),
    partitions_def=robot_actions,
    description="Train (or reuse committed) the TD3 policy of one action.",
)
baseline_policies_job = dg.define_asset_job(
    "baseline_policies_job", selection=dg.AssetSelection.assets(robot.baseline_policies),
    partitions_def=robot.baseline_partitions,
    config={"ops": {"baseline_policies": {"config": {"allow_training": True}}}},
    description="Train (or reuse committed) one RL baseline (SAC, DDPG, PPO, Asym-PPO) for one action.",
)
drl_comparison_job = dg.define_asset_job(
    "drl_comparison_job", selection=dg.AssetSelection.assets(drl_comparison.drl_comparison),
    partitions_def=drl_comparison.drl_partitions,
    config={"ops": {"drl_comparison": {"config": {"allow_training": True}}}},
    description="Train and evaluate (or reuse stored or committed) both priors of one algorithm "
    "and seed on one action: the DRL comparison. Launch a backfill over all partitions for the "
    "whole comparison; each run resumes from its checkpoints.",
)
drl_comparison_report_job = dg.define_asset_job(
    "drl_comparison_report_job",
    selection=dg.AssetSelection.assets(drl_comparison.drl_comparison_report),
    description="Pool the materialised comparison runs: Table 7 on equal terms, learning "
    "curves, box plots, return and success against the threshold.",
)
#: re-scored nightly: every policy, Table 3 and Tables 5-6 over all batches
reevaluation_job = dg.define_asset_job(
    "reevaluation_job",
    selection=dg.AssetSelection.assets(robot.policy_evaluation) | video_evaluation,
    description="Re-evaluate every policy (Table 7) and re-score action accuracy and BLEU.",
)
#: re-scored nightly per batch: the fused commands and their execution in simulation
batch_rescoring_job = dg.define_asset_job(
    "batch_rescoring_job",
    selection=dg.AssetSelection.assets(objects.commands, robot.command_execution),
    partitions_def=video_batches,
    description="Re-fuse a batch's commands and execute them in simulation with the current policies.",
)

NIGHTLY = "0 2 * * *"


# on by default (README: "Automation"); stop them on the Automation page or with
# `dagster schedule stop`
@dg.schedule(job=reevaluation_job, cron_schedule=NIGHTLY, execution_timezone="UTC",
             default_status=dg.DefaultScheduleStatus.RUNNING,
             description="Nightly re-evaluation of all policies and of the video-understanding tables.")
def nightly_reevaluation(context: dg.ScheduleEvaluationContext):
    return dg.RunRequest(run_key=f"reevaluation-{context.scheduled_execution_time:%Y-%m-%d}")


@dg.schedule(job=batch_rescoring_job, cron_schedule=NIGHTLY, execution_timezone="UTC",
             default_status=dg.DefaultScheduleStatus.RUNNING,
             description="Nightly re-scoring of every materialised video batch.")
def nightly_batch_rescoring(context: dg.ScheduleEvaluationContext):
    day = f"{context.scheduled_execution_time:%Y-%m-%d}"
    batches = context.instance.get_dynamic_partitions(video_batches.name)
    if not batches:
        return dg.SkipReason("no video batches yet")
    return [dg.RunRequest(run_key=f"rescore-{b}-{day}", partition_key=b) for b in sorted(batches)]


defs = dg.Definitions(
    assets=[*all_assets],
    asset_checks=checks.all_checks,
    jobs=[video_batch_job, video_prep_job, models_job, hoi_detector_job, video_evaluation_job,
          td3_policies_job, baseline_policies_job, drl_comparison_job, drl_comparison_report_job,
          reevaluation_job, batch_rescoring_job],
    schedules=[nightly_reevaluation, nightly_batch_rescoring],
    sensors=[make_batch_sensor(video_batch_job), evaluation_automation_sensor],
    # one process per run: on a laptop the steps of a run share 2 cores anyway, and a process
    # per step would re-import torch for each (docs/scaling-out.md has the distributed engines)
    executor=dg.in_process_executor,
    resources={
        "io_manager": ParquetIOManager(),
        "paths": H2RPaths(),
        "profile": H2RProfile(),
    },
)
