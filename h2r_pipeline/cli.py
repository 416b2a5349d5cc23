"""The ``h2r`` command: generate demonstrations, run the demo chain, query the warehouse."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from h2r_pipeline.console import print_frame, progress_bar
from h2r_pipeline.settings import DataPaths, data_root

SAMPLE_BATCH = "sample"
#: ``h2r query --timeout``'s default (``storage.catalog.DEFAULT_QUERY_TIMEOUT_S``, kept here so
#: that ``h2r --help`` imports no DuckDB)
DEFAULT_QUERY_TIMEOUT_S = 300.0

#: The summary ``h2r demo`` prints; each entry is (title, SQL). Views that do not exist yet
#: (an asset not materialised) are skipped.
SUMMARY_QUERIES: list[tuple[str, str]] = [
    (
        "Videos per batch (accepted / rejected)",
        "SELECT r.partition AS batch, count(*) AS accepted, "
        "(SELECT count(*) FROM rejected_videos j WHERE j.partition = r.partition) AS rejected "
        "FROM raw_videos r GROUP BY r.partition ORDER BY batch",
    ),
    (
        "Frames kept by frame-rate reduction and keyframes",
        "SELECT d.partition AS batch, count(DISTINCT d.video_id) AS clips, count(*) AS frames, "
        "(SELECT count(*) FROM keyframes k WHERE k.partition = d.partition) AS keyframes "
        "FROM downsampled_clips d GROUP BY d.partition ORDER BY batch",
    ),
    (
        "Action recognition (Table 3)",
        "SELECT backbone, test_set, description, round(top1, 1) AS top1, round(top5, 1) AS top5, "
        "clips FROM action_accuracy ORDER BY test_set",
    ),
    (
        "Fused commands of the sample batch (first 10)",
        "SELECT c.video_id, c.command, round(c.score, 2) AS score, a.command AS ground_truth "
        "FROM commands c LEFT JOIN annotations a USING (partition, video_id) "
        "WHERE c.partition = 'sample' ORDER BY c.video_id LIMIT 10",
    ),
    (
        "Command BLEU (Tables 5-6, sentence style)",
        "SELECT split, method, round(bleu1, 3) AS bleu1, round(bleu2, 3) AS bleu2, "
        "round(bleu3, 3) AS bleu3, round(bleu4, 3) AS bleu4, videos FROM command_bleu "
        "WHERE style = 'sentence' ORDER BY split DESC, method",
    ),
    (
        "Policy success held for 10 steps, by threshold (Table 7, %; trained_with: what ran)",
        "PIVOT (SELECT algorithm, trained_with, action, threshold_cm, "
        "round(100 * success_rate) AS success FROM policy_evaluation) ON threshold_cm "
        "USING first(success) ORDER BY algorithm, action",
    ),
    (
        "DRL comparison on equal terms: held-out success at 2 cm pooled over seeds (%, "
        "Wilson 95%)",
        "SELECT env_variant AS env, action, prior, algorithm, steps, seeds, episodes, "
        "round(100 * success_rate) AS success, "
        "round(100 * wilson_low) AS low, round(100 * wilson_high) AS high, "
        "round(avg_discounted_return, 2) AS avg_return, round(train_seconds_mean) AS run_s "
        "FROM drl_comparison_table WHERE threshold_cm = 2 "
        "ORDER BY env, action, prior, success DESC, avg_return DESC",
    ),
    (
        "Commands executed in simulation",
        "SELECT partition AS batch, outcome, coalesce(used, '') AS used, count(*) AS commands "
        "FROM command_execution GROUP BY ALL ORDER BY batch, outcome",
    ),
    (
        "Lineage: latest materialisation of each asset",
        "SELECT asset, count(DISTINCT partition) AS partitions, max(finished_at) AS finished, "
        "sum(row_count) AS rows FROM lineage WHERE kind = 'table' GROUP BY asset ORDER BY finished",
    ),
]


def _paths(args: argparse.Namespace) -> DataPaths:
    return DataPaths(Path(args.data_root).resolve() if args.data_root else data_root())


def cmd_synth(args: argparse.Namespace) -> int:
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    w, h = (int(v) for v in args.size.lower().split("x"))
    out = _paths(args).batch_dir(args.batch)
    config = SynthConfig(
        n_videos=args.videos, seed=args.seed, object_set=args.objects, size=(w, h), fps=args.fps
    )
    t0 = time.time()
    df = generate_batch(out, config, progress=progress_bar(f"synth {args.batch}"))
    print(f"\nwrote {len(df)} videos to {out} in {time.time() - t0:.1f} s")
    return 0


def cmd_query(args: argparse.Namespace) -> int:
    from h2r_pipeline.storage.catalog import Catalog

    paths = _paths(args)
    if not paths.duckdb.exists():
        print(f"{paths.duckdb}: no warehouse yet; run `make demo` or materialise assets first",
              file=sys.stderr)
        return 2
    cat = Catalog(paths.duckdb, paths.warehouse)
    timeout = args.timeout if args.timeout > 0 else None
    try:
        results = cat.query_all(args.sql, timeout_s=timeout)
    except Exception as exc:  # duckdb raises many error types; show the message, not a trace
        print(f"query failed: {exc}", file=sys.stderr)
        return 1
    for i, (statement, df) in enumerate(results, start=1):
        if len(results) > 1:  # several statements: each result, headed by its statement
            print(("" if i == 1 else "\n") + f"-- [{i}/{len(results)}] "
                  + " ".join(statement.split()))
        print_frame(df, args.format)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from h2r_pipeline import demo

    paths = _paths(args)
    os.environ.setdefault("H2R_DATA_ROOT", str(paths.root))
    return demo.run_demo(paths, batch=args.batch, profile=args.profile, summary=SUMMARY_QUERIES)


def cmd_export_models(args: argparse.Namespace) -> int:
    import pandas as pd

    from h2r_pipeline.model_store import MODEL_ASSETS, export_model
    from h2r_pipeline.storage.io_manager import partition_file

    paths = _paths(args)
    done = 0
    for asset in args.assets or list(MODEL_ASSETS):
        f = partition_file(paths.warehouse, asset, None)
        if not f.is_file():
            print(f"{asset}: not materialised ({f}); skipped", file=sys.stderr)
            continue
        card = pd.read_parquet(f).iloc[0]
        if card["source"] != "trained":
            print(f"{asset}: the materialised model is itself a committed one; skipped")
            continue
        evaluation = {}
        acc = partition_file(paths.warehouse, "action_accuracy", None)
        if asset == "tsm_model" and acc.is_file():
            evaluation["action_accuracy"] = pd.read_parquet(acc).drop(
                columns=["partition"]).to_dict("records")
        target = export_model(paths, asset, card, args.made_by, evaluation)
        print(f"{asset}: exported to {target} ({target.stat().st_size / 1e6:.1f} MB)")
        done += 1
    return 0 if done else 1


def cmd_train_models(args: argparse.Namespace) -> int:
    """Train the vision models on a batch's train split and export them to data/models/."""
    import dagster as dg

    from h2r_pipeline import demo
    from h2r_pipeline.defs.common import video_batches
    from h2r_pipeline.model_store import MODEL_ASSETS
    from h2r_pipeline.run_launch import CodeLocationRuns

    swallowed = [b for b in args.train_batch if b in MODEL_ASSETS]
    if swallowed:  # argparse gives trailing positionals to --train-batch's list
        print(f"h2r train-models: {', '.join(swallowed)} is a model, not a batch; name the models "
              "before --train-batch, e.g. h2r train-models tsm_model --train-batch std400",
              file=sys.stderr)
        return 2
    unknown = [a for a in args.assets if a not in MODEL_ASSETS]
    if unknown:
        print(f"h2r train-models: unknown model {', '.join(unknown)}; expected "
              f"{', '.join(MODEL_ASSETS)}", file=sys.stderr)
        return 2
    paths = _paths(args)
    os.environ["H2R_DATA_ROOT"] = str(paths.root)
    os.environ["H2R_PROFILE"] = args.profile
    instance = demo._instance()
    with CodeLocationRuns(instance) as location:  # runs the UI lists and can re-execute
        for b in args.train_batch:
            if not instance.has_dynamic_partition(video_batches.name, b):
                instance.add_dynamic_partitions(video_batches.name, [b])
            if not location.run("video_prep_job", partition=b).success:
                print(f"video_prep_job failed for batch {b}", file=sys.stderr)
                return 1
        cfg = {"config": {"train_batches": list(args.train_batch), "reuse_committed": False}}
        selection = args.assets or ["tsm_model", "object_namer_model", "video2command_model"]
        res = location.run("models_job", run_config={"ops": {a: cfg for a in selection}},
                           asset_selection=[dg.AssetKey(a) for a in selection])
    if not res.success:
        print("models_job failed", file=sys.stderr)
        return 1
    made_by = "h2r train-models {}--profile {} --train-batch {}".format(
        "".join(f"{a} " for a in args.assets), args.profile, " ".join(args.train_batch))
    return cmd_export_models(argparse.Namespace(data_root=args.data_root, assets=selection,
                                                made_by=made_by))


#: the models video_batch_job reads; `h2r batch run` materialises them first when missing
BATCH_MODELS = ("tsm_model", "object_namer_model")


def _batch_instance(args: argparse.Namespace, paths: DataPaths, need_home: bool):
    """The Dagster instance batches are registered in (``$DAGSTER_HOME``), or None with the
    reason printed when ``need_home`` and there is none."""
    from h2r_pipeline import demo

    if need_home and not os.environ.get("DAGSTER_HOME"):
        print("h2r batch add: DAGSTER_HOME is not set; set it to the folder of the Dagster "
              "instance the UI uses (a partition added elsewhere would be lost)", file=sys.stderr)
        return None
    os.environ["H2R_DATA_ROOT"] = str(paths.root)
    return demo._instance()


def _check_batch(paths: DataPaths, name: str) -> str | None:
    """Why ``name`` cannot be a batch, or None."""
    from h2r_pipeline.storage.names import RULES, is_batch_name

    if not is_batch_name(name):
        return f"{name!r} is not a batch name: a batch name must be {RULES['batch name']}"
    if not paths.batch_dir(name).is_dir():
        return (f"{paths.batch_dir(name)} does not exist: copy the batch's videos into that "
                "folder first")
    from h2r_pipeline.ingest import batch_folder_problem

    return batch_folder_problem(paths.batch_dir(name), paths.root)


def cmd_batch(args: argparse.Namespace) -> int:
    """Register a batch folder as a partition, and run the per-batch assets for it."""
    from h2r_pipeline.defs.common import video_batches

    paths = _paths(args)
    why = _check_batch(paths, args.name)
    if why:
        print(f"h2r batch {args.action}: {why}", file=sys.stderr)
        return 2
    instance = _batch_instance(args, paths, need_home=args.action == "add")
    if instance is None:
        return 2
    known = instance.has_dynamic_partition(video_batches.name, args.name)
    if not known:
        instance.add_dynamic_partitions(video_batches.name, [args.name])
    if args.action == "add":
        print(f"batch {args.name}: {'already registered' if known else 'registered'} as a "
              f"partition of {video_batches.name}; run it with `h2r batch run {args.name}` or "
              "from the UI (video_batch_job)")
        return 0
    return _run_batch(paths, instance, args.name, args.detector)


def _run_batch(paths: DataPaths, instance, batch: str, detector: str = "") -> int:
    import dagster as dg

    from h2r_pipeline.definitions import defs
    from h2r_pipeline.storage.io_manager import partition_file

    missing = [m for m in BATCH_MODELS if not partition_file(paths.warehouse, m, None).is_file()]
    if missing:
        print(f"materialising {', '.join(missing)} first (committed models are reused when "
              "data/models/ has them)")
        res = defs.resolve_job_def("models_job").execute_in_process(
            instance=instance, asset_selection=[dg.AssetKey(m) for m in missing],
            raise_on_error=False)
        if not res.success:
            print(f"h2r batch run: models_job failed: {_failure_messages(res)}", file=sys.stderr)
            return 1
    run_config = ({"ops": {"hand_object_crops": {"config": {"backend": detector}},
                           "physical_interactions": {"config": {"detector": detector}}}}
                  if detector else {})
    res = defs.resolve_job_def("video_batch_job").execute_in_process(
        instance=instance, partition_key=batch, run_config=run_config, raise_on_error=False)
    if not res.success:
        print(f"h2r batch run: video_batch_job failed for batch {batch}: "
              f"{_failure_messages(res)}", file=sys.stderr)
        return 1
    import pandas as pd

    done = pd.read_parquet(partition_file(paths.warehouse, "command_execution", batch))
    print_frame(done[["video_id", "command", "outcome", "reason"]])
    counts = done["outcome"].value_counts().to_dict()
    print(f"batch {batch}: {len(done)} commands, success rate {done['success'].mean():.2f} "
          f"over all of them; outcomes {counts}")
    return 0


def _failure_messages(result) -> str:
    """The messages of a run's failed steps (the user's reason, not a traceback)."""
    msgs = [ev.step_failure_data.error.message.strip()
            for ev in result.all_events if ev.is_step_failure and ev.step_failure_data.error]
    return "; ".join(msgs) or "see the run's logs"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="h2r", description=__doc__)
    p.add_argument("--data-root", default="", help="data folder (default $H2R_DATA_ROOT or data/)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a batch of labelled synthetic demonstrations")
    s.add_argument("--batch", required=True, help="batch name: the folder data/raw/<batch>")
    s.add_argument("--videos", type=int, default=12)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--objects", choices=["standard", "novel"], default="standard")
    s.add_argument("--size", default="640x480", help="WIDTHxHEIGHT")
    s.add_argument("--fps", type=int, default=30)
    s.set_defaults(func=cmd_synth)

    q = sub.add_parser("query", help="read-only SQL against the warehouse's views and lineage "
                       "(each statement's result is printed)")
    q.add_argument("sql")
    q.add_argument("--format", choices=["table", "csv"], default="table",
                   help="csv cells starting with = + - @ get a leading ' (spreadsheet-safe)")
    q.add_argument("--timeout", type=float, default=DEFAULT_QUERY_TIMEOUT_S,
                   help="seconds before the query is interrupted (0: no limit; default "
                   f"{DEFAULT_QUERY_TIMEOUT_S:g})")
    q.set_defaults(func=cmd_query)

    d = sub.add_parser("demo", help="generate the sample batch if missing and run the chain")
    d.add_argument("--batch", default=SAMPLE_BATCH)
    d.add_argument("--profile", choices=["smoke", "quick", "paper"], default="quick")
    d.set_defaults(func=cmd_demo)
    e = sub.add_parser("export-models",
                       help="copy trained models into data/models/ (with a manifest) for reuse")
    e.add_argument("assets", nargs="*", help="tsm_model, object_namer_model, video2command_model")
    e.add_argument("--made-by", required=True,
                   help="the command that trained them, recorded in the manifest")
    e.set_defaults(func=cmd_export_models)
    t = sub.add_parser("train-models",
                       help="train the vision models on batches' train split and export them")
    t.add_argument("assets", nargs="*", help="default: all three models")
    t.add_argument("--train-batch", nargs="+", required=True)
    t.add_argument("--profile", choices=["smoke", "quick", "paper"], default="quick")
    t.set_defaults(func=cmd_train_models)
    b = sub.add_parser("batch", help="register a batch folder data/raw/NAME as a partition "
                       "(add) or run the per-batch assets on it, to commands and executions (run)")
    b.add_argument("action", choices=["add", "run"])
    b.add_argument("name", help="the batch: the folder data/raw/<name>")
    b.add_argument("--detector", default="", help="run: the hand-object detector (auto, "
                   "landmarks, classical, torchvision; default: hand_object_crops' default, auto)")
    b.set_defaults(func=cmd_batch)
    return p


def main(argv: list[str] | None = None) -> int:
    from h2r_pipeline.storage.names import UnsafeNameError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UnsafeNameError as exc:  # a batch name that would leave data/raw/: nothing written
        print(f"h2r {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
