"""The one store of committed models and policies: where they live and their manifests.

* Vision models: the ``tsm_model``, ``object_namer_model`` and ``video2command_model`` assets
  reuse a committed ``data/models/<name>_<profile>/model.pt`` instead of training, so a fresh
  clone can run the demo in minutes; ``export_model`` copies a trained one there.
* Robot policies: ``data/policies/<action>/`` (TD3) and ``data/policies/<algorithm>/<action>/``
  (baselines) hold ``actor.pt`` + ``policy.json`` (``robot_imitation.policy``);
  ``committed_policy_dir`` finds one, ``write_manifest`` describes it, and ``method_name``,
  ``trained_with``, ``rl_updates`` and ``policy_training_seeds`` read what trained it from
  its ``policy.json``.

A manifest beside each model or policy records how it was made (command, seeds, data,
wall-clock, evaluation) so it can be reproduced and audited. This module imports no torch.
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from h2r_pipeline.settings import DataPaths
from h2r_pipeline.splits import policy_trained_on
from h2r_pipeline.storage.atomic import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    sha256_file,
)

#: asset name -> folder prefix under data/models/
MODEL_ASSETS = {"tsm_model": "tsm", "object_namer_model": "namer",
                "video2command_model": "video2command"}


def committed_dir(paths: DataPaths, asset: str, profile: str) -> Path:
    """Where the committed model of ``asset`` for ``profile`` is looked up."""
    return paths.models / f"{MODEL_ASSETS[asset]}_{profile}"


def export_model(paths: DataPaths, asset: str, card: pd.Series, command: str,
                 evaluation: dict | None = None) -> Path:
    """Copy the model a card row points at into ``data/models/`` with its manifest.

    TSM training checkpoints carry optimiser state; they are exported as fp16 weights with
    their training metadata (``tsm_inference.export_compact``).
    """
    profile = str(card["profile"])
    # always into this data root's own models/ (a custom root never writes into the repo)
    dest = paths.root / "models" / f"{MODEL_ASSETS[asset]}_{profile}"
    dest.mkdir(parents=True, exist_ok=True)
    source = Path(card["checkpoint"])
    if not source.is_file():
        raise FileNotFoundError(f"{source}: checkpoint of {asset} not found")
    target = dest / "model.pt"
    extra = {k: (v.item() if hasattr(v, "item") else v) for k, v in card.items()
             if k not in ("checkpoint", "checkpoint_sha256")}
    if asset == "tsm_model":
        from h2r_pipeline.video_understanding.actions import tsm_inference as aum

        aum.export_compact(source, target, extra_meta={
            "train_clips": extra.get("train_clips"), "val_clips": extra.get("val_clips"),
            "train_seconds": extra.get("train_seconds")})
    else:
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)
    manifest = {
        "asset": asset,
        "file": target.name,
        "sha256": sha256_file(target),
        "size_bytes": target.stat().st_size,
        "made_by": command,
        "card": extra,
        "evaluation": evaluation or {},
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
    atomic_write_bytes(dest / "manifest.json", json.dumps(manifest, indent=2, default=str).encode())
    return target


# ---------------------------------------------------------------------------------------------
# robot policies (data/policies/<action>/ with a manifest)
# ---------------------------------------------------------------------------------------------
def committed_policy_dir(action: str, algorithm: str = "td3",
                         root: str | Path | None = None) -> Path | None:
    """The committed policy folder for a primitive (``<policies>/<action>``, TD3; baselines in
    ``<policies>/<algorithm>/<action>``), or None when none is committed."""
    base = Path(root) if root is not None else DataPaths.default().policies
    d = base / action if algorithm == "td3" else base / algorithm / action
    return d if (d / "policy.json").exists() and (d / "actor.pt").exists() else None


def write_manifest(policy_dir: str | Path, *, command: str, evaluation: Any,
                   extra: dict[str, Any] | None = None) -> Path:
    """Write ``manifest.json`` beside a committed policy: the command that made it, its seed,
    steps, wall-clock and CPU time, and the evaluation table (a DataFrame or list of rows)."""
    d = Path(policy_dir)
    meta = json.loads((d / "policy.json").read_text())
    rows = evaluation.to_dict("records") if hasattr(evaluation, "to_dict") else list(evaluation)
    doc = {"command": command, "action": meta.get("action"), "algorithm": method_name(meta),
           "learner": learner(meta), "rl_updates": meta.get("rl_updates"),
           "config": meta.get("config", {}).get("name"), "seed": meta.get("seed"),
           "steps": meta.get("steps"), "episodes": meta.get("episodes"),
           "wall_clock_s": meta.get("seconds"), "cpu_s": meta.get("cpu_seconds"),
           "sha256": meta.get("sha256"), "actor_bytes": (d / "actor.pt").stat().st_size,
           "evaluation": rows, **(extra or {})}
    out = d / "manifest.json"
    atomic_write_text(out, json.dumps(doc, indent=2, default=json_default))
    return out


def _k(n: int) -> str:
    return f"{n // 1000}k" if n >= 1000 and n % 1000 == 0 else str(n)


def rl_updates(meta: dict[str, Any]) -> int:
    """Gradient updates the RL algorithm itself ran: recorded as ``rl_updates``; for older
    off-policy policies derived from SB3's rule (one ``train`` call every ``train_freq`` steps
    once past ``learning_starts``, ``gradient_steps`` updates each)."""
    if "rl_updates" in meta:
        return int(meta["rl_updates"])
    cfg, steps = meta.get("config", {}), int(meta.get("steps", 0))
    if "learning_starts" not in cfg:
        raise ValueError("policy meta records neither rl_updates nor learning_starts")
    after = max(0, steps - int(cfg["learning_starts"]))
    return after // int(cfg.get("train_freq", 1)) * int(cfg.get("gradient_steps", 1))


def policy_training_seeds(meta: dict[str, Any]) -> dict[str, list[int]]:
    """The seed ranges that trained a policy: its recorded ``trained_on``, else (policies
    exported before it was recorded) derived from its config and seed."""
    if "trained_on" in meta:
        return {k: list(v) for k, v in meta["trained_on"].items()}
    return policy_trained_on(meta.get("config", {}), int(meta.get("seed", 0)))


#: the RL algorithms a policy can be trained with (``rl_configs.ALGORITHMS``)
LEARNERS: tuple[str, ...] = ("td3", "sac", "ddpg", "ppo", "asym_ppo")


def learner(meta: dict[str, Any]) -> str:
    """The RL algorithm a policy's run was set up with (``td3``, ``sac``, ...), whether or not
    it ran an update: ``learner`` in ``policy.json``; older files kept it in ``algorithm``."""
    if meta.get("learner"):
        return str(meta["learner"])
    algorithm = str(meta.get("algorithm", "unknown"))
    return algorithm if algorithm in LEARNERS else "unknown"


def prior_name(meta: dict[str, Any]) -> str:
    """What trained the actor before RL: ``bc``, ``bc+dagger`` or ``""`` (nothing)."""
    if meta.get("prior"):  # fine-tuned from a trained policy: that policy's name
        return str(meta["prior"])
    cfg = meta.get("config", {})
    if not (int(cfg.get("bc_updates", 0) or 0) and int(cfg.get("demo_episodes", 0) or 0)):
        return ""
    return "bc+dagger" if int(cfg.get("dagger_rounds", 0) or 0) else "bc"


def method_name(meta: dict[str, Any]) -> str:
    """The one name of what trained a policy, for ``policy.json``'s ``algorithm``, manifests,
    Table 7 and the UI: ``bc+dagger`` or ``bc`` when the RL algorithm ran no update,
    ``td3 (from bc+dagger)`` when it fine-tuned a cloned actor, ``td3`` from scratch. A
    policy is never named after an RL algorithm that did not update it."""
    if "rl_updates" not in meta and "learning_starts" not in meta.get("config", {}):
        return str(meta.get("algorithm", "unknown"))  # no record of what ran: as it was named
    prior, n = prior_name(meta), rl_updates(meta)
    name = learner(meta)
    if n == 0:
        return prior or f"{name} (untrained)"
    return f"{name} (from {prior})" if prior else name


def trained_with(meta: dict[str, Any]) -> str:
    """What ran, phase by phase, e.g. ``bc (20k updates) + td3 (0 updates)``: behaviour
    cloning, DAgger refits and the RL algorithm's own gradient updates (for TD3/DDPG the
    actor moves on every ``policy_delay``-th update after the critic warm-up)."""
    cfg, algorithm = meta.get("config", {}), learner(meta)
    parts = []
    if meta.get("init_policy"):  # fine-tuned: what trained the policy it started from
        base = str(meta["init_policy"].get("trained_with") or meta["prior"])
        parts.append(re.sub(r" \+ [a-z_0-9]+ \(0 updates\)$", "", base))
    elif int(cfg.get("bc_updates", 0) or 0) and int(cfg.get("demo_episodes", 0) or 0):
        expert = cfg.get("expert") or "planner"  # the planner's policies read as before
        by = "" if expert == "planner" else f", expert {expert}"
        parts.append(f"bc ({_k(int(cfg['bc_updates']))} updates{by})")
    rounds = int(cfg.get("dagger_rounds", 0) or 0)
    if parts and rounds:
        parts.append(f"dagger ({rounds} rounds, {_k(rounds * int(cfg['bc_refit_updates']))} "
                     "updates)")
    n = rl_updates(meta)
    if algorithm in ("td3", "ddpg") and n:
        frozen = int(cfg.get("critic_warmup_updates", 0) or 0) if parts else 0
        delay = int(cfg.get("policy_delay", 1)) if algorithm == "td3" else 1
        actor = sum(1 for u in range(frozen + 1, n + 1) if u % delay == 0)
        bc = f", +bc weight {cfg['bc_weight']:g}" if parts and cfg.get("bc_weight") else ""
        if cfg.get("residual_scale"):
            bc += f", residual {cfg['residual_scale']:g}"
            if cfg.get("residual_q_filter"):
                bc += " q-filtered"
        observation = (meta.get("env_kwargs") or {}).get("observation")
        if observation and observation != "paper":
            bc += f", observation {observation}"
        parts.append(f"{algorithm} ({_k(n)} updates, {_k(actor)} actor{bc})")
    else:
        parts.append(f"{algorithm} ({_k(n)} updates)")
    return " + ".join(parts)


def json_default(o: Any) -> Any:
    """JSON for numpy scalars and arrays and paths (policy.json, manifests)."""
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

