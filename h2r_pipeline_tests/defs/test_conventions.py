"""Kinds, owners and tags on every asset, and the evaluation tables following new batches."""

import dagster as dg

from h2r_pipeline.definitions import defs
from h2r_pipeline.defs.common import video_batches


def test_every_asset_has_storage_kinds_an_owner_and_a_cost_tag():
    graph = defs.resolve_asset_graph()
    for key in graph.get_all_asset_keys():
        node = graph.get(key)
        assert "parquet" in node.kinds and 1 <= len(node.kinds) <= 3, (key, node.kinds)
        assert node.owners and node.tags.get("cost") in ("light", "heavy"), key
    assert {"pytorch"} <= graph.get(dg.AssetKey("tsm_model")).kinds
    assert {"pytorch", "pybullet"} <= graph.get(dg.AssetKey("td3_policies")).kinds


def test_new_action_labels_request_action_accuracy_and_new_commands_command_bleu():
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["b1"])
    first = dg.evaluate_automation_conditions(defs=defs, instance=instance)
    assert first.total_requested == 0
    instance.report_runless_asset_event(dg.AssetMaterialization("action_labels", partition="b1"))
    second = dg.evaluate_automation_conditions(defs=defs, instance=instance,
                                               cursor=first.cursor)
    requested = {k.to_user_string() for k, n in _requested(second).items() if n}
    assert requested == {"action_accuracy"}
    instance.report_runless_asset_event(dg.AssetMaterialization("commands", partition="b1"))
    third = dg.evaluate_automation_conditions(defs=defs, instance=instance,
                                              cursor=second.cursor)
    assert {k.to_user_string() for k, n in _requested(third).items() if n} == {"command_bleu"}


def _requested(result) -> dict:
    return {r.key: result.get_num_requested(r.key) for r in result.results}
