"""Materialise the per-batch video assets of one batch in this process (a test helper script).

Usage: ``python run_batch.py <data root> <batch> <module> [<module> ...]`` with the asset modules
of ``h2r_pipeline.definitions.BATCH_ASSET_MODULES`` (what a batch needs before any model is
involved). Importing only those modules, not the whole Definitions, keeps the start short. It
uses an ephemeral Dagster instance, prints ``RUN_ID <id> SUCCESS|FAILURE`` and exits 0 on success.
"""

import importlib
import sys

import dagster as dg

from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.storage.io_manager import ParquetIOManager


def main(root: str, batch: str, module_names: list[str]) -> int:
    modules = [importlib.import_module(name) for name in module_names]
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    result = dg.materialize(
        dg.load_assets_from_modules(modules),
        partition_key=batch,
        instance=instance,
        resources={"io_manager": ParquetIOManager(root=root), "paths": H2RPaths(root=root),
                   "profile": H2RProfile(name="smoke")},
        raise_on_error=False,
    )
    print("RUN_ID", result.run_id, "SUCCESS" if result.success else "FAILURE", flush=True)
    return 0 if result.success else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3:]))
