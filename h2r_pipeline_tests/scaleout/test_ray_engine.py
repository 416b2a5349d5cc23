"""The pipeline on a loopback Ray head: per-batch assets through dagster-ray's ray_executor,
RL training through Dagster Pipes as a Ray job with one actor per seed."""

import json

import pandas as pd
import pytest

from h2r_pipeline.scaleout import launch
from h2r_pipeline.scaleout.engines import data_root_run_config, merge_run_config
from h2r_pipeline.splits import RL_SEED_SELECTION

pytestmark = [pytest.mark.scaleout, pytest.mark.serial, pytest.mark.timeout(240)]

JOB = "video_prep_job"


def _ray_job(ray_ports) -> launch.JobTarget:
    return launch.JobTarget("h2r_pipeline.scaleout.ray_defs", "job",
                            {"name": JOB, "address": ray_ports.dashboard_url})


def test_one_partition_on_ray_writes_what_the_in_process_run_writes(
        tiny_batch, copy_batch, ray_ports, scaleout_instance, scaleout_helpers):
    local_root, batch = tiny_batch
    ray_root = copy_batch(batch)
    scaleout_helpers.in_process(local_root, batch)
    scaleout_helpers.add_partitions(scaleout_instance, batch)

    run = launch.execute_partition(_ray_job(ray_ports), scaleout_instance, batch,
                                   data_root_run_config(ray_root, profile="smoke"))

    assert run.success, run.error
    messages = scaleout_helpers.engine_messages(scaleout_instance, run.run_id)
    assert sum("in Ray job" in m for m in messages) == 3, messages
    scaleout_helpers.assert_same(scaleout_helpers.snapshot(local_root, batch),
                                 scaleout_helpers.snapshot(ray_root, batch))


def test_three_partition_runs_launched_at_once_on_ray_are_all_written(
        tiny_batch, copy_batch, ray_ports, scaleout_instance, scaleout_helpers):
    """Three runs of the same step key at once (what dagster-dask loses); ingest only, as every
    further step on Ray costs a process that imports the pipeline."""
    from h2r_pipeline.storage.catalog import Catalog

    names = ["ray_a", "ray_b", "ray_c"]
    root = copy_batch(names[0])
    for name in names[1:]:
        copy_batch(name, root)
    scaleout_helpers.add_partitions(scaleout_instance, *names)

    runs = launch.execute_partitions_at_once(_ray_job(ray_ports),
                                             scaleout_instance.root_directory, names,
                                             data_root_run_config(root, profile="smoke"),
                                             assets=["raw_videos", "rejected_videos"])

    assert [r.success for r in runs] == [True] * 3, [r.error for r in runs]
    assert len({r.run_id for r in runs}) == 3
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    videos = cat.query("SELECT partition, count(*) AS n FROM raw_videos GROUP BY 1 ORDER BY 1")
    assert videos["partition"].tolist() == names and videos["n"].tolist() == [3, 3, 3]
    lineage = cat.query("SELECT partition, count(DISTINCT asset) AS n FROM lineage "
                        "WHERE kind = 'table' GROUP BY 1 ORDER BY 1")
    assert lineage["n"].tolist() == [2, 2, 2]


#: a tiny TD3 (Table 4's algorithm, small nets and buffer) that trains in seconds
TINY_TD3 = {"net_arch": [32, 32], "learning_starts": 100, "buffer_size": 5_000, "batch_size": 32,
            "checkpoint_every": 0, "log_every": 100}
ENV = {"n_objects": 3, "max_steps": 40}


def test_policy_trained_through_pipes_on_ray_is_saved_and_evaluates_in_the_env(
        tmp_path, ray_ports, scaleout_instance):
    import dagster as dg

    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.scaleout.rl_job import evaluate

    root = tmp_path / "data"
    run_config = merge_run_config(
        {"resources": {"paths": {"config": {"root": str(root)}},
                       "io_manager": {"config": {"root": str(root)}},
                       "ray_cluster": {"config": {"address": ray_ports.dashboard_url,
                                                  "cpus_per_seed": 1.0, "timeout_s": 180.0,
                                                  "poll_interval_s": 0.5}}}},
        {"ops": {"ray_trained_policy": {"config": {
            "algorithm": "td3", "config_overrides_json": json.dumps(TINY_TD3),
            "total_steps": 300, "seeds": [0, 1], "eval_episodes": 2,
            "n_objects": ENV["n_objects"], "max_steps": ENV["max_steps"]}}}},
    )
    target = launch.JobTarget("h2r_pipeline.scaleout.ray_defs", "policy_job",
                              {"address": ray_ports.dashboard_url})

    run = launch.execute_partition(target, scaleout_instance, "reach", run_config)

    assert run.success, run.error
    table = pd.read_parquet(root / "warehouse" / "ray_trained_policy" / "reach.parquet")
    assert sorted(table["seed"]) == [0, 1] and table["best"].sum() == 1
    assert (table["steps"] >= 300).all() and (table["device"] == "cpu").all()
    # the materialisation carries what the Ray job reported through Pipes
    mat = scaleout_instance.get_latest_materialization_event(
        dg.AssetKey("ray_trained_policy")).asset_materialization
    best = table[table["best"]].iloc[0]
    assert mat.metadata["best_seed"].value == best["seed"]
    assert mat.metadata["seeds"].value == 2

    policy = load_policy(best["policy_path"])
    assert policy.action == "reach" and policy.algorithm == "td3"
    # the saved policy, rolled out here on the job's evaluation seeds, scores what it scored there
    again = evaluate(best["policy_path"], "reach", ENV, episodes=2,
                     seed=RL_SEED_SELECTION.start)
    assert again["mean_return"] == pytest.approx(best["mean_return"], abs=1e-6)
    assert again["policy_sha256"] == best["policy_sha256"]
