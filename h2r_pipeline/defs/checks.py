"""Asset checks on what matters: crops inside their frames, commands that parse, models and
policies that load, evaluation tables within range, complete, and not regressing."""

import json
import warnings
from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline import quality
from h2r_pipeline.defs import actions, objects, robot
from h2r_pipeline.defs.common import H2RPaths, robot_actions, video_batches
from h2r_pipeline.storage.atomic import atomic_write_text, sha256_file
from h2r_pipeline.vocabulary import PRIMITIVES

#: largest drop against the last run that is not flagged: 5 points of top-1 accuracy (0-100),
#: 0.05 BLEU-4, 0.10 success rate at 2 cm
REGRESSION_TOLERANCE = {"action_accuracy": 5.0, "command_bleu": 0.05, "policy_evaluation": 0.10}
WARN = dg.AssetCheckSeverity.WARN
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
        dg.AssetCheckSpec("rates_in_range", asset="action_accuracy",
                          description="Top-1 and top-5 are within [0, 100] and every row has "
                          "clips."),
        dg.AssetCheckSpec("no_regression", asset="action_accuracy",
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
        dg.AssetCheckSpec("rates_in_range", asset="command_bleu",
                          description="BLEU-1..4 are within [0, 1] and every row has videos."),
        dg.AssetCheckSpec("no_regression", asset="command_bleu",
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


#: every policy Table 7 compares: TD3 and the four baselines, per primitive
EXPECTED_POLICIES = [(alg, a) for alg in ("td3", *robot.BASELINES) for a in PRIMITIVES]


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
    # ``algorithm`` names what ran (bc+dagger, td3 (from bc)); the slot is ``learner``
    key = "learner" if "learner" in df else "algorithm"
    missing = quality.missing_combinations(df, EXPECTED_POLICIES, columns=(key, "action"))
    yield dg.AssetCheckResult(
        check_name="every_policy_evaluated", asset_key="policy_evaluation", passed=not missing,
        severity=WARN, metadata={"expected": len(EXPECTED_POLICIES),
                                 "evaluated": len(EXPECTED_POLICIES) - len(missing),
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


all_checks = [
    boxes_inside_frame, commands_parse, every_command_accounted,
    *(_model_check(a) for a in (actions.tsm_model, objects.object_namer_model,
                                objects.video2command_model, objects.hoi_detector_model)),
    _policy_check(robot.td3_policies, robot_actions),
    _policy_check(robot.baseline_policies, robot.baseline_partitions),
    action_accuracy_checks, command_bleu_checks, policy_evaluation_checks,
]
