"""``h2r demo``: the whole chain on the embedded default data, through the real Dagster jobs.

Runs are recorded in the Dagster instance of ``$DAGSTER_HOME`` (``.dagster/`` under ``make``),
so everything the demo materialised shows up in ``make ui`` afterwards.
"""

from __future__ import annotations

import time

import dagster as dg

from h2r_pipeline.settings import DataPaths

#: The embedded sample batch: small enough to render and process in a few minutes on 2 cores.
SAMPLE_VIDEOS = 20
SAMPLE_SEED = 7


def ensure_sample_batch(paths: DataPaths, batch: str) -> None:
    """Render the sample batch of synthetic demonstrations unless it already exists."""
    folder = paths.batch_dir(batch)
    if (folder / "annotations.csv").is_file():
        print(f"sample batch: {folder} (exists)")
        return
    from h2r_pipeline.cli import _progress_bar
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    t0 = time.time()
    generate_batch(
        folder,
        SynthConfig(n_videos=SAMPLE_VIDEOS, seed=SAMPLE_SEED, object_set="standard"),
        progress=_progress_bar(f"rendering {batch}"),
    )
    print(f"sample batch: rendered {SAMPLE_VIDEOS} videos into {folder} in {time.time() - t0:.0f} s")


def _instance() -> dg.DagsterInstance:
    try:
        return dg.DagsterInstance.get()
    except Exception:  # noqa: BLE001 - no DAGSTER_HOME: runs go to a temporary instance
        return dg.DagsterInstance.ephemeral()


def run_demo(
    paths: DataPaths, batch: str, profile: str, summary: list[tuple[str, str]]
) -> int:
    """Generate the sample batch if missing, run every job on it, print the DuckDB summary."""
    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import video_batches

    t0 = time.time()
    ensure_sample_batch(paths, batch)
    instance = _instance()
    if not instance.has_dynamic_partition(video_batches.name, batch):
        instance.add_dynamic_partitions(video_batches.name, [batch])

    for step in demo_steps(batch, profile):
        job = defs.resolve_job_def(step["job"])
        label = step["job"] + (f" [{step['partition']}]" if step.get("partition") else "")
        print(f"--> {label}")
        t = time.time()
        result = job.execute_in_process(
            instance=instance, partition_key=step.get("partition"),
            run_config=step.get("run_config"), raise_on_error=False,
        )
        status = "ok" if result.success else "FAILED"
        print(f"    {status} in {time.time() - t:.1f} s (run {result.run_id[:8]})")
        if not result.success:
            for ev in result.all_events:
                if ev.is_failure:
                    print(f"    {ev.message}")
            return 1

    print_summary(paths, summary)
    print(f"\ndemo finished in {time.time() - t0:.0f} s; explore it with `make ui` or "
          f"`.venv/bin/h2r query \"SELECT * FROM keyframes LIMIT 5\"`")
    return 0


def demo_steps(batch: str, profile: str) -> list[dict]:
    """The jobs the demo runs, in order, with their partitions and config."""
    del profile
    return [{"job": "video_batch_job", "partition": batch}]


def print_summary(paths: DataPaths, summary: list[tuple[str, str]]) -> None:
    from h2r_pipeline.cli import _print_frame
    from h2r_pipeline.storage.catalog import Catalog

    cat = Catalog(paths.duckdb, paths.warehouse)
    for title, sql in summary:
        try:
            df = cat.query(sql)
        except Exception:  # noqa: BLE001 - a view of a stage not materialised yet
            continue
        print(f"\n== {title}")
        _print_frame(df)
