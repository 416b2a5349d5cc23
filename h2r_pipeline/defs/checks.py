"""Asset checks on what matters: crops inside their frames, commands that parse, models and
policies that load, evaluation tables within range, complete, and not regressing."""

import json
import warnings
from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline import quality
from h2r_pipeline.defs import actions, drl_comparison, objects, reports, robot
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, robot_actions, video_batches
from h2r_pipeline.storage.atomic import atomic_write_text, sha256_file
from h2r_pipeline.vocabulary import PRIMITIVES

#: largest drop against the last run that is not flagged: 5 points of top-1 accuracy (0-100),
#: 0.05 BLEU-4, 0.10 success rate at 2 cm
REGRESSION_TOLERANCE = {"action_accuracy": 5.0, "command_bleu": 0.05, "policy_evaluation": 0.10}
WARN = dg.AssetCheckSeverity.WARN
#: a check that runs whenever its asset is materialised, by hand or by the automation sensor
#: (which otherwise requests only the asset and its blocking checks, leaving these "Not
#: Evaluated")
WITH_ASSET = dg.AutomationCondition.eager()
# checks of partitioned assets run per partition; Dagster 1.13 marks that "preview"
warnings.filterwarnings("ignore", category=dg.PreviewWarning,
                        message="Specifying a partitions_def on an AssetCheckSpec")


@dg.asset_check(asset=objects.hand_object_crops, partitions_def=video_batches,
                additional_ins={"keyframes": dg.AssetIn("keyframes")},
                description="Every hand and object box lies inside its keyframe and is not empty.")
def boxes_inside_frame(hand_object_crops: pd.DataFrame, keyframes: pd.DataFrame
                       ) -> dg.AssetCheckResult:
    import cv2

    sizes = {}
    for vid, g in keyframes.groupby("video_id"):
        img = cv2.imread(str(g["path"].iloc[0]))
        if img is not None:
            sizes[str(vid)] = (img.shape[1], img.shape[0])
    bad = quality.boxes_outside_frame(hand_object_crops, sizes)
    return dg.AssetCheckResult(passed=not bad, metadata={
        "boxes": len(hand_object_crops), "outside": len(bad),
        "examples": dg.MetadataValue.json(bad[:20])})


@dg.asset_check(asset=objects.commands, partitions_def=video_batches,
                additional_ins={"raw_videos": dg.AssetIn("raw_videos")},
                description="Every accepted video has a non-empty command that is `none` or "
                "parses in the vocabulary.")
def commands_parse(commands: pd.DataFrame, raw_videos: pd.DataFrame) -> dg.AssetCheckResult:
    problems = quality.command_problems(commands, raw_videos["video_id"])
    return dg.AssetCheckResult(passed=not problems, metadata={
        "commands": len(commands), "accepted_videos": len(raw_videos),
        "none": int((commands["command"] == "none").sum()) if len(commands) else 0,
        "problems": dg.MetadataValue.json(problems)})


def _card_check(card: pd.DataFrame, required: list[str]) -> dg.AssetCheckResult:
    """The model card's checkpoint exists and has the recorded sha256; no field is empty."""
    problems = []
    if len(card) != 1:
        problems.append(f"{len(card)} rows, expected one")
    for row in card.to_dict("records"):
        empty = [c for c in required if pd.isna(row.get(c))]
        if empty:
            problems.append(f"empty fields: {', '.join(empty)}")
        ckpt = Path(str(row.get("checkpoint")))
        if not ckpt.is_file():
            problems.append(f"{ckpt}: checkpoint missing")
        elif sha256_file(ckpt) != row.get("checkpoint_sha256"):
            problems.append(f"{ckpt}: sha256 differs from the card's")
    return dg.AssetCheckResult(passed=not problems,
                               metadata={"problems": dg.MetadataValue.json(problems)})


MODEL_FIELDS = ["model", "source", "checkpoint", "checkpoint_sha256", "profile"]


def _model_check(asset) -> dg.AssetChecksDefinition:
    name = asset.key.to_python_identifier()

    @dg.asset_check(asset=asset, name="checkpoint_matches_card",
                    description="The checkpoint file exists, its sha256 is the card's, and the "
                    "card's fields are filled.")
    def check(card: pd.DataFrame) -> dg.AssetCheckResult:
        return _card_check(card, MODEL_FIELDS)

    check.__name__ = f"{name}_checkpoint_matches_card"
    return check


def _policy_check(asset, partitions_def) -> dg.AssetChecksDefinition:
    @dg.asset_check(asset=asset, name="policy_loads", partitions_def=partitions_def,
                    description="The policy loads (weights match policy.json's sha256), has the "
                    "card's sha256, and the card's fields are filled.")
    def check(card: pd.DataFrame) -> dg.AssetCheckResult:
        from h2r_pipeline.robot_imitation.policy import load_policy  # torch: lazy

        problems = []
        for row in card.to_dict("records"):
            empty = [c for c in robot.POLICY_COLUMNS
                     if c != "curve_path" and pd.isna(row.get(c))]
            if empty:
                problems.append(f"empty fields: {', '.join(empty)}")
            try:
                if load_policy(row["policy_path"]).sha256 != row["policy_sha256"]:
                    problems.append(f"{row['policy_path']}: sha256 differs from the card's")
            except Exception as e:  # noqa: BLE001 - any load failure is the finding
                problems.append(f"{row.get('policy_path')}: does not load: {e}")
        return dg.AssetCheckResult(passed=not problems and len(card) > 0,
                                   metadata={"problems": dg.MetadataValue.json(problems)})

    return check


def _compare_with_last_run(paths: H2RPaths, asset: str, metrics: dict[str, float]
                           ) -> dg.AssetCheckResult:
    """``no_regression``: flag metrics that dropped more than the asset's tolerance since the
    last check run, then remember these as the last run's."""
    memo = paths.data.artifact_dir("checks") / f"{asset}_last_metrics.json"
    previous = json.loads(memo.read_text()) if memo.is_file() else {}
    tolerance = REGRESSION_TOLERANCE[asset]
    dropped = quality.regressions(metrics, previous, tolerance)
    memo.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(memo, json.dumps(metrics))
    return dg.AssetCheckResult(
        check_name="no_regression", asset_key=asset, passed=not dropped, severity=WARN,
        description=None if previous else "first run: nothing to compare with",
        metadata={"tolerance": tolerance, "compared_metrics": len(previous),
                  "regressions": dg.MetadataValue.json(dropped)})


def _in_range(asset: str, df: pd.DataFrame, columns: list[str], high: float, count: str,
              extra_ok: bool = True, **metadata) -> dg.AssetCheckResult:
    """``rates_in_range``: rows exist, ``columns`` lie in [0, high], every row's ``count`` > 0."""
    bad = quality.values_outside(df, columns, 0.0, high)
    empty = int((df[count] <= 0).sum()) if len(df) else 0
    return dg.AssetCheckResult(
        check_name="rates_in_range", asset_key=asset,
        passed=bool(len(df)) and not bad and not empty and extra_ok,
        metadata={"rows": len(df), "outside": bad, f"rows_without_{count}": empty, **metadata})


@dg.multi_asset_check(
    specs=[
        dg.AssetCheckSpec("rates_in_range", asset="action_accuracy", automation_condition=WITH_ASSET,
                          description="Top-1 and top-5 are within [0, 100] and every row has "
                          "clips."),
        dg.AssetCheckSpec("no_regression", asset="action_accuracy", automation_condition=WITH_ASSET,
                          description=f"Top-1 fell by at most "
                          f"{REGRESSION_TOLERANCE['action_accuracy']} points since the last run."),
    ],
    ins={"action_accuracy": dg.AssetIn("action_accuracy")},
)
def action_accuracy_checks(paths: H2RPaths, action_accuracy: pd.DataFrame):
    df = action_accuracy
    yield _in_range("action_accuracy", df, ["top1", "top5"], 100.0, "clips")
    yield _compare_with_last_run(paths, "action_accuracy",
                                 {f"{r.test_set} top1": float(r.top1) for r in df.itertuples()})


@dg.multi_asset_check(
    specs=[
        dg.AssetCheckSpec("rates_in_range", asset="command_bleu", automation_condition=WITH_ASSET,
                          description="BLEU-1..4 are within [0, 1] and every row has videos."),
        dg.AssetCheckSpec("no_regression", asset="command_bleu", automation_condition=WITH_ASSET,
                          description=f"BLEU-4 fell by at most "
                          f"{REGRESSION_TOLERANCE['command_bleu']} since the last run."),
    ],
    ins={"command_bleu": dg.AssetIn("command_bleu")},
)
def command_bleu_checks(paths: H2RPaths, command_bleu: pd.DataFrame):
    df = command_bleu
    yield _in_range("command_bleu", df, ["bleu1", "bleu2", "bleu3", "bleu4"], 1.0, "videos")
    yield _compare_with_last_run(paths, "command_bleu", {
        f"{r.method} {r.split} {r.style} bleu4": float(r.bleu4) for r in df.itertuples()})


#: the baselines Table 7 compares, by the name their policies give themselves, per primitive;
#: beside them each primitive needs the policy of the TD3 slot, whatever it is called (a
#: cloned policy says so in its name: ``bc+dagger``, ``td3 (from bc+dagger)``)
EXPECTED_POLICIES = [(alg, a) for alg in robot.BASELINES for a in PRIMITIVES]


def _slot_column(df: pd.DataFrame) -> str:
    """The column naming a policy's slot: ``learner`` (td3, sac, ...) where Table 7 has it;
    ``algorithm`` names what ran (``bc+dagger``, ``td3 (from bc)``)."""
    return "learner" if "learner" in df else "algorithm"


def _missing_policies(df: pd.DataFrame) -> list[str]:
    """``learner/action`` of each baseline not evaluated, and ``td3 slot/action`` where no
    policy but the baselines was evaluated for the action."""
    key = _slot_column(df)
    missing = quality.missing_combinations(df, EXPECTED_POLICIES, columns=(key, "action"))
    for a in PRIMITIVES:
        names = set(df.loc[df["action"] == a, key]) if len(df) else set()
        if not names - set(robot.BASELINES):
            missing.append(f"td3 slot/{a}")
    return missing


@dg.multi_asset_check(
    specs=[
        dg.AssetCheckSpec("rates_in_range", asset="policy_evaluation",
                          description="Success rates and their Wilson bounds are within "
                          "[0, 1]; every row has the same, positive episode count."),
        dg.AssetCheckSpec("every_policy_evaluated", asset="policy_evaluation",
                          description="TD3 and each baseline (SAC, DDPG, PPO, Asym-PPO) are "
                          "evaluated for every primitive (warns when some were never trained)."),
        dg.AssetCheckSpec("no_regression", asset="policy_evaluation",
                          description=f"Success at 2 cm fell by at most "
                          f"{REGRESSION_TOLERANCE['policy_evaluation']} since the last run."),
    ],
    ins={"policy_evaluation": dg.AssetIn("policy_evaluation")},
)
def policy_evaluation_checks(paths: H2RPaths, policy_evaluation: pd.DataFrame):
    df = policy_evaluation
    episodes = sorted({int(e) for e in df["episodes"]}) if len(df) else []
    yield _in_range("policy_evaluation", df, ["success_rate", "wilson_low", "wilson_high"], 1.0,
                    "episodes", extra_ok=len(episodes) == 1,
                    episode_counts=dg.MetadataValue.json(episodes))
    key = _slot_column(df)
    missing = _missing_policies(df)
    expected = len(EXPECTED_POLICIES) + len(PRIMITIVES)
    yield dg.AssetCheckResult(
        check_name="every_policy_evaluated", asset_key="policy_evaluation", passed=not missing,
        severity=WARN, metadata={"expected": expected,
                                 "evaluated": expected - len(missing),
                                 "missing": dg.MetadataValue.json(missing)})
    at2 = df[df["threshold_cm"] == 2.0] if len(df) else df
    yield _compare_with_last_run(paths, "policy_evaluation", {
        f"{getattr(r, key)} {r.action}": float(r.success_rate) for r in at2.itertuples()})


@dg.asset_check(asset=robot.command_execution, partitions_def=video_batches,
                additional_ins={"commands": dg.AssetIn("commands")},
                description="Every command of the batch has an execution row (run, or a reason "
                "it was not), and success is only claimed for commands that ran.")
def every_command_accounted(command_execution: pd.DataFrame, commands: pd.DataFrame
                            ) -> dg.AssetCheckResult:
    missing = sorted(set(commands["video_id"]) - set(command_execution["video_id"]))
    ran = command_execution["used"].notna() if len(command_execution) else pd.Series(dtype=bool)
    claimed = int((command_execution["success"].astype(bool) & ~ran).sum()) \
        if len(command_execution) else 0
    return dg.AssetCheckResult(passed=not missing and not claimed, metadata={
        "commands": len(commands), "executed": int(ran.sum()),
        "not_executed": int((~ran).sum()),
        "succeeded": int(command_execution["success"].astype(bool).sum())
        if len(command_execution) else 0,
        "missing": dg.MetadataValue.json(missing), "success_without_run": claimed})


THRESHOLDS_CM = {1.0, 2.0, 3.0, 4.0}
RATE_COLUMNS = ["success_rate", "wilson_low", "wilson_high"]


def _cells_missing_thresholds(df: pd.DataFrame, keys: list[str]) -> list[str]:
    """``a/b/c`` of each group of ``keys`` that lacks a threshold of 1-4 cm."""
    if df.empty:
        return []
    return [" / ".join(map(str, k)) for k, g in df.groupby(keys)
            if set(g["threshold_cm"].astype(float)) != THRESHOLDS_CM]


@dg.asset_check(asset=drl_comparison.drl_comparison, partitions_def=drl_comparison.drl_partitions,
                description="The partition holds every cell its profile runs (each prior of "
                "the algorithm and seed), each at all four thresholds, with rates in [0, 1].")
def drl_cells_present(profile: H2RProfile, drl_comparison: pd.DataFrame) -> dg.AssetCheckResult:
    from h2r_pipeline.robot_imitation import drl_comparison as dc

    df = drl_comparison
    priors = sorted(set(df["prior"])) if len(df) else []
    missing = _cells_missing_thresholds(df, ["prior", "seed"])
    bad = quality.values_outside(df, RATE_COLUMNS, 0.0, 1.0) if len(df) else 0
    expected_rows = 0
    for action in (sorted(set(df["action"])) if len(df) else []):
        # rows are named by what ran ("sac (from bc)"); partitions by the algorithm slot
        runs = {f"{dc.algorithm_slot(a)}-s{s}"
                for a, s in zip(df["algorithm"], df["seed"], strict=True)}
        for run in sorted(runs):
            expected_rows += 4 * len(dc.partition_cells(action, run, profile.value))
    return dg.AssetCheckResult(passed=not missing and not bad and len(df) >= expected_rows,
                               metadata={"rows": len(df), "expected_rows": expected_rows,
                                         "priors": dg.MetadataValue.json(priors),
                                         "cells_missing_thresholds": dg.MetadataValue.json(
                                             missing), "outside": bad})


@dg.multi_asset_check(
    specs=[dg.AssetCheckSpec("every_cell_in_range", asset="drl_comparison_table",
                             description="Every (action, algorithm, prior) of the table has "
                             "all four thresholds, positive seeds and episodes, and success "
                             "rates and Wilson bounds within [0, 1]."),
           dg.AssetCheckSpec("every_run_has_a_curve", asset="drl_learning_curves",
                             description="Every (action, algorithm, prior) of the comparison "
                             "table has training episodes in the learning curves.")],
    ins={"drl_comparison_table": dg.AssetIn("drl_comparison_table"),
         "drl_learning_curves": dg.AssetIn("drl_learning_curves")},
)
def drl_report_checks(drl_comparison_table: pd.DataFrame, drl_learning_curves: pd.DataFrame):
    table, curves = drl_comparison_table, drl_learning_curves
    keys = ["action", "algorithm", "prior"]
    missing = _cells_missing_thresholds(table, keys)
    bad = quality.values_outside(table, RATE_COLUMNS, 0.0, 1.0) if len(table) else 0
    empty = int(((table["seeds"] <= 0) | (table["episodes"] <= 0)).sum()) if len(table) else 0
    yield dg.AssetCheckResult(
        check_name="every_cell_in_range", asset_key="drl_comparison_table",
        passed=bool(len(table)) and not missing and not bad and not empty,
        metadata={"rows": len(table), "cells_missing_thresholds": dg.MetadataValue.json(missing),
                  "outside": bad, "rows_without_runs": empty})
    have = set(map(tuple, curves[keys].drop_duplicates().to_numpy())) if len(curves) else set()
    want = set(map(tuple, table[keys].drop_duplicates().to_numpy())) if len(table) else set()
    no_curve = sorted(" / ".join(map(str, k)) for k in want - have)
    yield dg.AssetCheckResult(
        check_name="every_run_has_a_curve", asset_key="drl_learning_curves",
        passed=bool(want) and not no_curve,
        metadata={"runs": len(want), "episodes": len(curves),
                  "without_curve": dg.MetadataValue.json(no_curve)})


@dg.asset_check(asset=objects.object_names, partitions_def=video_batches,
                additional_ins={"selected_objects": dg.AssetIn("selected_objects")},
                description="Every selected object has one name, a phrase of 1-3 plain words "
                "that a command can carry.")
def every_object_named(object_names: pd.DataFrame, selected_objects: pd.DataFrame
                       ) -> dg.AssetCheckResult:
    from h2r_pipeline.vocabulary import phrase_problem

    want = set(zip(selected_objects["video_id"], selected_objects["role"], strict=True)) \
        if len(selected_objects) else set()
    have = set(zip(object_names["video_id"], object_names["role"], strict=True)) \
        if len(object_names) else set()
    unnamed = sorted(f"{v} {r}" for v, r in want - have)
    bad = [f"{r.video_id} {r.role}: {why}" for r in object_names.itertuples()
           if (why := phrase_problem(str(r.phrase)))] if len(object_names) else []
    return dg.AssetCheckResult(passed=not unnamed and not bad, metadata={
        "selected": len(want), "named": len(have & want),
        "unnamed": dg.MetadataValue.json(unnamed), "bad_phrases": dg.MetadataValue.json(bad)})


@dg.asset_check(asset=reports.video_pages, partitions_def=video_batches,
                additional_ins={"commands": dg.AssetIn("commands")},
                description="Every video with a command has a page, and every picture a page "
                "names exists.")
def every_video_has_a_page(video_pages: pd.DataFrame, commands: pd.DataFrame
                           ) -> dg.AssetCheckResult:
    missing = sorted(set(commands["video_id"]) - set(video_pages["video_id"])) \
        if len(commands) else []
    lost = [str(p) for c in ("contact_sheet", "crops", "rollout") if c in video_pages
            for p in video_pages[c].dropna() if not Path(str(p)).is_file()]
    return dg.AssetCheckResult(passed=not missing and not lost, metadata={
        "videos": len(commands), "pages": len(video_pages),
        "without_page": dg.MetadataValue.json(missing),
        "missing_pictures": dg.MetadataValue.json(lost)})


all_checks = [
    boxes_inside_frame, commands_parse, every_command_accounted,
    *(_model_check(a) for a in (actions.tsm_model, objects.object_namer_model,
                                objects.video2command_model, objects.hoi_detector_model)),
    _policy_check(robot.td3_policies, robot_actions),
    _policy_check(robot.baseline_policies, robot.baseline_partitions),
    action_accuracy_checks, command_bleu_checks, policy_evaluation_checks,
    drl_cells_present, drl_report_checks, every_object_named, every_video_has_a_page,
]
