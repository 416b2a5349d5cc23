"""What the UI shows beside every node: a description, and a stage group instead of ``default``."""

from h2r_pipeline.definitions import defs
from h2r_pipeline.defs.conventions import STORY_GROUPS

STAGE_GROUPS = set(STORY_GROUPS)


def _check_specs():
    specs = {}
    for key in defs.resolve_all_asset_keys():
        for spec in defs.resolve_assets_def(key).check_specs:
            specs[spec.key] = spec
    for checks in defs.asset_checks or []:
        for spec in checks.check_specs:
            specs[spec.key] = spec
    return list(specs.values())


def test_every_asset_has_a_description_and_a_stage_group():
    specs = defs.resolve_all_asset_specs()
    assert specs
    undescribed = [s.key.to_user_string() for s in specs if not (s.description or "").strip()]
    assert not undescribed, f"assets without a description: {undescribed}"
    misgrouped = {s.key.to_user_string(): s.group_name for s in specs
                  if s.group_name not in STAGE_GROUPS}
    assert not misgrouped, f"assets outside the stage groups {sorted(STAGE_GROUPS)}: {misgrouped}"


def test_every_asset_check_has_a_description():
    specs = _check_specs()
    assert specs, "the pipeline defines asset checks; none were found"
    undescribed = [s.key.to_user_string() for s in specs if not (s.description or "").strip()]
    assert not undescribed, f"asset checks without a description: {undescribed}"


def test_the_groups_tell_the_chain_in_order_and_hold_every_asset():
    specs = {s.key.to_user_string(): s.group_name for s in defs.resolve_all_asset_specs()}
    assert {a for assets in STORY_GROUPS.values() for a in assets} == set(specs)
    chain = ["raw_videos", "downsampled_clips", "keyframes", "hand_object_crops",
             "selected_objects", "object_names", "action_labels", "commands",
             "command_execution", "command_bleu", "video_pages"]
    groups = [specs[a] for a in chain]
    assert groups == sorted(groups), groups  # the UI lists groups by name: the chain's order
    assert max(map(len, STORY_GROUPS)) <= 12  # a folded group box shows about 12 characters
