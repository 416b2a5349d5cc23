"""Print the DRL comparison of a store as Markdown: Table 7 on equal terms, returns, cost.

    python benchmarks/drl_comparison_table.py [--store data/drl_comparison] [--profile quick]
        [--figures DIR]

Reads every complete cell of the profile (``drl_comparison.results_of``), pools the seeds
(``comparison_table``) and prints, per prior, one row per action and algorithm: held-out success
held 10 steps at 1-4 cm (pooled over seeds, with the 2 cm Wilson interval), the average
discounted return at 2 cm, the median final return, the mean wall-clock of a run and the
steps to 90% training success; then the best algorithm per action and threshold.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]


def store_rows(store: Path, profile: str) -> pd.DataFrame:
    """The ``cell_rows`` of every complete cell under ``store/<profile>`` and the profiles it
    includes (quick: its tier 1, ``drl_comparison.profile_family``)."""
    from h2r_pipeline.robot_imitation import drl_comparison as dc

    frames = []
    results = [r for name in dc.profile_family(profile)
               for r in sorted((store / name).glob(f"*/*/{dc.RESULT_FILE}"))]
    for result in results:
        meta = json.loads(result.read_text())
        cell = dc.Cell(meta["action"], meta["algorithm"], meta["prior"], int(meta["seed"]))
        loaded = dc.load_cell(result.parent, cell, meta["key"], "store")
        if loaded is not None:
            frames.append(dc.cell_rows(loaded))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def markdown(table: pd.DataFrame, rows: pd.DataFrame) -> str:
    """The pooled table as Markdown, one block per env variant and prior, each headed by what
    ran: the env variant, steps a run, seeds and held-out episodes."""
    out = []
    for (variant, prior), sub in table.groupby(["env_variant", "prior"]):
        at2 = sub[sub["threshold_cm"] == 2.0]
        seeds = "/".join(str(v) for v in sorted(set(at2["seeds"])))
        steps = "/".join(str(v) for v in sorted(set(at2["steps"])))
        episodes = "/".join(str(v) for v in sorted(set(at2["episodes"])))
        out.append(f"\n**env: {variant}, prior: {prior}; {steps} steps a run, {seeds} seeds, "
                   f"{episodes} held-out episodes pooled per algorithm**\n")
        out.append("| action | algorithm | success 1 / 2 / 3 / 4 cm (%) | 2 cm Wilson 95% | "
                   "return at 2 cm | final return (median) | run wall-clock (s) | "
                   "steps to 90% |")
        out.append("|---|---|---|---|---|---|---|---|")
        for (action, algorithm), g in sub.groupby(["action", "algorithm"]):
            g = g.set_index("threshold_cm")
            rates = " / ".join(f"{100 * g.loc[t, 'success_rate']:.0f}" for t in (1, 2, 3, 4))
            lo, hi = 100 * g.loc[2.0, "wilson_low"], 100 * g.loc[2.0, "wilson_high"]
            reached = (f"{g.loc[2.0, 'steps_to_90_median']:.0f}"
                       if g.loc[2.0, "seeds_reaching_90"] else "not reached")
            out.append(f"| {action} | {algorithm} | {rates} | {lo:.0f}-{hi:.0f} | "
                       f"{g.loc[2.0, 'avg_discounted_return']:.2f} | "
                       f"{g.loc[2.0, 'final_return_median']:.2f} | "
                       f"{g.loc[2.0, 'train_seconds_mean']:.0f} | {reached} |")
    wall = rows.drop_duplicates(["action", "algorithm", "prior", "seed"])["train_seconds"]
    out.append(f"\n{len(wall)} runs; training wall-clock {wall.sum() / 3600:.2f} h summed over "
               "runs")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, default=REPO / "data" / "drl_comparison")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--figures", type=Path, default=None,
                    help="also draw the comparison's figures (learning curves, box plots of "
                         "the held-out returns, success and return against the threshold with "
                         "Wilson intervals) into this folder")
    args = ap.parse_args(argv)
    from h2r_pipeline.robot_imitation import drl_comparison as dc

    rows = store_rows(args.store, args.profile)
    if rows.empty:
        print(f"no complete cell under {args.store / args.profile}")
        return 1
    table = dc.comparison_table(rows)
    print(markdown(table, rows))
    if args.figures is not None:
        from h2r_pipeline.robot_imitation.drl_comparison_plots import comparison_figures

        results = dc.results_of(rows)
        figs = comparison_figures(table, dc.learning_curves(results),
                                  dc.pooled_episodes(results), args.figures)
        print(f"\nfigures: {', '.join(str(p) for p in figs.values())}")
    for threshold in (2.0, 4.0):
        print(f"\nbest at {threshold:g} cm (pooled success, ties by return):")
        print(dc.best_algorithms(table, threshold).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
