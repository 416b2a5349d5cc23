"""Is "ours" above each ablation? BLEU of Tables 5-6 on a batch large enough to mean it.

Renders (or reuses, with ``--data-root``) a synthetic batch of held-out test videos, runs the
per-batch chain with the committed quick models (``data/models/``) and ``command_bleu``
(ours, ours w/o key frame, ours w/o object sel., Video2Command), then prints corpus BLEU-1..4
and exact match per method and whether ours is at or above each ablation on BLEU-4 and on
exact match. Too slow for CI (minutes for 60 videos on 2 cores); the CI chain tests check
the wiring on 4-video batches instead.

    .venv/bin/python benchmarks/command_bleu_ablations.py --videos 60
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--videos", type=int, default=60)
    p.add_argument("--seed", type=int, default=31)
    p.add_argument("--size", default="160x120", help="WIDTHxHEIGHT (the TSM was trained at 160x120)")
    p.add_argument("--data-root", default="", help="reuse this data root (default: a temp dir)")
    args = p.parse_args(argv)

    root = Path(args.data_root or tempfile.mkdtemp(prefix="bleu_ablations_")) / "data"
    os.environ.update(H2R_DATA_ROOT=str(root), H2R_PROFILE="quick")
    import dagster as dg

    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import video_batches
    from h2r_pipeline.storage.catalog import Catalog
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    batch = "bleu_eval"
    w, h = (int(v) for v in args.size.split("x"))
    if not (root / "raw" / batch).is_dir():
        t0 = time.time()
        generate_batch(root / "raw" / batch, SynthConfig(n_videos=args.videos, seed=args.seed,
                                                         size=(w, h), fps=15, test_fraction=1.0))
        print(f"rendered {args.videos} test videos in {time.time() - t0:.0f} s")
    if not (root / "models").exists():
        (root / "models").symlink_to(REPO / "data" / "models")
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    t0 = time.time()
    for job, part in (("models_job", None), ("video_batch_job", batch),
                      ("video_evaluation_job", None)):
        res = defs.resolve_job_def(job).execute_in_process(
            instance=instance, partition_key=part, raise_on_error=False)
        if not res.success:
            print(f"{job} failed")
            return 1
    print(f"chain and evaluation in {time.time() - t0:.0f} s")
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    bleu = cat.query("SELECT method, bleu1, bleu2, bleu3, bleu4, videos FROM command_bleu "
                     "WHERE style = 'corpus' ORDER BY method")
    meta = instance.get_latest_materialization_event(
        dg.AssetKey("command_bleu")).asset_materialization.metadata
    exact = {k.split(" / ")[0]: v for k, v in meta["exact_match"].value.items()}
    bleu["exact_match"] = bleu["method"].map(exact)
    print(bleu.round(3).to_string(index=False))
    ours = bleu.set_index("method").loc["ours"]
    ok = True
    for method in ("ours w/o key frame", "ours w/o object sel."):
        other = bleu.set_index("method").loc[method]
        for col in ("bleu4", "exact_match"):
            above = ours[col] >= other[col]
            ok &= bool(above)
            print(f"ours {col} {ours[col]:.3f} {'>=' if above else '<'} {method} {other[col]:.3f}")
    print("ours is at or above each ablation" if ok else "ours is NOT above every ablation")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
