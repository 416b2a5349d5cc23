"""Commit a trained policy with a manifest, from the run folder and the evaluation table its
training benchmark already wrote (no second evaluation).

    python benchmarks/commit_policy.py RUN_DIR EVALUATION_CSV DEST --made-by "COMMAND"
        [--eval-command "COMMAND"] [--previous data/policies/reach/manifest.json]

RUN_DIR is a ``train_policy`` output folder (``policy/`` and ``curve.csv``), EVALUATION_CSV the
held-rule table of ``evaluation.evaluate_policy_thresholds`` (e.g. ``evaluation_2000.csv`` of
``rl_time_to_success.py``, evaluated on ``splits.RL_EVALUATION`` seeds). The manifest records
the command, what ran (``trained_with``), the seeds it was trained on, wall-clock and CPU time,
and the evaluation, with the held 2 cm rate of the policy it replaces beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

import pandas as pd

from h2r_pipeline import model_store, splits
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation.training_curve import read_curve

SUCCESS_DEFINITION = (
    f"within the threshold for {E.SUCCESS_HOLD_STEPS} consecutive steps with the sub-goals "
    "complete (reach: cup touches the target; pick/move: target held by suction, pick's goal "
    "15 cm above the table; put: target held at the goal); single_step_success_rate beside it")


def _held_2cm(rows: list[dict]) -> float | None:
    for r in rows:
        if float(r.get("threshold_cm", 0)) == 2.0:
            return float(r["success_rate"])
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("evaluation_csv")
    ap.add_argument("dest")
    ap.add_argument("--made-by", required=True)
    ap.add_argument("--eval-command", default=None)
    ap.add_argument("--previous", default=None, help="manifest of the policy this replaces")
    args = ap.parse_args()
    run, dest = Path(args.run_dir), Path(args.dest)
    table = pd.read_csv(args.evaluation_csv)
    meta = json.loads((run / "policy" / "policy.json").read_text())
    episodes = int(table["episodes"].iloc[0])
    extra: dict = {
        "trained_with": meta.get("trained_with") or model_store.trained_with(meta),
        "trained_on": model_store.policy_training_seeds(meta),
        "eval_seed": splits.RL_EVALUATION.start, "eval_episodes": episodes,
        "eval_seeds": f"{splits.RL_EVALUATION.start}-{splits.RL_EVALUATION.start + episodes - 1}"
                      " (splits.RL_EVALUATION)",
        "evaluation_command": args.eval_command or args.made_by,
        "n_objects": 19, "success_definition": SUCCESS_DEFINITION,
        "machine": f"{os.cpu_count()} CPUs shared with other jobs",
    }
    if args.previous:
        prev = json.loads(Path(args.previous).read_text())
        held = prev.get("evaluation_held_10_steps", {}).get("rows") or prev.get("evaluation", [])
        extra["replaces"] = {"sha256": prev.get("sha256"), "trained_with": prev.get("trained_with"),
                             "held_2cm": _held_2cm(held)}
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("actor.pt", "policy.json"):
        shutil.copyfile(run / "policy" / name, dest / name)
    for stale in ("training_curve.png",):
        (dest / stale).unlink(missing_ok=True)
    if (run / "curve.csv").exists() and read_curve(run / "curve.csv"):
        E.plot_training_curves({meta.get("algorithm", "td3"): read_curve(run / "curve.csv")},
                               dest / "training_curve.png", title=str(meta.get("action")))
    model_store.write_manifest(dest, command=args.made_by, evaluation=table, extra=extra)
    print(f"committed {run / 'policy'} to {dest}: {extra['trained_with']}")


if __name__ == "__main__":
    main()
