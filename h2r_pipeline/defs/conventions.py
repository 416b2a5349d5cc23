"""Dagster conventions applied to every asset in one place: kinds (the icons on the graph),
owners, tags, and the automation conditions that make the evaluation tables follow new
batches."""

from collections.abc import Iterable

import dagster as dg

from h2r_pipeline.defs.common import GROUP_ACTION, GROUP_DRL, GROUP_EVAL, GROUP_ROBOT

#: the storage every table has: a Parquet file per partition, a DuckDB view over them
STORED = {"parquet", "duckdb"}
#: the kinds of what computes each asset (Dagster shows at most three in all: a policy's table
#: drops ``duckdb`` for ``pytorch`` and ``pybullet``)
COMPUTE_KIND = {
    "tsm_model": "pytorch", "object_namer_model": "pytorch", "video2command_model": "pytorch",
    "hoi_detector_model": "pytorch", "action_labels": "pytorch", "object_names": "pytorch",
    "command_bleu": "pytorch", "action_accuracy": "pytorch",
    "td3_policies": ("pytorch", "pybullet"), "baseline_policies": ("pytorch", "pybullet"),
    "policy_evaluation": "pybullet", "command_execution": "pybullet",
    "drl_comparison": ("pytorch", "pybullet"), "drl_comparison_table": "matplotlib",
    "drl_learning_curves": "matplotlib",
    "downsampled_clips": "opencv", "keyframes": "opencv", "hand_object_crops": "opencv",
    "selected_objects": "opencv", "video_pages": "opencv", "physical_interactions": "opencv",
}
OWNERS = {GROUP_ROBOT: "team:robot-imitation", GROUP_DRL: "team:robot-imitation"}
#: the groups the asset graph shows, numbered in the order of the chain (the UI sorts groups
#: by name): raw -> clips, keyframes -> crops, objects, names -> actions -> commands ->
#: execution -> evaluation -> pages; the models and policies they run on beside them. Short
#: names: the graph's folded group boxes cut long ones off.
STORY_GROUPS = {
    "1_ingest": ("raw_videos", "rejected_videos", "annotations"),
    "2_frames": ("downsampled_clips", "keyframes"),
    "3_objects": ("hand_object_crops", "selected_objects", "object_names"),
    "4_actions": ("action_labels", "physical_interactions"),
    "5_commands": ("commands",),
    "6_execution": ("command_execution",),
    "7_evaluation": ("detection_ap", "action_accuracy", "command_bleu", "policy_evaluation"),
    "8_pages": ("video_pages",),
    "models": ("tsm_model", "object_namer_model", "video2command_model", "hoi_detector_model"),
    "policies": ("td3_policies", "baseline_policies"),
    "drl_compare": ("drl_comparison", "drl_comparison_table", "drl_learning_curves"),
}
GROUP_OF = {asset: group for group, assets in STORY_GROUPS.items() for asset in assets}
DEFAULT_OWNER = "team:video-understanding"
#: assets that train for minutes to hours: kept to their own jobs (README "Jobs")
HEAVY = {"tsm_model", "object_namer_model", "video2command_model", "hoi_detector_model",
         "td3_policies", "baseline_policies", "policy_evaluation", "drl_comparison"}


def follows(*upstream: str) -> dg.AutomationCondition:
    """Requested once any partition of ``upstream`` was updated since it last ran, when none of
    its inputs is still being computed (a new batch's partitions may be missing elsewhere:
    unlike ``eager()`` this does not wait for every partition of every input)."""
    updated = dg.AutomationCondition.any_deps_match(
        dg.AutomationCondition.newly_updated() | dg.AutomationCondition.will_be_requested()
    ).allow(dg.AssetSelection.assets(*upstream))
    return (updated.since_last_handled()
            & ~dg.AutomationCondition.any_deps_in_progress()
            & ~dg.AutomationCondition.in_progress()).with_label(
        f"after an update of {', '.join(upstream)}")


#: the evaluation tables re-score themselves after a new batch's labels or commands
AUTOMATION = {"action_accuracy": follows("action_labels"), "command_bleu": follows("commands")}

#: evaluates those conditions; on by default (Dagster's own default automation sensor starts
#: stopped), evaluated by the daemon that `make ui` runs
evaluation_automation_sensor = dg.AutomationConditionSensorDefinition(
    "evaluation_automation_sensor", target=dg.AssetSelection.assets(*AUTOMATION),
    default_status=dg.DefaultSensorStatus.RUNNING, minimum_interval_seconds=30,
    description="Re-scores action_accuracy and command_bleu after new action labels or "
    "commands (their automation conditions).")


def _spec(spec: dg.AssetSpec) -> dg.AssetSpec:
    name = spec.key.to_user_string()
    stage = "robot_imitation" if spec.group_name in (GROUP_ROBOT, GROUP_DRL) else (
        "evaluation" if spec.group_name == GROUP_EVAL else
        "action_understanding" if spec.group_name == GROUP_ACTION else "video_understanding")
    compute = COMPUTE_KIND.get(name, ())
    compute = {compute} if isinstance(compute, str) else set(compute)
    kinds = compute | (STORED if len(compute) < 2 else {"parquet"})
    spec = spec.merge_attributes(
        kinds=kinds, owners=[OWNERS.get(spec.group_name, DEFAULT_OWNER)],
        tags={"stage": stage, "cost": "heavy" if name in HEAVY else "light"})
    if name in GROUP_OF:
        spec = spec.replace_attributes(group_name=GROUP_OF[name])
    if name in AUTOMATION:
        spec = spec.replace_attributes(automation_condition=AUTOMATION[name])
    return spec


def apply_conventions(assets: Iterable) -> list:
    """The assets with their kinds, owners, tags and automation conditions."""
    return list(dg.map_asset_specs(_spec, list(assets)))
