"""The Dagster Definitions of h2r_pipeline: assets, checks, jobs, schedules, sensors, resources."""


import dagster as dg

from h2r_pipeline.defs import ingest, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.defs.sensors import make_batch_sensor
from h2r_pipeline.storage.io_manager import ParquetIOManager

BATCH_ASSET_MODULES = [ingest, video]

batch_assets = dg.load_assets_from_modules(BATCH_ASSET_MODULES)

#: Every asset partitioned by video batch, in one job: what the sensor runs for a new batch.
video_batch_job = dg.define_asset_job(
    "video_batch_job",
    selection=dg.AssetSelection.assets(*batch_assets),
    partitions_def=video_batches,
    description="All per-batch assets of one video batch, from ingest to the latest stage.",
)

defs = dg.Definitions(
    assets=[*batch_assets],
    jobs=[video_batch_job],
    sensors=[make_batch_sensor(video_batch_job)],
    resources={
        "io_manager": ParquetIOManager(),
        "paths": H2RPaths(),
        "profile": H2RProfile(),
    },
)
