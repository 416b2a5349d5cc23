"""Robot imitation assets: TD3 policies per action, baselines, Table 7, command execution."""

from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline import ground_truth
from h2r_pipeline.defs.common import (
    GROUP_EVAL,
    GROUP_ROBOT,
    H2RPaths,
    H2RProfile,
    code_version,
    config_lineage,
    file_artifact_metadata,
    markdown_preview,
    picture_metadata,
    reuse_stored,
    robot_actions,
    video_batches,
)
from h2r_pipeline.defs.reports import rollout_metadata
from h2r_pipeline.model_store import committed_policy_dir
from h2r_pipeline.robot_imitation import policy_cards
from h2r_pipeline.robot_imitation.policy_cards import POLICY_COLUMNS  # noqa: F401  (the schema)
from h2r_pipeline.settings import N_OBJECTS, RL_PROFILES
from h2r_pipeline.splits import RL_EVALUATION, ROBOT_EXECUTION
from h2r_pipeline.storage.artifacts import cache_key

RL_VERSION = code_version(
    "h2r_pipeline.robot_imitation.training", "h2r_pipeline.robot_imitation.rl_configs",
    "h2r_pipeline.robot_imitation.paper_td3", "h2r_pipeline.robot_imitation.demonstrations",
    "h2r_pipeline.robot_imitation.env_factory", "h2r_pipeline.robot_imitation.checkpoints",
    "h2r_pipeline.robot_imitation.policy", "h2r_pipeline.robot_imitation.policy_cards",
    "h2r_pipeline.robot_imitation.env", "h2r_pipeline.robot_imitation.rewards",
)
EVAL_VERSION = code_version("h2r_pipeline.robot_imitation.evaluation",
                            "h2r_pipeline.robot_imitation.evaluation_plots")
# execution falls back to the planner and builds the env: both shape its results
EXEC_VERSION = code_version(
    "h2r_pipeline.robot_imitation.execution", "h2r_pipeline.robot_imitation.planner",
    "h2r_pipeline.robot_imitation.env", "h2r_pipeline.robot_imitation.rewards",
    "h2r_pipeline.ground_truth", "h2r_pipeline.visualization", "h2r_pipeline.defs.reports",
)
BASELINES = ("sac", "ddpg", "ppo", "asym_ppo")
baseline_partitions = dg.MultiPartitionsDefinition(
    {"action": robot_actions, "algorithm": dg.StaticPartitionsDefinition(list(BASELINES))}
)


class PolicyParams(dg.Config):
    """How a policy is obtained: reuse a committed one, or train it here (resumable)."""

    #: reuse ``data/policies/<action>`` (TD3) or ``data/policies/<algorithm>/<action>``
    reuse_committed: bool = True
    #: TD3 configuration: ``fast`` (ours, for the CPU bar), ``paper`` (Table 4), ``authors``
    configuration: str = "fast"
    #: training steps; 0 takes the run profile's
    total_steps: int = 0
    seed: int = 0


def _policy_card(context, paths: H2RPaths, profile: str, action: str, algorithm: str,
                 params: PolicyParams, asset: str) -> tuple[pd.DataFrame, dict]:
    """The policy card (``policy_cards.policy_card``) and its metadata with the curve picture."""
    def run_dir(config: dict, steps: int) -> Path:
        key = cache_key(config=config, steps=steps, seed=params.seed, code=RL_VERSION)
        return paths.data.artifact_dir(asset, f"{algorithm}-{action}") / f"run-{key}"

    card = policy_cards.policy_card(
        action, algorithm, profile=profile, configuration=params.configuration,
        total_steps=params.total_steps, seed=params.seed, reuse_committed=params.reuse_committed,
        policies_root=paths.data.policies, run_dir=run_dir, log=context.log.info)
    row = card.iloc[0]
    meta: dict = {"source": row["source"], "steps": int(row["steps"]),
                  "policy_path": dg.MetadataValue.path(row["policy_path"]),
                  **config_lineage(context)}
    if (png := policy_cards.curve_picture(card)) is not None:
        meta["training_curve"] = picture_metadata(context, png)
        meta.update(file_artifact_metadata([png]))
    return card, meta


@dg.asset(partitions_def=robot_actions, group_name=GROUP_ROBOT, code_version=RL_VERSION)
def td3_policies(
    context: dg.AssetExecutionContext, config: PolicyParams, paths: H2RPaths,
    profile: H2RProfile,
) -> dg.Output[pd.DataFrame]:
    """One row per action: the TD3 policy (Sec. 3.3) for reach, pick, move or put."""
    card, meta = _policy_card(context, paths, profile.value, context.partition_key, "td3",
                              config, "td3_policies")
    return dg.Output(card, metadata=meta)


class BaselineParams(PolicyParams):
    """A baseline trains only with ``allow_training`` (``baseline_policies_job`` sets it), so
    that "Materialize all" does not start 16 RL trainings unasked."""

    allow_training: bool = False


@dg.asset(partitions_def=baseline_partitions, group_name=GROUP_ROBOT, code_version=RL_VERSION)
def baseline_policies(
    context: dg.AssetExecutionContext, config: BaselineParams, paths: H2RPaths,
    profile: H2RProfile,
) -> dg.Output[pd.DataFrame]:
    """One row per (action, algorithm): the paper's RL baselines SAC, DDPG, PPO and Asym-PPO."""
    keys = context.partition_key.keys_by_dimension
    if not config.allow_training and not (config.reuse_committed and committed_policy_dir(
            keys["action"], keys["algorithm"], root=paths.data.policies) is not None):
        raise dg.Failure(f"baseline_policies [{context.partition_key}]: no committed policy, and "
                         "training one needs allow_training: true (baseline_policies_job sets it)")
    card, meta = _policy_card(context, paths, profile.value, keys["action"], keys["algorithm"],
                              config, "baseline_policies")
    return dg.Output(card, metadata=meta)


class EvaluationParams(dg.Config):
    """Seeded evaluation episodes per policy (0 takes the profile's) and objects per scene."""

    episodes: int = 0
    n_objects: int = N_OBJECTS
    #: first evaluation scene (``splits.RL_EVALUATION``: no policy trains on these)
    seed: int = RL_EVALUATION.start
    #: read an evaluation already made of the same weights, scenes and code (committed beside
    #: a policy or cached in the data root: ``evaluation.evaluation_key``) instead of rolling
    #: it out again; false rolls out every policy
    use_cache: bool = True


HELD_OUT_CHECK = "evaluated_on_held_out_seeds"


@dg.asset(
    group_name=GROUP_EVAL,
    code_version=EVAL_VERSION,
    ins={
        "td3_policies": dg.AssetIn(partition_mapping=dg.AllPartitionMapping()),
        "baseline_policies": dg.AssetIn(partition_mapping=dg.AllPartitionMapping()),
    },
    check_specs=[dg.AssetCheckSpec(
        HELD_OUT_CHECK, asset="policy_evaluation", blocking=True,
        description="No evaluated scene seed is one that trained the evaluated policy "
                    "(demonstrations, DAgger, training envs); overlapping policies are not "
                    "evaluated and are named here.")],
)
def policy_evaluation(
    context: dg.AssetExecutionContext, config: EvaluationParams, paths: H2RPaths,
    profile: H2RProfile, td3_policies: pd.DataFrame, baseline_policies: pd.DataFrame,
):
    """Each row is one (algorithm, action, threshold 1-4 cm): success held for 10 steps with
    its 95% Wilson interval, the single-step rate beside it, average discounted return and
    episode length, like Table 7 and Fig. 14; ``trained_with`` names the phases that ran."""
    from h2r_pipeline.robot_imitation import evaluation, evaluation_plots  # torch: lazy

    n = config.episodes or RL_PROFILES[profile.value].evaluation_episodes
    cards = pd.concat([td3_policies, baseline_policies], ignore_index=True)
    cache = paths.data.artifact_dir("evaluation_cache") if config.use_cache else None
    result = evaluation.evaluate_policy_cards(cards, n, config.seed, config.n_objects,
                                              log=context.log.info, error=context.log.error,
                                              cache_dir=cache)
    figures = evaluation_plots.evaluation_figures(result.table, result.returns,
                                                  paths.data.artifact_dir("policy_evaluation"))
    pictures = {name: picture_metadata(context, png) for name, png in figures.items()}
    yield dg.Output(result.table, metadata={
        **config_lineage(context), "table_7": markdown_preview(evaluation.table_7(result.table), 40),
        "episodes": n, "policies": len(cards),
        "cached": dg.MetadataValue.json(result.cached),
        "success_rule": f"within the threshold for {evaluation.SUCCESS_HOLD_STEPS} "
                              "consecutive steps with the sub-goals complete",
        **pictures, **(file_artifact_metadata(list(figures.values())) if figures else {}),
    })
    yield dg.AssetCheckResult(
        check_name=HELD_OUT_CHECK, passed=not result.refused,
        metadata={"evaluated_seeds": f"{config.seed}..{config.seed + n - 1}",
                  "overlaps": dg.MetadataValue.json(result.refused)})


class ExecutionParams(dg.Config):
    """Simulation of a batch's commands: objects per scene and rollout videos to keep."""

    n_objects: int = N_OBJECTS
    #: rollout videos (and filmstrips) to keep; -1 keeps one for every command
    videos: int = -1
    #: scene of the first command (``splits.ROBOT_EXECUTION``)
    seed: int = ROBOT_EXECUTION.start


@dg.asset(
    partitions_def=video_batches,
    group_name=GROUP_ROBOT,
    code_version=EXEC_VERSION,
    ins={"td3_policies": dg.AssetIn(partition_mapping=dg.AllPartitionMapping())},
)
def command_execution(
    context: dg.AssetExecutionContext, config: ExecutionParams, paths: H2RPaths,
    commands: pd.DataFrame, td3_policies: pd.DataFrame, annotations: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one fused command of the batch and its outcome in simulation: grounded onto
    the scene's catalogue and run by the primitive's TD3 policy (the scripted planner when none
    is available), or why it was not run. The success rate counts every command of the batch.
    The ground truth only scores: ``matches_ground_truth`` says whether the command executed is
    the labelled one (empty for unlabelled videos)."""
    # no policy materialised yet is an empty table: the planner runs every command
    policy_dirs = [("td3_policies", r.action, r.policy_path) for r in td3_policies.itertuples()] \
        if "policy_path" in td3_policies else []
    if (hit := reuse_stored(context, files=policy_dirs)) is not None:
        return hit
    from h2r_pipeline.robot_imitation import execution  # torch: lazy
    from h2r_pipeline.robot_imitation.policy import load_policy

    policies = {r.action: load_policy(r.policy_path) for r in td3_policies.itertuples()}
    truth = (annotations.set_index("video_id")["command"].to_dict()
             if "command" in annotations else {})
    out_dir = paths.data.artifact_dir("command_execution", context.partition_key)
    keep = len(commands) if config.videos < 0 else config.videos
    df, videos = execution.execute_batch(commands, policies.get, truth, out_dir,
                                         seed=config.seed, n_objects=config.n_objects,
                                         videos=keep, log=context.log.info)
    df = with_verdicts(df)
    summary = execution.execution_summary(df)
    return dg.Output(df, metadata={
        **ground_truth.headline(_verdicts(df), list(df["used"].notna())),
        # the labelled / matching counts are the headline's; keys kept short (see reports)
        **{k: v for k, v in summary.items() if k not in ("labelled_commands",
                                                          "matching_ground_truth")},
        "outcomes": dg.MetadataValue.json(summary["outcomes"]),
        "preview": markdown_preview(df[["video_id", "command", "ground_truth", "verdict",
                                        "primitive", "used", "success", "reason"]], 20),
        **file_artifact_metadata(videos), **rollout_metadata(context, df, out_dir),
    })


def _verdicts(df: pd.DataFrame) -> list[dict]:
    return [ground_truth.command_verdict(r.command, r.ground_truth) for r in df.itertuples()]


def with_verdicts(df: pd.DataFrame) -> pd.DataFrame:
    """The execution table with its outcome against the ground truth: the action and the object
    matched (empty where the video is unlabelled) and ``verdict``, the line the pages show."""
    verdicts = _verdicts(df)
    out = df.copy()
    out["action_matches_ground_truth"] = pd.array(
        [v["action_matched"] for v in verdicts], dtype="boolean")
    out["object_matches_ground_truth"] = pd.array(
        [v["object_matched"] for v in verdicts], dtype="boolean")
    out["verdict"] = [ground_truth.verdict_label(v, used is not None and not pd.isna(used),
                                                 bool(ok))
                      for v, used, ok in zip(verdicts, df["used"], df["success"], strict=True)]
    return out
