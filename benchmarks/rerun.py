"""Re-materialising an unchanged batch: wall time of the re-run divided by the first run.

Renders (or takes with ``--batch-dir``) a batch, materialises the per-batch assets twice in one
process on a fresh data root, and prints both times and their ratio (goal <= 0.1). The second
run finds every clip and keyframe folder cached under the same input hash, config and code
version, so only ingest's probing and hashing and the Parquet writes remain.

    .venv/bin/python benchmarks/rerun.py --videos 6
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import dagster as dg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--videos", type=int, default=6)
    ap.add_argument("--batch-dir", type=Path, default=None, help="use this batch folder")
    ap.add_argument("--repeat", type=int, default=2, help="unchanged re-runs to time")
    args = ap.parse_args()

    from h2r_pipeline.definitions import BATCH_ASSET_MODULES
    from h2r_pipeline.defs.common import H2RPaths, video_batches
    from h2r_pipeline.storage.io_manager import ParquetIOManager

    root = Path(tempfile.mkdtemp(prefix="h2r-rerun-"))
    batch_dir = root / "raw" / "bench"
    if args.batch_dir:
        shutil.copytree(args.batch_dir, batch_dir)
    else:
        from h2r_pipeline.synthetic import SynthConfig, generate_batch

        generate_batch(batch_dir, SynthConfig(n_videos=args.videos, seed=11))
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["bench"])
    assets = dg.load_assets_from_modules(BATCH_ASSET_MODULES)
    resources = {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root))}

    def run() -> float:
        t = time.perf_counter()
        res = dg.materialize(assets, partition_key="bench", instance=instance, resources=resources)
        assert res.success
        return time.perf_counter() - t

    first = run()
    reruns = [run() for _ in range(args.repeat)]
    best = min(reruns)
    names = sorted(k.to_user_string() for a in assets for k in a.keys)
    print(f"batch: {len(list(batch_dir.glob('*.mp4')))} videos; assets: {', '.join(names)}")
    print(f"first run        {first:8.2f} s")
    print(f"unchanged re-run {best:8.2f} s  (best of {len(reruns)})")
    print(f"ratio re-run / first: {best / first:.3f}  (goal <= 0.1)")
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
