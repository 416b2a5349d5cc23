"""A policy asset's card: one row saying which policy a primitive uses and where it came from.

The TD3 and baseline policy assets either reuse the committed policy (``model_store``) or
train one here (``training.train_policy``, resumable in its run folder); the card records
which, with the policy's path, hash, steps, episodes, training time and curve. Importing this
module imports no torch (the assets' definitions load it).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from h2r_pipeline import model_store
from h2r_pipeline.robot_imitation import rl_configs

POLICY_COLUMNS = ["action", "algorithm", "configuration", "source", "policy_path",
                  "policy_sha256", "steps", "episodes", "train_seconds", "curve_path", "profile"]
#: where a trained policy's run lives, from its configuration (as a dict) and steps
RunDir = Callable[[dict[str, Any], int], Path]


def policy_card(action: str, algorithm: str, *, profile: str, configuration: str,
                total_steps: int, seed: int, reuse_committed: bool,
                policies_root: Path, run_dir: RunDir,
                log: Callable[[str], None] = lambda _msg: None) -> pd.DataFrame:
    """The card of ``algorithm``'s policy for ``action``: the committed one when
    ``reuse_committed`` and one exists, else one trained with the profile's configuration
    (``rl_configs.asset_config``; baselines their own) for ``total_steps`` (0: the profile's),
    its progress reported through ``log``."""
    from h2r_pipeline.robot_imitation import training  # torch: only when a policy is needed
    from h2r_pipeline.robot_imitation.policy import load_policy

    committed = model_store.committed_policy_dir(action, algorithm, root=policies_root)
    if reuse_committed and committed is not None:
        policy = load_policy(committed)
        curve = committed / "curve.csv"
        meta = policy.meta
        row = {"source": "committed", "policy_path": str(committed),
               "steps": int(meta.get("steps", 0)), "episodes": int(meta.get("episodes", 0)),
               "train_seconds": float(meta.get("seconds", 0.0)),
               "curve_path": str(curve) if curve.is_file() else None,
               "configuration": str(meta.get("configuration", configuration))}
        log(f"{algorithm}/{action}: reusing committed policy {committed}")
    else:
        name = configuration if algorithm == "td3" else "paper"
        config, name = rl_configs.asset_config(profile, algorithm, name)
        steps = total_steps or rl_configs.profile_steps(profile, action)
        out_dir = run_dir(rl_configs.config_to_dict(config), steps)
        result = training.train_policy(
            action, algorithm, config, out_dir, seed=seed, total_steps=steps,
            progress=lambda p: log(progress_line(algorithm, action, steps, p)))
        policy = load_policy(result.policy_path)
        row = {"source": "trained", "policy_path": str(result.policy_path), "steps": result.steps,
               "episodes": result.episodes, "train_seconds": result.seconds,
               "curve_path": str(result.curve_path), "configuration": name}
    # the name the policy gives itself (policy.json's ``algorithm``: what ran, e.g. a cloned
    # policy is not called after the RL slot it fills); the slot's when it gives none
    shown = policy.algorithm if policy.algorithm != "unknown" else algorithm
    row.update(action=action, algorithm=shown, policy_sha256=policy.sha256, profile=profile)
    return pd.DataFrame([row], columns=POLICY_COLUMNS)


def progress_line(algorithm: str, action: str, steps: int, p: dict[str, Any]) -> str:
    """One log line of a training run's progress report."""
    return (f"{algorithm}/{action}: {p['steps']}/{steps} steps, {p['episodes']} episodes, "
            f"mean return {p['mean_return']:.2f}, success {p['success_rate']:.2f} "
            f"({p['seconds']:.0f} s)")


def curve_picture(card: pd.DataFrame) -> Path | None:
    """The training-curve PNG beside the card's curve CSV (None when there is no curve)."""
    from h2r_pipeline.robot_imitation import evaluation
    from h2r_pipeline.robot_imitation.training_curve import read_curve

    row = card.iloc[0]
    if not row["curve_path"]:
        return None
    png = Path(row["curve_path"]).with_suffix(".png")
    return evaluation.plot_training_curves({row["algorithm"]: read_curve(row["curve_path"])}, png,
                                           title=f"{row['algorithm']} {row['action']}")
