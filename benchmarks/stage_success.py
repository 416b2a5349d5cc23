"""Success after each training stage of one or more runs, on the same seeded scenes.

Each run is a folder of stage policies (``policy_<steps>/`` with ``policy.json``, as kept by
a staged ``rl_time_to_success.py`` run). Every stage policy is scored on ``--episodes``
scenes from ``--eval-seed`` (default: the seed-selection range, ``splits.RL_SEED_SELECTION``,
which no policy trains on), the rows go to ``--csv`` (stages already there, by policy hash,
are not scored again) and the curves to ``--figure``:

    python benchmarks/stage_success.py --action reach --episodes 30 \
        --run 'sac seed 0=/tmp/s31a' --run 'td3 seed 1=/tmp/s35c' \
        --csv docs/figures/reach_scratch_stages.csv --figure docs/figures/reach_scratch_stages.png
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import pandas as pd

from h2r_pipeline.model_store import policy_training_seeds
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation.drl_comparison_plots import stage_success_figure
from h2r_pipeline.robot_imitation.env import interface_kwargs
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.splits import RL_SEED_SELECTION, seed_overlaps

COLUMNS = ("label", "algorithm", "steps", "threshold_cm", "success_rate", "wilson_low",
           "wilson_high", "episodes", "eval_seed", "policy_sha256", "policy_dir")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--action", default="reach")
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=DIR",
                    help="a run's label and its folder of policy_<steps> stage policies")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--eval-seed", type=int, default=RL_SEED_SELECTION.start)
    ap.add_argument("--csv", type=Path, required=True)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--title", default=None)
    return ap.parse_args(argv)


def stage_policies(run_dir: Path) -> list[tuple[int, Path]]:
    """(steps, folder) of every stage policy under ``run_dir``, by steps."""
    out = []
    for d in Path(run_dir).glob("policy_*"):
        if (d / "policy.json").is_file():
            out.append((int(json.loads((d / "policy.json").read_text())["steps"]), d))
    return sorted(out)


def score_stage(action: str, label: str, policy_dir: Path, episodes: int,
                eval_seed: int) -> pd.DataFrame:
    """One stage policy's success per threshold (1-4 cm) on ``episodes`` scenes from
    ``eval_seed``; refuses scenes the policy trained on."""
    policy = load_policy(policy_dir)
    if overlap := seed_overlaps((eval_seed, eval_seed + episodes),
                                policy_training_seeds(policy.meta)):
        raise SystemExit(f"{policy_dir}: {overlap}")
    make_env = E.evaluation_env_factory(action, **interface_kwargs(policy.meta.get("env_kwargs")))
    table = E.evaluate_policy_thresholds(policy, make_env, n_episodes=episodes, seed=eval_seed)
    return pd.DataFrame({
        "label": label, "algorithm": policy.algorithm, "steps": int(policy.meta["steps"]),
        "threshold_cm": table["threshold_cm"], "success_rate": table["success_rate"],
        "wilson_low": table["wilson_low"], "wilson_high": table["wilson_high"],
        "episodes": table["episodes"], "eval_seed": eval_seed,
        "policy_sha256": policy.sha256, "policy_dir": str(policy_dir)})[list(COLUMNS)]


def best_stage(rows: pd.DataFrame, label: str) -> pd.Series:
    """The 2 cm row of ``label``'s best stage: the highest success at 2 cm, ties broken by
    success at 3 cm, then 4 cm, then the fewer steps (the stage the held-out seeds score)."""
    wide = rows[rows["label"] == label].pivot_table(index=["steps", "policy_dir"],
                                                   columns="threshold_cm",
                                                   values="success_rate").reset_index()
    # rates read back from the CSV differ from freshly computed ones in the last digits
    wide[[1.0, 2.0, 3.0, 4.0]] = wide[[1.0, 2.0, 3.0, 4.0]].round(9)
    wide = wide.sort_values([2.0, 3.0, 4.0, "steps"], ascending=[False, False, False, True])
    top = wide.iloc[0]
    return rows[(rows["label"] == label) & (rows["steps"] == top["steps"])
                & (rows["threshold_cm"] == 2.0)].iloc[0]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rows = (pd.read_csv(args.csv) if args.csv.is_file()
            else pd.DataFrame(columns=list(COLUMNS)))
    for spec in args.run:
        label, sep, directory = spec.partition("=")
        if not sep:
            raise SystemExit(f"--run {spec!r}: expected LABEL=DIR")
        for steps, policy_dir in stage_policies(Path(directory)):
            sha = json.loads((policy_dir / "policy.json").read_text()).get("sha256")
            done = rows[(rows["label"] == label) & (rows["policy_sha256"] == sha)
                        & (rows["eval_seed"] == args.eval_seed)
                        & (rows["episodes"] == args.episodes)]
            if len(done):
                continue
            t0 = time.perf_counter()
            new = score_stage(args.action, label, policy_dir, args.episodes, args.eval_seed)
            at2 = new.loc[new["threshold_cm"] == 2.0].iloc[0]
            print(f"{label} {steps}: {at2.success_rate:.2f} [{at2.wilson_low:.2f}, "
                  f"{at2.wilson_high:.2f}] at 2 cm ({time.perf_counter() - t0:.0f} s, load "
                  f"{os.getloadavg()[0]:.1f})", flush=True)
            rows = pd.concat([rows, new], ignore_index=True) if len(rows) else new
            args.csv.parent.mkdir(parents=True, exist_ok=True)
            rows.sort_values(["label", "steps", "threshold_cm"]).to_csv(args.csv, index=False)
    shown = rows[(rows["eval_seed"] == args.eval_seed) & (rows["episodes"] == args.episodes)]
    for label in sorted(shown["label"].unique()):
        b = best_stage(shown, label)
        print(f"best stage of {label}: {b.steps} steps, {b.success_rate:.2f} at 2 cm "
              f"({b.policy_dir})")
    if args.figure is not None:
        n = f"{args.episodes} scenes from seed {args.eval_seed}"
        stage_success_figure(shown, args.figure, args.title or f"{args.action}: success after "
                             f"each stage,\n{n} (Wilson 95%)")
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
