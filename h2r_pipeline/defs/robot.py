"""Robot imitation assets: TD3 policies per action, baselines, Table 7, command execution."""

from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_EVAL,
    GROUP_ROBOT,
    H2RPaths,
    H2RProfile,
    code_version,
    file_artifact_metadata,
    markdown_preview,
    picture_metadata,
    reuse_stored,
    robot_actions,
    video_batches,
)
from h2r_pipeline.defs.reports import rollout_metadata
from h2r_pipeline.splits import RL_EVALUATION, ROBOT_EXECUTION, seed_overlaps
from h2r_pipeline.storage.artifacts import cache_key

RL_VERSION = code_version(
    "h2r_pipeline.robot_imitation.training", "h2r_pipeline.robot_imitation.env",
    "h2r_pipeline.robot_imitation.rewards",
)
EVAL_VERSION = code_version("h2r_pipeline.robot_imitation.evaluation")
# execution falls back to the planner and builds the env: both shape its results
EXEC_VERSION = code_version(
    "h2r_pipeline.robot_imitation.execution", "h2r_pipeline.robot_imitation.planner",
    "h2r_pipeline.robot_imitation.env", "h2r_pipeline.robot_imitation.rewards",
)
BASELINES = ("sac", "ddpg", "ppo", "asym_ppo")
baseline_partitions = dg.MultiPartitionsDefinition(
    {"action": robot_actions, "algorithm": dg.StaticPartitionsDefinition(list(BASELINES))}
)
#: evaluation episodes per profile (the issue's bar is judged over >= 100 seeded episodes)
EVAL_EPISODES = {"smoke": 3, "quick": 100, "paper": 100}
POLICY_COLUMNS = ["action", "algorithm", "configuration", "source", "policy_path",
                  "policy_sha256", "steps", "episodes", "train_seconds", "curve_path", "profile"]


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
    from h2r_pipeline.robot_imitation import evaluation, training  # torch: lazy

    committed = training.committed_policy_dir(action, algorithm, root=paths.data.policies)
    if params.reuse_committed and committed is not None:
        policy = training.load_policy(committed)
        curve = committed / "curve.csv"
        row = {"source": "committed", "policy_path": str(committed),
               "steps": int(policy.meta.get("steps", 0)), "episodes": int(policy.meta.get("episodes", 0)),
               "train_seconds": float(policy.meta.get("seconds", 0.0)),
               "curve_path": str(curve) if curve.is_file() else None,
               "configuration": str(policy.meta.get("configuration", params.configuration))}
        context.log.info(f"{algorithm}/{action}: reusing committed policy {committed}")
    else:
        name = params.configuration if algorithm == "td3" else "paper"
        config, name = _training_config(training, profile, algorithm, name)
        steps = params.total_steps or training.profile_steps(profile, action)
        key = cache_key(config=training.config_to_dict(config), steps=steps, seed=params.seed,
                        code=RL_VERSION)
        out_dir = paths.data.artifact_dir(asset, f"{algorithm}-{action}") / f"run-{key}"

        def log(p: dict) -> None:
            context.log.info(
                f"{algorithm}/{action}: {p['steps']}/{steps} steps, {p['episodes']} episodes, "
                f"mean return {p['mean_return']:.2f}, success {p['success_rate']:.2f} "
                f"({p['seconds']:.0f} s)"
            )

        result = training.train_policy(action, algorithm, config, out_dir, seed=params.seed,
                                       total_steps=steps, progress=log)
        policy = training.load_policy(result.policy_path)
        row = {"source": "trained", "policy_path": str(result.policy_path), "steps": result.steps,
               "episodes": result.episodes, "train_seconds": result.seconds,
               "curve_path": str(result.curve_path), "configuration": name}
    row.update(action=action, algorithm=algorithm, policy_sha256=policy.sha256, profile=profile)
    card = pd.DataFrame([row], columns=POLICY_COLUMNS)
    meta: dict = {"source": row["source"], "steps": row["steps"],
                  "policy_path": dg.MetadataValue.path(row["policy_path"])}
    if row["curve_path"]:
        png = Path(row["curve_path"]).with_suffix(".png")
        evaluation.plot_training_curves({algorithm: training.read_curve(row["curve_path"])}, png,
                                        title=f"{algorithm} {action}")
        meta["training_curve"] = picture_metadata(context, png)
        meta.update(file_artifact_metadata([png]))
    return card, meta


def _training_config(training, profile: str, algorithm: str, name: str):
    """(configuration, its name): the smoke profile trains its small one (a few
    demonstrations, small nets: ``training.profile_config``) whatever the named one; the
    other profiles train the named one."""
    if profile == "smoke":
        return training.profile_config("smoke", algorithm), "smoke"
    return training.default_config(algorithm, name), name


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
    from h2r_pipeline.robot_imitation import training  # torch: lazy

    if not config.allow_training and not (config.reuse_committed and training.committed_policy_dir(
            keys["action"], keys["algorithm"], root=paths.data.policies) is not None):
        raise dg.Failure(f"baseline_policies [{context.partition_key}]: no committed policy, and "
                         "training one needs allow_training: true (baseline_policies_job sets it)")
    card, meta = _policy_card(context, paths, profile.value, keys["action"], keys["algorithm"],
                              config, "baseline_policies")
    return dg.Output(card, metadata=meta)


class EvaluationParams(dg.Config):
    """Seeded evaluation episodes per policy (0 takes the profile's) and objects per scene."""

    episodes: int = 0
    n_objects: int = 19
    #: first evaluation scene (``splits.RL_EVALUATION``: no policy trains on these)
    seed: int = RL_EVALUATION.start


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
    from h2r_pipeline.robot_imitation import evaluation, training  # torch: lazy

    n = config.episodes or EVAL_EPISODES[profile.value]
    cards = pd.concat([td3_policies, baseline_policies], ignore_index=True)
    tables, returns, refused = [], {}, {}
    for card in cards.itertuples():
        policy = training.load_policy(card.policy_path)
        overlap = seed_overlaps((config.seed, config.seed + n),
                                training.policy_training_seeds(policy.meta))
        if overlap:
            refused[f"{card.algorithm} {card.action}"] = overlap
            context.log.error(f"{card.algorithm}/{card.action}: not evaluated: {overlap}")
            continue
        make_env = evaluation.evaluation_env_factory(card.action, n_objects=config.n_objects)
        table, episodes = evaluation.evaluate_policy_thresholds(
            policy, make_env, n_episodes=n, seed=config.seed, algorithm=card.algorithm,
            action=card.action, checkpoint_sha256=card.policy_sha256, return_episodes=True)
        table["trained_with"] = training.trained_with(policy.meta)
        table["seeds"] = f"{config.seed}..{config.seed + n - 1}"
        tables.append(table)
        returns[f"{card.algorithm} {card.action}"] = list(episodes["discounted_return"])
        at2 = table[table["threshold_cm"] == 2.0]["success_rate"].iloc[0]
        context.log.info(f"{card.algorithm}/{card.action}: success at 2 cm {at2:.2f} over {n} episodes")
    df = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(
        columns=[*evaluation.TABLE_COLUMNS, "trained_with", "seeds"])
    out = paths.data.artifact_dir("policy_evaluation")
    out.mkdir(parents=True, exist_ok=True)
    pictures: dict = {}
    if len(df):  # nothing to draw when every policy was refused
        bars = evaluation.plot_success_rates(df, out / "success_rates.png",
                                             "success rate per threshold")
        boxes = evaluation.plot_return_boxplots(returns, out / "returns_boxplot.png")
        pictures = {"success_rates": picture_metadata(context, bars),
                    "returns_boxplot": picture_metadata(context, boxes),
                    **file_artifact_metadata([bars, boxes])}
    pivot = df.pivot_table(index=["algorithm", "trained_with", "action", "episodes"],
                           columns="threshold_cm",
                           values="success_rate").reset_index() if len(df) else df
    yield dg.Output(df, metadata={
        "table_7": markdown_preview(pivot, 40), "episodes_per_policy": n,
        "success_definition": f"within the threshold for {evaluation.SUCCESS_HOLD_STEPS} "
                              "consecutive steps with the sub-goals complete",
        **pictures,
    })
    yield dg.AssetCheckResult(
        check_name=HELD_OUT_CHECK, passed=not refused,
        metadata={"evaluated_seeds": f"{config.seed}..{config.seed + n - 1}",
                  "overlaps": dg.MetadataValue.json(refused)})


class ExecutionParams(dg.Config):
    """Simulation of a batch's commands: objects per scene and rollout videos to keep."""

    n_objects: int = 19
    videos: int = 3
    #: scene of the first command (``splits.ROBOT_EXECUTION``)
    seed: int = ROBOT_EXECUTION.start


EXECUTION_COLUMNS = ["video_id", "command", "outcome", "primitive", "grounded_command",
                     "grounding", "used", "success", "final_error", "steps", "reason",
                     "rollout_video", "ground_truth", "matches_ground_truth"]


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
    policy_dirs = list(td3_policies["policy_path"]) if "policy_path" in td3_policies else []
    if (hit := reuse_stored(context, files=policy_dirs)) is not None:
        return hit
    from h2r_pipeline.robot_imitation import execution, training  # torch: lazy

    batch = context.partition_key
    policies = {r.action: training.load_policy(r.policy_path) for r in td3_policies.itertuples()}
    truth = (annotations.set_index("video_id")["command"].to_dict()
             if "command" in annotations else {})
    out_dir = paths.data.artifact_dir("command_execution", batch)
    rows, videos = [], []
    for i, c in enumerate(commands.sort_values("video_id").itertuples()):
        video = out_dir / f"{c.video_id}.mp4" if len(videos) < config.videos else None
        res = execution.execute_command(c.command, policies.get, seed=config.seed + i,
                                        record_video_path=video, n_objects=config.n_objects,
                                        strict=False)
        if res.get("video"):
            videos.append(Path(res["video"]))
        gt = truth.get(c.video_id) or None
        rows.append({"video_id": c.video_id, "command": c.command, "outcome": res["outcome"],
                     "primitive": res["primitive"], "grounded_command": res["grounded_command"],
                     "grounding": res["grounding"], "used": res["used"],
                     "success": bool(res["success"]), "final_error": res["final_error"],
                     "steps": res["steps"], "reason": res["reason"],
                     "rollout_video": res.get("video"), "ground_truth": gt,
                     "matches_ground_truth": None if gt is None else c.command == gt})
        context.log.info(f"{c.video_id}: {c.command!r} -> {res['outcome']} ({res['reason']})")
    df = pd.DataFrame(rows, columns=EXECUTION_COLUMNS)
    counts = {k: int((df["outcome"] == k).sum()) for k in execution.OUTCOMES}
    scored = df.dropna(subset=["matches_ground_truth"])
    return dg.Output(df, metadata={
        "commands": len(df),
        "success_rate": float(df["success"].mean()) if len(df) else float("nan"),
        "outcomes": dg.MetadataValue.json(counts),
        "labelled_commands": len(scored),
        "matching_ground_truth": int(scored["matches_ground_truth"].sum()) if len(scored) else 0,
        "preview": markdown_preview(df.drop(columns=["rollout_video", "grounding"]), 20),
        **file_artifact_metadata(videos), **rollout_metadata(context, df, out_dir),
    })
