"""The DRL comparison (Table 7, Figs. 12-14) as assets: one partition per action and
algorithm-seed, and the report that pools them.

``drl_comparison`` trains and evaluates both priors of one algorithm and seed on one action
(``robot_imitation.drl_comparison.run_cell``), or reuses the stored result: this data root's
run store, then the committed ``data/drl_comparison``. ``drl_comparison_job`` allows training;
"Materialize all" only reuses. ``drl_comparison_table`` and ``drl_learning_curves`` pool every
materialised partition into the table and the figures.
"""

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_DRL,
    H2RPaths,
    H2RProfile,
    code_version,
    config_lineage,
    file_artifact_metadata,
    markdown_preview,
    picture_metadata,
    robot_actions,
)
from h2r_pipeline.robot_imitation.drl_comparison import partition_runs
from h2r_pipeline.settings import N_OBJECTS

DRL_VERSION = code_version(
    "h2r_pipeline.robot_imitation.drl_comparison", "h2r_pipeline.robot_imitation.training",
    "h2r_pipeline.robot_imitation.rl_configs", "h2r_pipeline.robot_imitation.paper_td3",
    "h2r_pipeline.robot_imitation.demonstrations", "h2r_pipeline.robot_imitation.evaluation",
)
REPORT_VERSION = code_version("h2r_pipeline.robot_imitation.drl_comparison",
                              "h2r_pipeline.robot_imitation.drl_comparison_plots")
drl_partitions = dg.MultiPartitionsDefinition(
    {"action": robot_actions, "run": dg.StaticPartitionsDefinition(partition_runs())})


#: the figures shown on drl_learning_curves (the others on drl_comparison_table)
CURVE_FIGURES = ("steps_", "episodes_", "paper_td3")


class ComparisonParams(dg.Config):
    """Reuse stored cells (the run store, then the committed ones); train only when allowed
    (``drl_comparison_job`` allows it), so that "Materialize all" starts no RL run unasked."""

    reuse_committed: bool = True
    allow_training: bool = False
    n_objects: int = N_OBJECTS


@dg.asset(partitions_def=drl_partitions, group_name=GROUP_DRL, code_version=DRL_VERSION)
def drl_comparison(
    context: dg.AssetExecutionContext, config: ComparisonParams, paths: H2RPaths,
    profile: H2RProfile,
) -> dg.Output[pd.DataFrame]:
    """Each row is one (prior, threshold 1-4 cm) of one training run of the DRL comparison:
    held-out success with its Wilson interval, return, wall-clock, steps to 90% training
    success, and whether the run was trained here, found in the run store or committed."""
    from h2r_pipeline.robot_imitation import drl_comparison as dc
    from h2r_pipeline.robot_imitation.evaluation import plot_training_curves

    keys = context.partition_key.keys_by_dimension
    # the profile's own cells and those of the profiles it includes (quick: tier 1)
    cells = dc.partition_cells(keys["action"], keys["run"], profile.value)
    if not cells:
        context.log.info(f"{context.partition_key}: not part of the {profile.value} profile")
        return dg.Output(pd.DataFrame(columns=list(dc.RESULT_COLUMNS)), metadata={
            "skipped": f"not run under the {profile.value} profile", **config_lineage(context)})
    run_root = paths.data.artifact_dir("drl_comparison")
    committed = paths.data.drl_comparison if config.reuse_committed else None
    try:
        results = [dc.run_cell(c, name, run_root, committed_root=committed,
                               allow_training=config.allow_training, n_objects=config.n_objects,
                               log=context.log.info) for name, c in cells]
    except dc.CellNotAvailable as e:
        raise dg.Failure(f"{e}; drl_comparison_job allows training") from e
    df = pd.concat([dc.cell_rows(r) for r in results], ignore_index=True)
    # beside this run's own cells: a committed cell's folder is part of the repository
    png = run_root / profile.value / keys["action"] / f"{keys['run']}_curves.png"
    png.parent.mkdir(parents=True, exist_ok=True)
    plot_training_curves({_run_label(r): r.curve for r in results}, png,
                         title=f"{keys['action']}: {keys['run']}", x="steps", window=20)
    at2 = df[df["threshold_cm"] == 2.0]
    return dg.Output(df, metadata={
        **config_lineage(context), "sources": ", ".join(sorted(set(df["source"]))),
        "success_at_2cm": dg.MetadataValue.json(dict(zip(
            [p if v == "paper" else f"{p} ({v})" for p, v in zip(at2["prior"],
                                                                  at2["env_variant"],
                                                                  strict=True)],
            at2["success_rate"], strict=True))),
        "preview": markdown_preview(df.drop(columns=["cell_dir", "policy_sha256"]), 8),
        "training_curves": picture_metadata(context, png), **file_artifact_metadata([png])})


def _run_label(result) -> str:
    """'<algorithm> <prior>', with the env variant when it is not the paper's."""
    variant = result.meta.get("env_variant", "paper")
    label = f"{result.cell.algorithm} {result.cell.prior}"
    return label if variant == "paper" else f"{label} ({variant})"


@dg.multi_asset(
    outs={
        "drl_comparison_table": dg.AssetOut(
            group_name=GROUP_DRL, code_version=REPORT_VERSION,
            description="Table 7 on equal terms: per action, algorithm, prior and threshold "
                        "the held-out success pooled over seeds (Wilson 95%), the seeds' "
                        "mean and spread, returns, wall-clock and steps to 90% success."),
        "drl_learning_curves": dg.AssetOut(
            group_name=GROUP_DRL, code_version=REPORT_VERSION,
            description="Every training episode of every comparison run (Fig. 12's data)."),
    },
    ins={"drl_comparison": dg.AssetIn(partition_mapping=dg.AllPartitionMapping())},
)
def drl_comparison_report(context: dg.AssetExecutionContext, paths: H2RPaths,
                          drl_comparison: pd.DataFrame):
    """The comparison's table, its learning curves and the figures of Figs. 12-14."""
    from h2r_pipeline.robot_imitation import drl_comparison as dc
    from h2r_pipeline.robot_imitation.drl_comparison_plots import comparison_figures

    rows = drl_comparison
    results = dc.results_of(rows) if len(rows) else []
    table = dc.comparison_table(rows) if len(rows) else pd.DataFrame()
    curves = dc.learning_curves(results)
    figures = (comparison_figures(table, curves, dc.pooled_episodes(results),
                                  paths.data.artifact_dir("drl_comparison_report"))
               if len(table) else {})
    pictures = {name: picture_metadata(context, png, name) for name, png in figures.items()}
    at2 = table[table["threshold_cm"] == 2.0] if len(table) else table
    best = dc.best_algorithms(table) if len(table) else pd.DataFrame()
    yield dg.Output(table, output_name="drl_comparison_table", metadata={
        "cells": len(results), "success_at_2cm": markdown_preview(
            at2[["env_variant", "action", "prior", "algorithm", "seeds", "episodes", "success_rate",
                 "wilson_low", "wilson_high", "avg_discounted_return",
                 "train_seconds_mean"]] if len(at2) else at2, 60),
        "best_at_2cm": markdown_preview(best, 10),
        **{k: v for k, v in pictures.items() if not k.startswith(CURVE_FIGURES)},
        **(file_artifact_metadata(list(figures.values())) if figures else {})})
    yield dg.Output(curves, output_name="drl_learning_curves", metadata={
        "episodes": len(curves), **{k: v for k, v in pictures.items()
                                    if k.startswith(CURVE_FIGURES)}})
