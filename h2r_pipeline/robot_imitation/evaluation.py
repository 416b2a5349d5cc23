"""Evaluation of trained primitives: success rate per threshold and discounted return (Sec. 4).

Definitions (the paper's "Evaluation Metrics"):

* **Success at tau** (the authors' definition) - the sub-goals are complete (reach: the cup
  touches the target; pick, move, put: the target is held by suction) and the task error
  (reach: tip to grasp point; otherwise object to goal) is <= tau for ``SUCCESS_HOLD_STEPS``
  (10) consecutive steps. Pick's goal is 15 cm above the table with the object held, so a
  held pick success is above the table. One rollout set serves every threshold: the episodes
  run in an env whose own tau_d is the strictest threshold and whose hold is the same 10, and
  for a looser tau the episode is cut where the env at tau would have ended it (the first step
  that completes 10 consecutive steps within tau, from ``info["ready_distance"]``). A 10-step
  run within the strictest tau is one within every looser tau, so up to that cut both envs see
  identical states: this equals running one env per threshold.
* **Single-step success at tau** - the error was <= tau with the sub-goals complete for at
  least one step (the paper's text; what this table reported before). Reported beside the
  held rate as ``single_step_success_rate``; never the headline.
* **Average reward** - the discounted return R = sum_t gamma^t r_t of the episode as cut at tau.
  The rewards are the strictest env's: Table 2's goal terms read the env's own tau_d, so at a
  looser tau a step between the two thresholds is rewarded as the strict env rewards it (a
  few per cent off the return an env at that tau would give; success and length are exact).
* A 95% Wilson score interval accompanies each success rate.

Rows look like Table 7 (success per threshold) and carry what Figs. 13-14 plot.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import pandas as pd

from h2r_pipeline.settings import N_OBJECTS
from h2r_pipeline.storage.atomic import atomic_write_bytes

TABLE_COLUMNS: tuple[str, ...] = (
    "algorithm", "action", "threshold_cm", "success_rate", "wilson_low", "wilson_high",
    "single_step_success_rate", "avg_discounted_return", "mean_episode_length", "episodes",
    "checkpoint_sha256")
#: consecutive steps within tau that make a success (the authors' code; the env's own default
#: stays 1 for training, evaluation envs get this)
SUCCESS_HOLD_STEPS = 10


class ActsOnObservations(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray: ...


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (95% for z = 1.96)."""
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    phat = k / n
    denom = 1.0 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def discounted_return(rewards: Sequence[float], gamma: float = 0.99) -> float:
    """R = sum_t gamma^t r_t."""
    r = np.asarray(rewards, dtype=float)
    return float(np.sum(r * gamma ** np.arange(len(r))))


def episode_threshold_outcomes(rewards: Sequence[float], ready_distances: Sequence[float],
                               thresholds_m: Sequence[float], gamma: float = 0.99,
                               hold_steps: int = SUCCESS_HOLD_STEPS
                               ) -> dict[float, dict[str, Any]]:
    """Success, single-step success, return and length of one episode at each threshold.

    ``ready_distances[t]`` is the task error at step t while the sub-goals are complete (inf
    otherwise). The episode counts as ended at the first step that completes ``hold_steps``
    consecutive steps with it <= tau; otherwise it keeps its full length and fails.
    """
    r = np.asarray(rewards, dtype=float)
    d = np.asarray(ready_distances, dtype=float)
    if r.shape != d.shape:
        raise ValueError(f"rewards and ready_distances differ in length: {r.shape} vs {d.shape}")
    if hold_steps < 1:
        raise ValueError(f"hold_steps must be >= 1, got {hold_steps}")
    out = {}
    for tau in thresholds_m:
        ok = d <= tau + 1e-12
        run = 0
        end = None
        for t, hit in enumerate(ok):
            run = run + 1 if hit else 0
            if run >= hold_steps:
                end = t + 1
                break
        single = bool(ok.any())
        if end is not None:
            out[tau] = {"success": True, "single_step": single, "length": end,
                        "return": discounted_return(r[:end], gamma)}
        else:
            out[tau] = {"success": False, "single_step": single, "length": len(r),
                        "return": discounted_return(r, gamma)}
    return out


def _check_env_threshold(env: gym.Env, thresholds_m: Sequence[float],
                         hold_steps: int = SUCCESS_HOLD_STEPS) -> None:
    cfg = getattr(env.unwrapped, "config", None)
    if cfg is None:
        return
    tau_d = getattr(cfg, "tau_d", None)
    if tau_d is not None and tau_d > min(thresholds_m) + 1e-9:
        raise ValueError(f"evaluation env has tau_d={tau_d} m, looser than the strictest "
                         f"threshold {min(thresholds_m)} m: its episodes end too early; make "
                         "the env with tau_d <= the smallest threshold")
    hold = getattr(cfg, "success_hold_steps", 1)
    if hold != hold_steps:
        raise ValueError(f"the evaluation env must end episodes after the evaluated hold of "
                         f"{hold_steps} steps, got success_hold_steps={hold}")


def rollout_episodes(policy: ActsOnObservations | Callable[[np.ndarray], np.ndarray],
                     make_env: Callable[[], gym.Env], n_episodes: int = 100, seed: int = 0,
                     thresholds_cm: Sequence[float] = (1, 2, 3, 4), gamma: float = 0.99,
                     hold_steps: int = SUCCESS_HOLD_STEPS) -> pd.DataFrame:
    """Run ``n_episodes`` seeded episodes (seed + i) and score each at every threshold.

    One row per episode: seed, steps, return, discounted_return, env success and termination
    reason, final and best distance, and ``success_<t>cm``/``return_<t>cm``/``length_<t>cm``.
    """
    from h2r_pipeline.robot_imitation.observations import env_for_policy

    act = policy.act if hasattr(policy, "act") else policy
    taus = [t / 100.0 for t in thresholds_cm]
    env = make_env()
    _check_env_threshold(env, taus, hold_steps)
    env = env_for_policy(env, policy)  # a policy trained with the hold observation gets it
    rows = []
    try:
        for i in range(n_episodes):
            obs, info = env.reset(seed=seed + i)
            rewards, ready = [], []
            while True:
                obs, reward, terminated, truncated, info = env.step(act(obs))
                rewards.append(float(reward))
                ready.append(float(info.get("ready_distance", math.inf)))
                if terminated or truncated:
                    break
            outcome = episode_threshold_outcomes(rewards, ready, taus, gamma, hold_steps)
            row: dict[str, Any] = {
                "episode": i, "seed": seed + i, "steps": len(rewards),
                "return": float(np.sum(rewards)),
                "discounted_return": discounted_return(rewards, gamma),
                "env_success": bool(info.get("is_success", False)),
                "termination_reason": info.get("termination_reason"),
                "final_distance": float(info.get("final_distance", math.nan)),
                "best_distance": float(info.get("best_distance", math.inf))}
            for t_cm, tau in zip(thresholds_cm, taus, strict=True):
                o = outcome[tau]
                key = _cm_key(t_cm)
                row[f"success_{key}"] = o["success"]
                row[f"single_step_{key}"] = o["single_step"]
                row[f"return_{key}"] = o["return"]
                row[f"length_{key}"] = o["length"]
            rows.append(row)
    finally:
        env.close()
    return pd.DataFrame(rows)


def _cm_key(t_cm: float) -> str:
    return f"{t_cm:g}cm"


def threshold_table(episodes: pd.DataFrame, thresholds_cm: Sequence[float] = (1, 2, 3, 4),
                    algorithm: str = "td3", action: str = "reach",
                    checkpoint_sha256: str | None = None) -> pd.DataFrame:
    """Aggregate per-episode outcomes into Table-7 rows (one per threshold)."""
    n = len(episodes)
    rows = []
    for t_cm in thresholds_cm:
        key = _cm_key(t_cm)
        k = int(episodes[f"success_{key}"].sum()) if n else 0
        lo, hi = wilson_interval(k, n)
        rows.append({
            "algorithm": algorithm, "action": action, "threshold_cm": float(t_cm),
            "success_rate": k / n if n else math.nan, "wilson_low": lo, "wilson_high": hi,
            "single_step_success_rate": float(episodes[f"single_step_{key}"].mean())
            if n and f"single_step_{key}" in episodes else math.nan,
            "avg_discounted_return": float(episodes[f"return_{key}"].mean()) if n else math.nan,
            "mean_episode_length": float(episodes[f"length_{key}"].mean()) if n else math.nan,
            "episodes": n, "checkpoint_sha256": checkpoint_sha256})
    return pd.DataFrame(rows, columns=list(TABLE_COLUMNS))


def evaluate_policy_thresholds(policy: ActsOnObservations, make_env: Callable[[], gym.Env],
                               n_episodes: int = 100, seed: int = 0,
                               thresholds_cm: Sequence[float] = (1, 2, 3, 4),
                               gamma: float = 0.99, *, hold_steps: int = SUCCESS_HOLD_STEPS,
                               algorithm: str | None = None,
                               action: str | None = None, checkpoint_sha256: str | None = None,
                               return_episodes: bool = False
                               ) -> pd.DataFrame | tuple[pd.DataFrame, pd.DataFrame]:
    """Success rate (with Wilson interval), average discounted return and episode length per
    threshold, from one set of ``n_episodes`` seeded rollouts (Table 7, Fig. 14).

    ``make_env`` must build the env with ``tau_d`` at most the smallest threshold (see
    ``evaluation_env_factory``). Algorithm, action and hash default to the policy's own.
    """
    episodes = rollout_episodes(policy, make_env, n_episodes, seed, thresholds_cm, gamma,
                                hold_steps)
    table = threshold_table(
        episodes, thresholds_cm,
        algorithm=algorithm or str(getattr(policy, "algorithm", "unknown")),
        action=action or str(getattr(policy, "action", "unknown")),
        checkpoint_sha256=checkpoint_sha256 or getattr(policy, "sha256", None))
    return (table, episodes) if return_episodes else table


def evaluation_env_factory(action: str, n_objects: int = N_OBJECTS, tau_d: float = 0.01,
                           hold_steps: int = SUCCESS_HOLD_STEPS,
                           **env_kwargs: Any) -> Callable[[], gym.Env]:
    """A ``make_env`` for ``evaluate_policy_thresholds``: the paper's env at the strictest tau,
    ending an episode after ``hold_steps`` consecutive steps within it."""
    from dataclasses import replace

    from h2r_pipeline.robot_imitation.env import EnvConfig
    from h2r_pipeline.robot_imitation.env_factory import make_env

    config = replace(env_kwargs.pop("config", None) or EnvConfig(), success_hold_steps=hold_steps)

    def _make() -> gym.Env:
        return make_env(action, n_objects=n_objects, tau_d=tau_d, config=config, **env_kwargs)

    return _make


def policy_env_factory(policy: Any, action: str, n_objects: int = N_OBJECTS,
                       **kwargs: Any) -> Callable[[], gym.Env]:
    """``evaluation_env_factory`` for one policy: the paper's env and rule, rebuilt with the
    options of the policy's interface (``env.interface_kwargs`` of its training env, e.g. the
    Cartesian action mode), so that each policy acts in the action space it was trained in
    (a policy without ``meta``, e.g. a controller, gets the paper's env)."""
    from h2r_pipeline.robot_imitation.env import interface_kwargs

    meta = getattr(policy, "meta", None) or {}
    return evaluation_env_factory(action, n_objects=n_objects, **kwargs,
                                  **interface_kwargs(meta.get("env_kwargs")))


@dataclass
class PolicyEvaluation:
    """Table 7 over several policies: the rows, per-policy episode returns, refused policies."""

    #: ``TABLE_COLUMNS`` + ``learner`` + ``trained_with`` + ``seeds``, one row per (policy,
    #: threshold); ``algorithm`` is ``model_store.method_name``, what actually ran
    table: pd.DataFrame
    #: "<algorithm> <action>" -> discounted return of each episode (Fig. 13's boxes)
    returns: dict[str, list[float]]
    #: "<algorithm> <action>" -> the training seeds the evaluation scenes overlap (not evaluated)
    refused: dict[str, Any]
    #: "<algorithm> <action>" whose episodes came from an evaluation cache
    cached: list[str] = field(default_factory=list)


#: the modules whose code decides an evaluation's outcome (the cache key's code version)
EVALUATION_MODULES: tuple[str, ...] = (
    "h2r_pipeline.robot_imitation.evaluation", "h2r_pipeline.robot_imitation.env",
    "h2r_pipeline.robot_imitation.rewards", "h2r_pipeline.robot_imitation.scene",
    "h2r_pipeline.robot_imitation.robot", "h2r_pipeline.robot_imitation.policy",
    "h2r_pipeline.robot_imitation.normalization", "h2r_pipeline.robot_imitation.observations")
#: where a committed policy keeps the evaluations of it (``<policy>/evaluation/<key>.parquet``)
POLICY_EVALUATION_DIR = "evaluation"


def evaluation_key(policy_sha256: str, n_episodes: int, seed: int, n_objects: int,
                   thresholds_cm: Sequence[float] = (1, 2, 3, 4),
                   hold_steps: int = SUCCESS_HOLD_STEPS) -> str:
    """The name of one evaluation's episodes: the policy's weights, the scenes, the rule and
    the code of the env and the evaluation; any change to them is a new key."""
    from h2r_pipeline.storage.artifacts import cache_key, source_digest

    return cache_key(policy=policy_sha256, episodes=n_episodes, seed=seed, n_objects=n_objects,
                     thresholds=list(thresholds_cm), hold=hold_steps,
                     code=source_digest(*EVALUATION_MODULES))


def cached_rollouts(policy: Any, action: str, n_episodes: int, seed: int, n_objects: int,
                    cache_dirs: Sequence[Path], log: Callable[[str], None] = lambda _m: None
                    ) -> tuple[pd.DataFrame, bool]:
    """The policy's evaluation episodes from the first of ``cache_dirs`` that holds them
    under ``evaluation_key``, else rolled out here and written to the first cache folder
    (atomically). Returns (episodes, from_cache)."""
    key = evaluation_key(policy.sha256, n_episodes, seed, n_objects)
    for d in cache_dirs:
        path = Path(d) / f"{key}.parquet"
        if path.is_file():
            log(f"{policy.algorithm}/{action}: evaluation {key} from {d}")
            return pd.read_parquet(path), True
    episodes = rollout_episodes(policy, policy_env_factory(policy, action, n_objects),
                                n_episodes, seed)
    if cache_dirs:
        from h2r_pipeline.storage.atomic import atomic_write_with

        target = Path(cache_dirs[-1]) / f"{key}.parquet"
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_with(target, lambda p: episodes.to_parquet(p, index=False))
    return episodes, False


def evaluate_policy_cards(cards: pd.DataFrame, n_episodes: int, seed: int,
                          n_objects: int = N_OBJECTS,
                          log: Callable[[str], None] = lambda _msg: None,
                          error: Callable[[str], None] = lambda _msg: None,
                          cache_dir: Path | None = None) -> PolicyEvaluation:
    """Evaluate every policy of ``cards`` (rows with action, algorithm, policy_path,
    policy_sha256) on scenes ``seed .. seed + n_episodes - 1``; a policy whose training seeds
    overlap those scenes (``splits.seed_overlaps``) is refused, not evaluated. With
    ``cache_dir``, an evaluation already made of the same weights on the same scenes with the
    same code (``evaluation_key``; committed beside a policy in its ``evaluation/`` folder, or
    in ``cache_dir``) is read instead of rolled out again."""
    from h2r_pipeline.model_store import method_name, policy_training_seeds, trained_with
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.splits import seed_overlaps

    tables, returns, refused, cached = [], {}, {}, []
    for card in cards.itertuples():
        name = f"{card.algorithm} {card.action}"
        policy = load_policy(card.policy_path)
        overlap = seed_overlaps((seed, seed + n_episodes), policy_training_seeds(policy.meta))
        if overlap:
            refused[name] = overlap
            error(f"{card.algorithm}/{card.action}: not evaluated: {overlap}")
            continue
        dirs = ([Path(card.policy_path) / POLICY_EVALUATION_DIR, cache_dir]
                if cache_dir is not None else [])
        episodes, hit = cached_rollouts(policy, card.action, n_episodes, seed, n_objects,
                                        dirs, log)
        if hit:
            cached.append(name)
        # Table 7 names what ran (``bc+dagger``, ``td3 (from bc)``); ``learner`` keeps the
        # algorithm the policy's slot was trained with (the card's: td3, sac, ...)
        table = threshold_table(episodes, algorithm=method_name(policy.meta),
                                action=card.action, checkpoint_sha256=card.policy_sha256)
        table["learner"] = card.algorithm
        table["trained_with"] = trained_with(policy.meta)
        table["seeds"] = f"{seed}..{seed + n_episodes - 1}"
        tables.append(table)
        returns[name] = list(episodes["discounted_return"])
        at2 = table[table["threshold_cm"] == 2.0]["success_rate"].iloc[0]
        log(f"{card.algorithm}/{card.action}: success at 2 cm {at2:.2f} over {n_episodes} episodes")
    df = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(
        columns=[*TABLE_COLUMNS, "learner", "trained_with", "seeds"])
    return PolicyEvaluation(df, returns, refused, cached)


def table_7(table: pd.DataFrame) -> pd.DataFrame:
    """Success rate per threshold (columns) for each algorithm and action, like Table 7."""
    if not len(table):
        return table
    return table.pivot_table(index=["algorithm", "trained_with", "action", "episodes"],
                             columns="threshold_cm", values="success_rate").reset_index()


def evaluation_figures(result: PolicyEvaluation, out_dir: Path) -> dict[str, Path]:
    """The success-rate bars and return box plots of an evaluation (none when every policy
    was refused)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if not len(result.table):
        return {}
    return {"success_rates": plot_success_rates(result.table, out_dir / "success_rates.png",
                                                "success rate per threshold"),
            "returns_boxplot": plot_return_boxplots(result.returns,
                                                    out_dir / "returns_boxplot.png")}


# ---------------------------------------------------------------------------------------------
# figures (matplotlib Agg, PNG)
# ---------------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> Path:
    out = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(out, buf.getvalue())
    return out


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (the first points average what exists)."""
    v = np.asarray(values, dtype=float)
    if window <= 1 or v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_training_curves(curves: Mapping[str, pd.DataFrame | Sequence[Mapping[str, Any]]],
                         path: str | Path, title: str = "", x: str = "episode",
                         y: str = "return", window: int = 50) -> Path:
    """Average episode return against training episodes per algorithm (like Fig. 12)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, curve in curves.items():
        df = pd.DataFrame(curve)
        if df.empty:
            continue
        ax.plot(df[x], moving_average(df[y], window), label=label, linewidth=1.4)
    ax.set_xlabel("Training episodes" if x == "episode" else x)
    ax.set_ylabel("Average reward")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_return_boxplots(returns: Mapping[str, Sequence[float]], path: str | Path,
                         title: str = "", xlabel: str = "Models") -> Path:
    """Box plots of per-episode returns per algorithm (Fig. 13) or per threshold (Fig. 14)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    labels = list(returns)
    ax.boxplot([np.asarray(returns[k], dtype=float) for k in labels], tick_labels=labels)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("Average reward")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_success_rates(table: pd.DataFrame, path: str | Path, title: str = "") -> Path:
    """Success rate per threshold and action with Wilson intervals (Table 7 as bars)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    groups = list(dict.fromkeys(zip(table["algorithm"], table["action"], strict=True)))
    thresholds = sorted(table["threshold_cm"].unique())
    width = 0.8 / max(1, len(groups))
    for gi, (alg, act) in enumerate(groups):
        sub = table[(table["algorithm"] == alg) & (table["action"] == act)]
        sub = sub.set_index("threshold_cm").reindex(thresholds)
        xs = np.arange(len(thresholds)) + gi * width
        rate = sub["success_rate"].to_numpy() * 100
        err = np.vstack([rate - sub["wilson_low"].to_numpy() * 100,
                         sub["wilson_high"].to_numpy() * 100 - rate])
        ax.bar(xs, rate, width, yerr=err, capsize=3, label=f"{alg} {act}")
    ax.set_xticks(np.arange(len(thresholds)) + width * (len(groups) - 1) / 2)
    ax.set_xticklabels([f"{t:g} cm" for t in thresholds])
    ax.set_ylabel("Success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title)
    ax.legend(fontsize=8)
    out = _save(fig, path)
    plt.close(fig)
    return out
