"""Robot-imitation assets through real materialisations (smoke profile) and the schedules."""

import dagster as dg
import pandas as pd
import pytest

from h2r_pipeline.defs import robot
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager, partition_file, write_table


@dg.asset(partitions_def=video_batches, name="commands")
def fake_commands(context) -> pd.DataFrame:
    """Stands in for the fused commands of a batch."""
    return pd.DataFrame({"video_id": ["v0", "v1", "v2", "v3", "v4"],
                         "command": ["reach red block", "push red block left", "none",
                                     "reach frog", "pick marker up"]})


@dg.asset(partitions_def=video_batches, name="annotations")
def fake_annotations(context) -> pd.DataFrame:
    """Stands in for the batch's ground truth: two of the five videos are labelled."""
    return pd.DataFrame({"video_id": ["v0", "v4"], "command": ["reach red block", "reach pen"]})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("robot") / "data"
    resources = {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root)),
                 "profile": H2RProfile(name="smoke")}
    instance = dg.DagsterInstance.ephemeral()
    res = dg.materialize([robot.td3_policies], partition_key="reach", instance=instance,
                         resources=resources,
                         run_config={"ops": {"td3_policies": {"config": {
                             "reuse_committed": False, "total_steps": 300}}}})
    assert res.success
    return root, resources, instance


def test_td3_policy_card_points_at_a_loadable_policy(trained):
    from h2r_pipeline.robot_imitation.policy import load_policy

    root, _, _ = trained
    card = pd.read_parquet(partition_file(root / "warehouse", "td3_policies", "reach"))
    assert card.iloc[0]["source"] == "trained" and card.iloc[0]["steps"] >= 300
    policy = load_policy(card.iloc[0]["policy_path"])
    assert policy.act(__import__("numpy").zeros(37, dtype="float32")).shape == (7,)


def test_the_lineage_row_of_a_policy_records_its_run_config(trained):
    import json

    root, _, _ = trained
    rows = Catalog(root / "h2r.duckdb", root / "warehouse").query(
        "SELECT config FROM lineage WHERE asset = 'td3_policies' AND kind = 'table'")
    config = rows["config"].iloc[-1]
    config = json.loads(config) if isinstance(config, str) else config
    assert config["total_steps"] == 300 and config["reuse_committed"] is False


def test_policy_evaluation_has_four_thresholds_per_policy(trained):
    root, resources, instance = trained
    res = dg.materialize([robot.td3_policies, robot.baseline_policies, robot.policy_evaluation],
                         selection=[robot.policy_evaluation], instance=instance,
                         resources=resources,
                         run_config={"ops": {"policy_evaluation": {"config": {
                             "episodes": 2, "n_objects": 4}}}})
    assert res.success
    table = Catalog(root / "h2r.duckdb", root / "warehouse").query("SELECT * FROM policy_evaluation")
    assert table["threshold_cm"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert table["episodes"].tolist() == [2] * 4
    assert (table["wilson_low"] <= table["success_rate"]).all()


def test_command_execution_runs_robot_commands_and_skips_others(trained):
    root, resources, instance = trained
    instance.add_dynamic_partitions(video_batches.name, ["b"])
    write_table(fake_commands(None), partition_file(root / "warehouse", "commands", "b"), "b")
    write_table(fake_annotations(None), partition_file(root / "warehouse", "annotations", "b"), "b")
    res = dg.materialize([fake_commands, fake_annotations, robot.td3_policies,
                          robot.command_execution],
                         selection=[robot.command_execution], partition_key="b",
                         instance=instance, resources=resources,
                         run_config={"ops": {"command_execution": {"config": {
                             "n_objects": 4, "videos": 1}}}})
    assert res.success
    df = pd.read_parquet(partition_file(root / "warehouse", "command_execution", "b"))
    by_id = df.set_index("video_id")
    assert by_id.loc["v0", "primitive"] == "reach" and by_id.loc["v0", "used"] == "policy"
    assert by_id.loc["v1", "reason"] == "not a robot primitive" and not by_id.loc["v1", "success"]
    assert by_id["outcome"].tolist()[1:] == ["not_a_robot_primitive", "no_command",
                                             "cannot_ground", by_id.loc["v4", "outcome"]]
    assert by_id.loc["v3", "reason"].startswith("cannot ground 'frog'")
    # an open-vocabulary object runs as its nearest shape class
    assert by_id.loc["v4", "grounded_command"] == "pick red spoon up"
    assert by_id.loc["v4", "outcome"] in ("executed_success", "executed_failure")
    assert by_id.loc["v0", "outcome"] in ("executed_success", "executed_failure")
    # ground truth only scores; unlabelled videos have none
    assert by_id["matches_ground_truth"].tolist() == [True, None, None, None, False]
    meta = instance.get_latest_materialization_event(
        dg.AssetKey("command_execution")).asset_materialization.metadata
    outcomes = meta["outcomes"].value
    assert sum(outcomes.values()) == meta["commands"].value == 5
    # every command counts: the success rate is successes over all five
    assert meta["success_rate"].value == pytest.approx(
        (by_id["outcome"] == "executed_success").sum() / 5)


def test_nightly_schedules_request_reevaluation_and_every_batch():
    from h2r_pipeline.definitions import defs

    with dg.instance_for_test() as instance:
        instance.add_dynamic_partitions(video_batches.name, ["b1", "b2"])
        ctx = dg.build_schedule_context(
            instance=instance, repository_def=defs.get_repository_def(),
            scheduled_execution_time=pd.Timestamp("2026-12-13 02:00"))
        rescoring = defs.resolve_schedule_def("nightly_batch_rescoring")
        reqs = rescoring.evaluate_tick(ctx).run_requests
        assert [r.partition_key for r in reqs] == ["b1", "b2"]
        reeval = defs.resolve_schedule_def("nightly_reevaluation").evaluate_tick(ctx).run_requests
        assert len(reeval) == 1 and reeval[0].run_key == "reevaluation-2026-12-13"
