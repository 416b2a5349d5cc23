"""``h2r demo``: the whole chain on the embedded default data, through the real Dagster jobs.

Runs are recorded in the Dagster instance of ``$DAGSTER_HOME`` (``.dagster/`` under ``make``),
so everything the demo materialised shows up in ``make ui`` afterwards.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from dataclasses import dataclass
from pathlib import Path

import dagster as dg

from h2r_pipeline.settings import DataPaths
from h2r_pipeline.splits import video_batch
from h2r_pipeline.vocabulary import PRIMITIVES


@dataclass(frozen=True)
class DemoBatch:
    """One batch of the embedded default data: how to render it and what it is for."""

    suffix: str
    n_videos: int
    seed: int
    object_set: str
    size: tuple[int, int]
    test_fraction: float
    purpose: str


#: The embedded default data: small enough to render and process in minutes on 2 cores.
#: ``<batch>`` is held out (all test) on standard objects, ``<batch>_novel`` uses only the novel
#: object set (zero-shot naming), ``<batch>_train`` trains the object namer and the baseline.
#: Generator seeds come from ``splits.VIDEO_BATCHES``: the held-out batches share no seed
#: (so no scene) with any batch a committed model trained on (std400 used seed 7, which the
#: held-out batch used before).
DEMO_BATCHES = (
    DemoBatch("", 20, video_batch("sample").seed, "standard", (640, 480), 1.0,
              "evaluation, standard objects"),
    DemoBatch("_novel", 10, video_batch("sample_novel").seed, "novel", (640, 480), 1.0,
              "evaluation, novel objects"),
    DemoBatch("_train", 80, video_batch("sample_train").seed, "standard", (320, 240), 0.0,
              "training the namer and baseline"),
)


#: epochs of the demo's TSM when no checkpoint is committed for the profile (the quick profile's
#: own 10 epochs take about 22 minutes on 2 cores; `h2r train-models` trains the full profile)
DEMO_TSM_EPOCHS = 2


def _render_batch(folder: Path, config: object, label: str) -> None:
    """Child-process body of :func:`ensure_batch` (module level, so that spawn can import it)."""
    from h2r_pipeline.console import progress_bar
    from h2r_pipeline.synthetic import generate_batch

    generate_batch(folder, config, progress=progress_bar(label))


def ensure_batch(paths: DataPaths, name: str, spec: DemoBatch) -> None:
    """Render a batch of synthetic demonstrations unless it already exists.

    Rendering runs in a spawned child process: PyBullet's EGL renderer (used for 640x480) loads
    Mesa's llvmpipe into the process, and torch later segfaulted in a demo process that had
    rendered a batch before loading the TSM.
    """
    folder = paths.batch_dir(name)
    if (folder / "annotations.csv").is_file():
        import pandas as pd

        seeds = set(pd.read_csv(folder / "annotations.csv", usecols=["seed"])["seed"])
        if seeds != {spec.seed}:
            raise RuntimeError(
                f"batch {name}: {folder} was rendered with generator seed(s) {sorted(seeds)}, "
                f"the demo now uses {spec.seed} (an older seed re-rendered the scenes that "
                f"trained the committed models); remove the folder to render it afresh")
        print(f"batch {name}: {folder} (exists)")
        return
    from h2r_pipeline.synthetic import SynthConfig

    t0 = time.time()
    config = SynthConfig(n_videos=spec.n_videos, seed=spec.seed, object_set=spec.object_set,
                         size=spec.size, test_fraction=spec.test_fraction)
    child = multiprocessing.get_context("spawn").Process(
        target=_render_batch, args=(folder, config, f"rendering {name}"))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise RuntimeError(f"rendering batch {name} into {folder} failed (exit code "
                           f"{child.exitcode}); see the messages above")
    print(f"batch {name}: rendered {spec.n_videos} videos ({spec.purpose}) in "
          f"{time.time() - t0:.0f} s")


def all_models_committed(paths: DataPaths, profile: str) -> bool:
    """True when data/models/ holds every model the chain needs for this profile."""
    from h2r_pipeline.model_store import MODEL_ASSETS, committed_dir

    return all((committed_dir(paths, a, profile) / "model.pt").is_file() for a in MODEL_ASSETS)


def _instance() -> dg.DagsterInstance:
    try:
        return dg.DagsterInstance.get()
    except Exception:  # noqa: BLE001 - no DAGSTER_HOME: runs go to a temporary instance
        return dg.DagsterInstance.ephemeral()


def run_demo(
    paths: DataPaths, batch: str, profile: str, summary: list[tuple[str, str]]
) -> int:
    """Generate the sample batch if missing, run every job on it, print the DuckDB summary."""
    from h2r_pipeline.defs.common import video_batches
    from h2r_pipeline.run_launch import CodeLocationRuns

    t0 = time.time()
    # the profile resource reads it, in this process and in any run it launches
    os.environ["H2R_PROFILE"] = profile
    skip_train = all_models_committed(paths, profile)
    if skip_train:
        print(f"batch {batch}_train: not needed (every model is committed in {paths.models})")
    batches = [(batch + b.suffix, b) for b in DEMO_BATCHES
               if not (skip_train and b.suffix == "_train")]
    for name, spec in batches:
        ensure_batch(paths, name, spec)
    names = [name for name, _ in batches]
    instance = _instance()
    for name in names:
        if not instance.has_dynamic_partition(video_batches.name, name):
            instance.add_dynamic_partitions(video_batches.name, [name])

    # runs are created with the code location's origin, so `make ui` lists them under their
    # jobs and can re-execute them
    with CodeLocationRuns(instance) as location:
        for step in demo_steps(batch, profile, train=batch + "_train" in names):
            label = step["job"] + (f" [{step['partition']}]" if step.get("partition") else "")
            print(f"--> {label}")
            t = time.time()
            result = location.run(step["job"], partition=step.get("partition"),
                                  run_config=step.get("run_config"))
            status = "ok" if result.success else "FAILED"
            print(f"    {status} in {time.time() - t:.1f} s (run {result.run_id[:8]})")
            if not result.success:
                for message in result.errors:
                    print(f"    {message}")
                return 1

    print_summary(paths, summary)
    print(f"\ndemo finished in {time.time() - t0:.0f} s; explore it with `make ui` or "
          f"`.venv/bin/h2r query \"SELECT * FROM keyframes LIMIT 5\"`")
    return 0


def demo_steps(batch: str, profile: str, train: bool = True) -> list[dict]:
    """The jobs the demo runs, in order, with their partitions and config."""
    from h2r_pipeline.defs.robot import BASELINES
    from h2r_pipeline.robot_imitation.drl_comparison import partition_runs

    evaluated = [batch, batch + "_novel"]
    prep = [*evaluated, batch + "_train"] if train else evaluated
    train = batch + "_train"
    models_config = {
        "ops": {
            # without a committed TSM the demo trains a short one (DEMO_TSM_EPOCHS) so it stays
            # within minutes; its accuracy is then near chance (see action_accuracy)
            "tsm_model": {"config": {"train_batches": [train], "epochs": DEMO_TSM_EPOCHS}},
            "object_namer_model": {"config": {"train_batches": [train]}},
            "video2command_model": {"config": {"train_batches": [train]}},
        },
    }
    # the committed baselines and comparison runs are reused; a missing one fails the demo
    # rather than starting an RL run
    reuse_only = {"ops": {"drl_comparison": {"config": {"allow_training": False}}}}
    return [
        *({"job": "video_prep_job", "partition": b} for b in prep),
        {"job": "models_job", "run_config": models_config},
        *({"job": "td3_policies_job", "partition": a} for a in PRIMITIVES),
        *({"job": "baseline_policies_job", "partition": f"{a}|{alg}",
           "run_config": {"ops": {"baseline_policies": {"config": {"allow_training": False}}}}}
          for a in PRIMITIVES for alg in BASELINES),
        *({"job": "drl_comparison_job", "partition": f"{a}|{run}", "run_config": reuse_only}
          for a in PRIMITIVES for run in partition_runs()),
        {"job": "drl_comparison_report_job"},
        *({"job": "video_batch_job", "partition": b} for b in evaluated),
        {"job": "reevaluation_job"},
    ]


def print_summary(paths: DataPaths, summary: list[tuple[str, str]]) -> None:
    from h2r_pipeline.console import print_frame
    from h2r_pipeline.storage.catalog import Catalog

    cat = Catalog(paths.duckdb, paths.warehouse)
    for title, sql in summary:
        try:
            df = cat.query(sql)
        except Exception:  # noqa: BLE001 - a view of a stage not materialised yet
            continue
        print(f"\n== {title}")
        print_frame(df)
