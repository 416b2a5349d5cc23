"""The Dagster Definitions of h2r_pipeline: assets, checks, jobs, schedules, sensors, resources."""

import dagster as dg

from h2r_pipeline.defs import actions, ingest, objects, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.defs.sensors import make_batch_sensor
from h2r_pipeline.storage.io_manager import ParquetIOManager

#: modules whose assets are all partitioned by video batch, or that feed them
BATCH_ASSET_MODULES = [ingest, video]
ALL_MODULES = [ingest, video, actions, objects]

all_assets = dg.load_assets_from_modules(ALL_MODULES)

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
    description="All per-batch assets of one video batch: ingest, clips, keyframes, hand-object "
    "crops, selected objects, names, action labels, commands. Needs the models (models_job).",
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
video_evaluation_job = dg.define_asset_job(
    "video_evaluation_job", selection=video_evaluation,
    description="Table 3 (action accuracy) and Tables 5-6 (command BLEU) over all batches.",
)

defs = dg.Definitions(
    assets=[*all_assets],
    jobs=[video_batch_job, video_prep_job, models_job, video_evaluation_job],
    sensors=[make_batch_sensor(video_batch_job)],
    resources={
        "io_manager": ParquetIOManager(),
        "paths": H2RPaths(),
        "profile": H2RProfile(),
    },
)
