"""Re-materialising an unchanged batch: wall time of the re-run divided by the first run.

On a fresh data root, renders (or copies with ``--batch-dir``) a batch and materialises its
per-batch assets twice in one process, printing both times and their ratio (goal <= 0.1).

``--chain full`` (default) is the whole ``video_batch_job`` selection: ingest, clips,
keyframes, hand-object crops, selected objects, object names, action labels, commands and
their execution in PyBullet. Its models are set up first, outside the timing: the committed
namer (``data/models/namer_quick``) and TD3 policies (``data/policies/*``), and a tiny TSM
trained once here (smoke profile) on a small training batch. ``--chain prep`` is ingest,
downsampled clips and keyframes only.

The re-run finds every asset's inputs, code version, config and model files unchanged
(``defs.common.reuse_stored``) and reads the stored tables back. The remainder is split into
the time inside the steps (from the event log) and Dagster's own per-run cost, compared with a
chain of no-op assets of the same shape. ``--profile FILE`` writes cProfile stats of a re-run.

    .venv/bin/python benchmarks/rerun.py --videos 6
    .venv/bin/python benchmarks/rerun.py --chain prep --videos 6
"""

from __future__ import annotations

import argparse
import cProfile
import shutil
import tempfile
import time
from pathlib import Path

import dagster as dg

#: console output of the timed runs: warnings only (the events are still stored as usual)
QUIET = {"loggers": {"console": {"config": {"log_level": "WARNING"}}}}


def _step_seconds(instance: dg.DagsterInstance, run_id: str) -> dict[str, float]:
    """Seconds from STEP_START to STEP_SUCCESS of each step of a run."""
    starts: dict[str, float] = {}
    out: dict[str, float] = {}
    for rec in instance.all_logs(run_id):
        ev = rec.dagster_event
        if ev is None or rec.step_key is None:
            continue
        if ev.event_type == dg.DagsterEventType.STEP_START:
            starts[rec.step_key] = rec.timestamp
        elif ev.event_type == dg.DagsterEventType.STEP_SUCCESS and rec.step_key in starts:
            out[rec.step_key] = rec.timestamp - starts[rec.step_key]
    return out


def _noop_chain_seconds(names: list[str], instance: dg.DagsterInstance) -> float:
    """Wall time of materialising no-op assets with the same names and partitioning (linear chain)."""
    from h2r_pipeline.defs.common import video_batches

    assets = []
    prev = None
    for name in names:
        deps = [prev] if prev else []

        @dg.asset(name=f"noop_{name}", partitions_def=video_batches, deps=deps)
        def _noop() -> None:
            return None

        assets.append(_noop)
        prev = _noop
    t = time.perf_counter()
    res = dg.materialize(assets, partition_key="bench", instance=instance, run_config=QUIET)
    assert res.success
    return time.perf_counter() - t


def _render(folder: Path, **config) -> None:
    """Render a synthetic batch in a child process (PyBullet's EGL renderer and torch do not
    share a process safely)."""
    import multiprocessing as mp

    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    proc = mp.get_context("spawn").Process(target=generate_batch,
                                           args=(folder, SynthConfig(**config)))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise RuntimeError(f"{folder}: rendering the batch failed (exit code {proc.exitcode})")


def _setup_models(root: Path, instance: dg.DagsterInstance, all_assets, resources: dict,
                  train_videos: int) -> None:
    """Prep a small training batch, train a tiny TSM on it; card the committed namer and policies."""
    from h2r_pipeline.defs import actions, ingest, objects, robot, video
    from h2r_pipeline.defs.common import H2RProfile
    from h2r_pipeline.vocabulary import PRIMITIVES

    _render(root / "raw" / "train", n_videos=train_videos, seed=5, size=(160, 120), fps=10,
            test_fraction=0.0)
    prep = [ingest.ingest_batch, video.downsampled_clips, video.keyframes]
    assert dg.materialize(prep, partition_key="train", instance=instance,
                          resources=resources).success
    smoke = {**resources, "profile": H2RProfile(name="smoke")}
    cfg = {"config": {"train_batches": ["train"], "reuse_committed": False}}
    assert dg.materialize(all_assets, selection=[actions.tsm_model], instance=instance,
                          resources=smoke, run_config={"ops": {"tsm_model": cfg}}).success
    assert dg.materialize(all_assets, selection=[objects.object_namer_model], instance=instance,
                          resources=resources).success
    for action in PRIMITIVES:
        assert dg.materialize(all_assets, selection=[robot.td3_policies], partition_key=action,
                              instance=instance, resources=resources).success


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chain", choices=["full", "prep"], default="full")
    ap.add_argument("--videos", type=int, default=6)
    ap.add_argument("--train-videos", type=int, default=10, help="videos training the tiny TSM")
    ap.add_argument("--batch-dir", type=Path, default=None, help="use this batch folder")
    ap.add_argument("--repeat", type=int, default=2, help="unchanged re-runs to time")
    ap.add_argument("--profile", type=Path, default=None, help="cProfile stats of the last re-run")
    ap.add_argument("--keep", action="store_true", help="keep the temporary data root")
    args = ap.parse_args()

    from h2r_pipeline.definitions import BATCH_ASSET_MODULES, all_assets
    from h2r_pipeline.definitions import per_batch as per_batch_selection
    from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
    from h2r_pipeline.storage.io_manager import ParquetIOManager

    root = Path(tempfile.mkdtemp(prefix="h2r-rerun-"))
    batch_dir = root / "raw" / "bench"
    if args.batch_dir:
        shutil.copytree(args.batch_dir, batch_dir)
    else:
        _render(batch_dir, n_videos=args.videos, seed=11, test_fraction=1.0)
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["bench", "train"])
    resources = {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root)),
                 "profile": H2RProfile(name="quick")}
    if args.chain == "full":
        t = time.perf_counter()
        _setup_models(root, instance, all_assets, resources, args.train_videos)
        print(f"setup (training batch, tiny TSM, committed namer and policies): "
              f"{time.perf_counter() - t:.1f} s")
        selected = [a for a in all_assets if a.partitions_def == video_batches]
        kwargs = {"assets": all_assets, "selection": per_batch_selection}
    else:
        selected = dg.load_assets_from_modules(BATCH_ASSET_MODULES)
        kwargs = {"assets": selected}

    def run() -> tuple[float, str]:
        t = time.perf_counter()
        res = dg.materialize(**kwargs, partition_key="bench", instance=instance,
                             resources=resources, run_config=QUIET)
        assert res.success
        return time.perf_counter() - t, res.run_id

    first, first_run = run()
    reruns = []
    for i in range(args.repeat):
        if args.profile and i == args.repeat - 1:
            prof = cProfile.Profile()
            prof.enable()
            reruns.append(run())
            prof.disable()
            prof.dump_stats(str(args.profile))
        else:
            reruns.append(run())
    best, best_run = min(reruns)
    steps_first = _step_seconds(instance, first_run)
    steps_best = _step_seconds(instance, best_run)
    names = sorted(k.to_user_string() for a in selected for k in a.keys)
    noop = _noop_chain_seconds(sorted(steps_best), instance)

    print(f"chain: {args.chain}; batch: {len(list(batch_dir.glob('*.mp4')))} videos; "
          f"assets: {', '.join(names)}")
    print(f"{'step':24s} {'first s':>9s} {'re-run s':>9s}")
    for step in sorted(steps_first):
        print(f"{step:24s} {steps_first[step]:9.3f} {steps_best.get(step, float('nan')):9.3f}")
    inside = sum(steps_best.values())
    print(f"first run        {first:8.2f} s")
    print(f"unchanged re-run {best:8.2f} s  (best of {len(reruns)}; {inside:.2f} s inside the "
          f"{len(steps_best)} steps, {best - inside:.2f} s Dagster run overhead around them)")
    print(f"no-op chain of {len(steps_best)} steps (Dagster alone): {noop:.2f} s")
    print(f"ratio re-run / first: {best / first:.3f}  (goal <= 0.1)")
    if args.keep:
        print(f"data root kept: {root}")
    else:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
