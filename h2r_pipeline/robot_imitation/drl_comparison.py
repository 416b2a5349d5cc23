"""The DRL comparison of Sec. 4 (Table 7, Figs. 12-14): TD3 against SAC, DDPG, PPO and
Asym-PPO on the four primitives, on equal terms.

A *cell* is one training run: (action, algorithm, prior, seed). Every cell of a profile
(``settings.DRL_COMPARISON_PROFILES``) gets the same env, step budget, seeds and held-out
evaluation scenes (``splits.RL_EVALUATION``). Two priors:

* ``demos``: the same planner demonstrations (``demo_episodes``, the first scenes of
  ``splits.RL_DEMONSTRATIONS``, for every algorithm and seed; collected once and shared) fill
  the replay buffer of TD3, DDPG and SAC, and every algorithm's policy is first
  behaviour-cloned on them with the same number of
  updates (PPO and Asym-PPO: the Gaussian policy's mean; its std then starts at TD3's
  exploration sigma). The cloned policy acts from the first step and the Welford
  statistics are frozen on the demonstrations.
* ``none``: no demonstrations; the off-policy methods act uniformly at random for
  ``learning_starts`` steps, and the Welford statistics freeze at that step.
* ``bc_start`` (tier 2): every algorithm starts from the SAME cloned policy
  (``profile.start_policy``) and learns a residual of at most ``profile.residual_scale`` per
  action on it, reading the observation normalised with the start's frozen statistics
  (``residual_start``); rows are named by what ran, e.g. ``sac (from bc)``.

The algorithms keep their own hyperparameters (TD3: Table 4; DDPG, SAC: the authors' code; PPO:
SB3's), with the profile's shared overrides (updates every 2nd step, PPO rollouts of 1024 steps
in ``quick``). ``td3_paper`` is the paper-faithful TD3 apart from the protocol: Table 4 unchanged
(10k random steps, an update every step), no demonstrations, trained longer
(``paper_td3_steps``).

``run_cell`` trains and evaluates one cell, or reuses its stored result (this data root's run
store, then the committed ``data/drl_comparison``); ``comparison_table`` and
``learning_curves`` aggregate cells; ``python -m h2r_pipeline.robot_imitation.drl_comparison``
runs a whole profile in parallel worker processes and commits its results.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

# ALGORITHMS: the five algorithms of the comparison, under the one protocol
from h2r_pipeline.robot_imitation.rl_configs import (
    ALGORITHMS,
    PPOConfig,
    SACConfig,
    TD3Config,
    config_to_dict,
    default_config,
)
from h2r_pipeline.settings import DRL_COMPARISON_PROFILES, N_OBJECTS, DRLComparisonProfile
from h2r_pipeline.splits import RL_EVALUATION
from h2r_pipeline.storage.artifacts import cache_key
from h2r_pipeline.storage.atomic import atomic_write_bytes, atomic_write_text, atomic_write_with
from h2r_pipeline.vocabulary import PRIMITIVES

#: the paper-faithful TD3 (Table 4 unchanged), trained longer, beside the protocol's five
PAPER_TD3 = "td3_paper"
#: tier 2's prior: every algorithm fine-tuned from the same cloned start (``residual_start``)
START_PRIOR = "bc_start"
PRIORS: tuple[str, ...] = ("demos", "none", "bc_start")
#: training seeds of every profile (the partitions of the ``drl_comparison`` asset)
SEEDS: tuple[int, ...] = (0, 1, 2)
#: rolling window (training episodes) of the "steps to 90% success" figure
SUCCESS_WINDOW = 20
RESULT_FILE = "result.json"
CELL_FILES = ("table.parquet", "episodes.parquet", "curve.csv", RESULT_FILE)


@dataclass(frozen=True)
class Cell:
    """One training run of the comparison."""

    action: str
    algorithm: str
    prior: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algorithm}-{self.prior}-s{self.seed}"

    @property
    def sb3_algorithm(self) -> str:
        """The algorithm ``training.train_policy`` runs (``td3_paper`` is TD3)."""
        return "td3" if self.algorithm == PAPER_TD3 else self.algorithm


def partition_runs() -> list[str]:
    """The ``algorithm-s<seed>`` keys of the asset's second partition dimension."""
    return [f"{a}-s{s}" for a in (*ALGORITHMS, PAPER_TD3) for s in SEEDS]


def algorithm_slot(name: str) -> str:
    """The algorithm (the partitions' ``<algorithm>-s<seed>`` part) of a row named by what
    ran: ``sac (from bc)`` is a ``sac`` run that started from a cloned actor."""
    slot = name.split(" (from ", 1)[0]
    if slot not in (*ALGORITHMS, PAPER_TD3):
        raise ValueError(f"row algorithm {name!r}: not one of {', '.join((*ALGORITHMS, PAPER_TD3))}"
                         " (optionally followed by ' (from <start>)')")
    return slot


def cells_of_partition(action: str, run: str, profile: DRLComparisonProfile) -> list[Cell]:
    """The cells one partition trains: both priors of a protocol algorithm; the paper TD3
    without demonstrations, on the actions and first seed the profile runs it on."""
    algorithm, _, seed_part = run.rpartition("-s")
    if algorithm not in (*ALGORITHMS, PAPER_TD3) or not seed_part.isdigit():
        raise ValueError(f"partition {run!r}: expected <algorithm>-s<seed> with an algorithm of "
                         f"{', '.join((*ALGORITHMS, PAPER_TD3))}")
    if action not in PRIMITIVES:
        raise ValueError(f"unknown action {action!r}; expected one of {', '.join(PRIMITIVES)}")
    seed = int(seed_part)
    if profile.actions is not None and action not in profile.actions:
        return []
    if algorithm == PAPER_TD3:
        runs = profile.paper_td3_steps.get(action, 0) > 0 and seed == profile.seeds[0]
        return [Cell(action, algorithm, "none", seed)] if runs else []
    if seed not in profile.seeds:
        return []
    return [Cell(action, algorithm, prior, seed) for prior in profile.priors]


def profile_family(name: str) -> list[str]:
    """A profile and the profiles it includes (quick: its tier 1), which the assets run and
    pool together."""
    return [name, *comparison_profile(name).includes]


def partition_cells(action: str, run: str, profile_name: str) -> list[tuple[str, Cell]]:
    """(profile, cell) of every cell one asset partition trains, over the profile's family."""
    return [(name, c) for name in profile_family(profile_name)
            for c in cells_of_partition(action, run, comparison_profile(name))]


def profile_cells(profile: DRLComparisonProfile,
                  actions: Sequence[str] = PRIMITIVES) -> list[Cell]:
    """Every cell of a profile: the paper TD3's first (the longest runs), then seed by seed,
    the demonstration prior before the other, so that a partial run has whole seeds."""
    cells = [c for a in actions for c in cells_of_partition(a, f"{PAPER_TD3}-s{profile.seeds[0]}",
                                                            profile)]
    for seed in profile.seeds:
        for prior in profile.priors:
            cells += [c for a in actions for alg in ALGORITHMS
                      for c in cells_of_partition(a, f"{alg}-s{seed}", profile)
                      if c.prior == prior]
    return cells


def comparison_profile(name: str) -> DRLComparisonProfile:
    if name not in DRL_COMPARISON_PROFILES:
        raise ValueError(f"unknown DRL comparison profile {name!r}; expected one of "
                         f"{', '.join(DRL_COMPARISON_PROFILES)}")
    return DRL_COMPARISON_PROFILES[name]


def cell_steps(cell: Cell, profile: DRLComparisonProfile) -> int:
    if cell.algorithm == PAPER_TD3:
        return int(profile.paper_td3_steps[cell.action])
    return profile.steps


def cell_config(cell: Cell, profile: DRLComparisonProfile) -> Any:
    """The training configuration of ``cell`` under ``profile``'s protocol."""
    if cell.algorithm == PAPER_TD3:
        return TD3Config.paper(name="paper", **dict(profile.common))
    cfg = default_config(cell.algorithm, "paper")
    overrides: dict[str, Any] = dict(profile.common)
    off_policy = isinstance(cfg, (TD3Config, SACConfig))
    overrides.update(profile.off_policy if off_policy else profile.on_policy)
    if cell.prior == "demos":
        # the same demonstrations for every algorithm and seed (demo_seed 0)
        overrides.update(demo_episodes=profile.demo_episodes, bc_updates=profile.bc_updates,
                         demo_seed=0, freeze_normalizer_after=0)
        if off_policy:
            overrides["learning_starts"] = 0
    else:
        overrides["freeze_normalizer_after"] = profile.learning_starts
        if off_policy:
            overrides["learning_starts"] = profile.learning_starts
    if isinstance(cfg, TD3Config):
        overrides["random_steps"] = None  # random actions only until learning starts
    overrides.update(profile.by_algorithm.get(cell.algorithm, {}))
    assert isinstance(cfg, (TD3Config, SACConfig, PPOConfig))
    out = replace(cfg, name=f"comparison-{cell.prior}", **overrides)
    if cell.prior == START_PRIOR:
        from h2r_pipeline.robot_imitation.residual_start import learner_config

        return learner_config(out)
    return out


def start_policy_dir(cell: Cell, profile: DRLComparisonProfile) -> Path:
    """The cloned policy a tier-2 cell starts from (``profile.start_policy``)."""
    if cell.prior != START_PRIOR or not profile.start_policy or profile.residual_scale <= 0:
        raise ValueError(f"{cell.action}/{cell.name}: prior {START_PRIOR!r} needs a profile "
                         "with start_policy and a positive residual_scale")
    path = Path(profile.start_policy.format(action=cell.action))
    if not path.is_absolute():
        path = Path(__file__).resolve().parents[2] / path
    if not (path / "policy.json").is_file():
        raise FileNotFoundError(f"{path}: no policy to start {cell.action}/{cell.name} from")
    return path


def _start_key(cell: Cell, profile: DRLComparisonProfile) -> dict[str, Any]:
    """What a tier-2 cell's result depends on besides its config: the start's weights and
    the residual scale (empty for the other priors: their keys stay as they were)."""
    if cell.prior != START_PRIOR:
        return {}
    meta = json.loads((start_policy_dir(cell, profile) / "policy.json").read_text())
    return {"start": {"sha256": meta.get("sha256"), "residual_scale": profile.residual_scale}}


#: configuration fields added after the comparison's cells were run, at the values every
#: cell has (no fine-tuning from a policy): left out of the key, so stored cells stay valid
_UNUSED_BY_CELLS: dict[str, Any] = {"init_policy": None, "residual_scale": 0.0,
                                    "critic_layer_norm": False, "residual_l2": 0.0,
                                    "residual_q_filter": False, "expert": "planner"}


def cell_key(cell: Cell, profile: DRLComparisonProfile, n_objects: int = N_OBJECTS) -> str:
    """What a cell's result depends on: its configuration, steps, seed and evaluation."""
    config = {k: v for k, v in config_to_dict(cell_config(cell, profile)).items()
              if not (k in _UNUSED_BY_CELLS and v == _UNUSED_BY_CELLS[k])}
    # the paper env's cells keep their keys (no env field); a variant's name its options
    env = ({} if profile.env_variant == "paper"
           else {"env": {"variant": profile.env_variant, **training_env_kwargs(profile)}})
    return cache_key(cell=cell.name, action=cell.action, config=config,
                     steps=cell_steps(cell, profile), episodes=profile.evaluation_episodes,
                     eval_seed=RL_EVALUATION.start, n_objects=n_objects, **env,
                     **_start_key(cell, profile))


def training_env_kwargs(profile: DRLComparisonProfile) -> dict[str, Any]:
    """The env options of the profile's training env (``env.ENV_VARIANTS``)."""
    from h2r_pipeline.robot_imitation.env import ENV_VARIANTS

    if profile.env_variant not in ENV_VARIANTS:
        raise ValueError(f"env_variant {profile.env_variant!r}: expected one of "
                         f"{', '.join(ENV_VARIANTS)}")
    return dict(ENV_VARIANTS[profile.env_variant])


@dataclass
class CellResult:
    """A trained and evaluated cell: Table-7 rows, evaluation episodes, training curve."""

    cell: Cell
    #: ``evaluation.TABLE_COLUMNS`` rows, one per threshold 1-4 cm
    table: pd.DataFrame
    #: one row per held-out evaluation episode (``evaluation.rollout_episodes``)
    episodes: pd.DataFrame
    #: one row per training episode (``training_curve``)
    curve: pd.DataFrame
    #: steps, seconds, policy hash, trained_with, key, source
    meta: dict[str, Any]
    directory: Path


class CellNotAvailable(RuntimeError):
    """A cell has no stored result and training it was not allowed."""


def cell_dir(root: Path, profile_name: str, cell: Cell) -> Path:
    return Path(root) / profile_name / cell.action / cell.name


def load_cell(directory: Path, cell: Cell, key: str, source: str) -> CellResult | None:
    """The stored result in ``directory`` when it is complete and made from ``key``."""
    meta_path = directory / RESULT_FILE
    if not meta_path.is_file() or not all((directory / f).is_file() for f in CELL_FILES):
        return None
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if meta.get("key") != key:
        return None
    return CellResult(cell, pd.read_parquet(directory / "table.parquet"),
                      pd.read_parquet(directory / "episodes.parquet"),
                      pd.read_csv(directory / "curve.csv"), {**meta, "source": source},
                      directory)


def first_success_step(curve: pd.DataFrame, rate: float = 0.9,
                       window: int = SUCCESS_WINDOW) -> tuple[float, float]:
    """(steps, seconds) at which the rolling success of ``window`` training episodes first
    reaches ``rate`` (NaN when it never does)."""
    if len(curve) < window:
        return math.nan, math.nan
    rolling = curve["is_success"].astype(float).rolling(window).mean().to_numpy()
    hits = np.flatnonzero(rolling >= rate)
    if not hits.size:
        return math.nan, math.nan
    row = curve.iloc[int(hits[0])]
    return float(row["steps"]), float(row["seconds"])


def run_cell(cell: Cell, profile_name: str, run_root: Path, *,
             committed_root: Path | None = None, allow_training: bool = True,
             n_objects: int = N_OBJECTS, log: Callable[[str], None] = print,
             progress: Callable[[dict[str, Any]], None] | None = None) -> CellResult:
    """Train and evaluate ``cell`` (resuming from its checkpoints), or reuse its stored result.

    Looks in ``run_root`` (this data root's runs), then ``committed_root``; trains into
    ``run_root/<profile>/<action>/<cell>/train-<key>`` only with ``allow_training``. The result
    files are written atomically, ``result.json`` last, so a killed run leaves none of them
    claiming completeness.
    """
    profile = comparison_profile(profile_name)
    key = cell_key(cell, profile, n_objects)
    out = cell_dir(run_root, profile_name, cell)
    for directory, source in ((out, "run store"),
                              *(((cell_dir(committed_root, profile_name, cell), "committed"),)
                                if committed_root is not None else ())):
        if (hit := load_cell(directory, cell, key, source)) is not None:
            return hit
    if not allow_training:
        raise CellNotAvailable(f"{cell.action}/{cell.name} ({profile_name}): no stored result "
                               f"in {out} or the committed results, and training is not allowed")
    return _train_and_evaluate(cell, profile_name, profile, key, out, n_objects, log, progress)


def _train_and_evaluate(cell: Cell, profile_name: str, profile: DRLComparisonProfile, key: str,
                        out: Path, n_objects: int, log: Callable[[str], None],
                        progress: Callable[[dict[str, Any]], None] | None) -> CellResult:
    from h2r_pipeline.model_store import policy_training_seeds, trained_with
    from h2r_pipeline.robot_imitation.env import interface_kwargs
    from h2r_pipeline.robot_imitation.evaluation import (
        evaluate_policy_thresholds,
        evaluation_env_factory,
    )
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.robot_imitation.training import train_policy
    from h2r_pipeline.splits import seed_overlaps

    steps = cell_steps(cell, profile)
    log(f"{cell.action}/{cell.name}: training {steps} steps ({profile_name})")
    # the checkpoints of a run are kept under its key: a changed protocol never resumes them
    env_kwargs = {"n_objects": n_objects, **training_env_kwargs(profile)}
    if cell.prior == START_PRIOR:
        from h2r_pipeline.robot_imitation.residual_start import train_from_start

        trained, policy_path = train_from_start(
            cell.action, cell.sb3_algorithm, cell_config(cell, profile), out / f"train-{key}",
            start=start_policy_dir(cell, profile), scale=profile.residual_scale,
            seed=cell.seed, total_steps=steps, env_kwargs=env_kwargs, progress=progress)
    else:
        trained = train_policy(cell.action, cell.sb3_algorithm, cell_config(cell, profile),
                               out / f"train-{key}", seed=cell.seed, total_steps=steps,
                               progress=progress, env_kwargs=env_kwargs,
                               demo_cache=out.parent.parent / "demonstrations")
        policy_path = trained.policy_path
    policy = load_policy(policy_path)
    n, first = profile.evaluation_episodes, RL_EVALUATION.start
    if overlap := seed_overlaps((first, first + n), policy_training_seeds(policy.meta)):
        raise RuntimeError(f"{cell.action}/{cell.name}: evaluation scenes overlap its training "
                           f"seeds {overlap}")
    t0 = time.perf_counter()
    table, episodes = evaluate_policy_thresholds(
        policy, evaluation_env_factory(cell.action, n_objects=n_objects,
                                       **interface_kwargs(policy.meta.get("env_kwargs"))),
        n_episodes=n,
        seed=first, algorithm=policy.algorithm if cell.prior == START_PRIOR else cell.algorithm,
        action=cell.action, return_episodes=True)
    curve = pd.read_csv(trained.curve_path)
    to90 = first_success_step(curve)
    meta = {"key": key, "profile": profile_name, "action": cell.action,
            "algorithm": cell.algorithm, "prior": cell.prior, "seed": cell.seed,
            "env_variant": profile.env_variant, "steps": trained.steps, "episodes": trained.episodes,
            "train_seconds": round(trained.seconds, 1),
            "eval_seconds": round(time.perf_counter() - t0, 1),
            "steps_to_90": to90[0], "seconds_to_90": to90[1],
            "policy_sha256": policy.sha256,
            "trained_with": policy.meta.get("trained_with") or trained_with(policy.meta),
            "evaluation_seeds": f"{first}..{first + n - 1}", "config": trained.config}
    if cell.prior == START_PRIOR:  # the row's name says what ran: "sac (from bc)"
        meta.update(method=policy.algorithm, start_policy=policy.meta["init_policy"])
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_with(out / "table.parquet", lambda p: table.to_parquet(p, index=False))
    atomic_write_with(out / "episodes.parquet", lambda p: episodes.to_parquet(p, index=False))
    atomic_write_bytes(out / "curve.csv", Path(trained.curve_path).read_bytes())
    atomic_write_text(out / RESULT_FILE, json.dumps(meta, indent=1, default=str))
    at2 = float(table.loc[table["threshold_cm"] == 2.0, "success_rate"].iloc[0])
    log(f"{cell.action}/{cell.name}: {trained.steps} steps in {trained.seconds:.0f} s, "
        f"success at 2 cm {at2:.2f} over {n} held-out episodes")
    return CellResult(cell, table, episodes, curve, {**meta, "source": "trained"}, out)


# ---------------------------------------------------------------------------------------------
# aggregation
# ---------------------------------------------------------------------------------------------
RESULT_COLUMNS: tuple[str, ...] = (
    "action", "algorithm", "prior", "env_variant", "seed", "threshold_cm", "success_rate", "wilson_low",
    "wilson_high", "single_step_success_rate", "avg_discounted_return", "mean_episode_length",
    "episodes", "steps", "train_seconds", "steps_to_90", "seconds_to_90",
    "final_return_median", "policy_sha256", "trained_with", "source", "cell_dir")


def cell_rows(result: CellResult) -> pd.DataFrame:
    """The cell's Table-7 rows with what it cost and where it came from."""
    m = result.meta
    df = result.table.copy()
    df["prior"] = result.cell.prior
    df["seed"] = result.cell.seed
    df["algorithm"] = m.get("method") or result.cell.algorithm
    df["env_variant"] = m.get("env_variant", "paper")
    for col in ("steps", "train_seconds", "steps_to_90", "seconds_to_90", "policy_sha256",
                "trained_with", "source"):
        df[col] = m.get(col)
    df["final_return_median"] = float(result.episodes["discounted_return"].median())
    df["cell_dir"] = str(result.directory)
    for col in ("steps_to_90", "seconds_to_90"):
        df[col] = pd.to_numeric(df[col], errors="coerce")
    return df[list(RESULT_COLUMNS)]


def comparison_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Table 7 on equal terms: per (env variant, action, algorithm, prior, threshold) the
    success pooled
    over seeds and episodes with its 95% Wilson interval, the per-seed mean and spread, the
    average discounted return, the median of the final returns, the wall-clock per run and
    the steps to 90% training success (median over the seeds that reached it)."""
    from h2r_pipeline.robot_imitation.evaluation import wilson_interval

    out = []
    rows = _with_variant(rows)
    for (variant, action, algorithm, prior, t), g in rows.groupby(
            ["env_variant", "action", "algorithm", "prior", "threshold_cm"], sort=True):
        k = int(round(float((g["success_rate"] * g["episodes"]).sum())))
        n = int(g["episodes"].sum())
        lo, hi = wilson_interval(k, n)
        reached = g["steps_to_90"].dropna()
        out.append({
            "env_variant": variant, "action": action, "algorithm": algorithm, "prior": prior,
            "threshold_cm": t,
            "seeds": int(g["seed"].nunique()), "episodes": n,
            "success_rate": k / n if n else math.nan, "wilson_low": lo, "wilson_high": hi,
            "success_seed_mean": float(g["success_rate"].mean()),
            "success_seed_std": float(g["success_rate"].std(ddof=0)),
            "avg_discounted_return": float(g["avg_discounted_return"].mean()),
            "final_return_median": float(g["final_return_median"].median()),
            "steps": int(g["steps"].max()),
            "train_seconds_mean": float(g["train_seconds"].mean()),
            "seeds_reaching_90": int(len(reached)),
            "steps_to_90_median": float(reached.median()) if len(reached) else math.nan})
    return pd.DataFrame(out)


def _with_variant(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with an ``env_variant`` column ("paper" where rows predate it)."""
    if "env_variant" not in df.columns:
        return df.assign(env_variant="paper")
    return df.assign(env_variant=df["env_variant"].fillna("paper"))


def learning_curves(results: Iterable[CellResult]) -> pd.DataFrame:
    """Every training episode of every cell, labelled with its cell (Fig. 12's data)."""
    frames = []
    for r in results:
        c = r.curve[["episode", "steps", "seconds", "return", "discounted_return", "length",
                     "is_success"]].copy()
        c.insert(0, "seed", r.cell.seed)
        c.insert(0, "env_variant", r.meta.get("env_variant", "paper"))
        c.insert(0, "prior", r.cell.prior)
        c.insert(0, "algorithm", r.meta.get("method") or r.cell.algorithm)
        c.insert(0, "action", r.cell.action)
        frames.append(c)
    if not frames:
        return pd.DataFrame(columns=["action", "algorithm", "prior", "env_variant", "seed",
                                     "episode", "steps",
                                     "seconds", "return", "discounted_return", "length",
                                     "is_success"])
    return pd.concat(frames, ignore_index=True)


def results_of(rows: pd.DataFrame) -> list[CellResult]:
    """The stored results behind comparison rows (``cell_rows``), read from their folders."""
    out = []
    keys = ["action", "algorithm", "prior", "seed", "cell_dir", "source"]
    for (action, algorithm, prior, seed, directory, source), _ in rows.groupby(keys):
        d = Path(directory)
        try:
            key = json.loads((d / RESULT_FILE).read_text())["key"]
        except (OSError, KeyError, json.JSONDecodeError) as e:
            raise FileNotFoundError(f"{d}: no readable {RESULT_FILE} ({e})") from e
        result = load_cell(d, Cell(action, algorithm, prior, int(seed)), key, str(source))
        if result is None:
            raise FileNotFoundError(f"{d}: the comparison cell's result files are incomplete")
        out.append(result)
    return out


def pooled_episodes(results: Iterable[CellResult]) -> pd.DataFrame:
    """The held-out evaluation episodes of every cell, labelled with their cell."""
    frames = [r.episodes.assign(action=r.cell.action,
                                algorithm=r.meta.get("method") or r.cell.algorithm,
                                prior=r.cell.prior, seed=r.cell.seed,
                                env_variant=r.meta.get("env_variant", "paper"))
              for r in results]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["action", "algorithm", "prior", "env_variant", "seed", "discounted_return"])


def best_algorithms(table: pd.DataFrame, threshold_cm: float = 2.0) -> pd.DataFrame:
    """Per (env variant, action, prior): the algorithm with the highest pooled success at the
    threshold (ties: the higher average return), the runner-up, the margin between them and
    whether their Wilson intervals overlap."""
    rows = []
    at = _with_variant(table[table["threshold_cm"] == threshold_cm])
    for (variant, action, prior), g in at.groupby(["env_variant", "action", "prior"]):
        g = g.sort_values(["success_rate", "avg_discounted_return"], ascending=False)
        first, second = g.iloc[0], g.iloc[1] if len(g) > 1 else None
        rows.append({"env_variant": variant, "action": action, "prior": prior,
                     "best": first["algorithm"],
                     "best_success": first["success_rate"],
                     "runner_up": None if second is None else second["algorithm"],
                     "runner_up_success": math.nan if second is None else second["success_rate"],
                     "margin": math.nan if second is None
                     else first["success_rate"] - second["success_rate"],
                     "intervals_overlap": None if second is None
                     else bool(second["wilson_high"] >= first["wilson_low"])})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------
# a whole profile from the command line
# ---------------------------------------------------------------------------------------------
def _worker(args: tuple[Cell, str, str, int]) -> tuple[str, str]:
    import torch
    from filelock import FileLock, Timeout

    cell, profile_name, run_root, n_objects = args
    torch.set_num_threads(1)
    out = cell_dir(Path(run_root), profile_name, cell)
    out.mkdir(parents=True, exist_ok=True)
    try:
        # another launcher on the same run store trains this cell: leave it to that one
        with FileLock(str(out / ".training.lock"), timeout=0):
            r = run_cell(cell, profile_name, Path(run_root), n_objects=n_objects,
                         log=lambda m: print(m, flush=True))
        return cell.name, f"{cell.action}: {r.meta['source']}"
    except Timeout:
        return cell.name, f"{cell.action}: busy (another launcher is training it)"
    except Exception as e:  # noqa: BLE001 - one failed cell does not stop the others
        return cell.name, f"{cell.action}: FAILED {type(e).__name__}: {e}"


def run_profile(profile_name: str, run_root: Path, workers: int = 2,
                actions: Sequence[str] = PRIMITIVES, n_objects: int = N_OBJECTS) -> list[str]:
    """Every cell of a profile in ``workers`` processes (each resumes or reuses its cell)."""
    import multiprocessing

    cells = profile_cells(comparison_profile(profile_name), actions)
    jobs = [(c, profile_name, str(run_root), n_objects) for c in cells]
    lines = []
    with multiprocessing.get_context("spawn").Pool(workers, maxtasksperchild=4) as pool:
        for i, (name, status) in enumerate(pool.imap_unordered(_worker, jobs), 1):
            lines.append(f"{name} {status}")
            print(f"[{i}/{len(jobs)}] {name} {status}", flush=True)
        pool.close()  # workers exit on their own: terminate() at the end of the with block
        pool.join()  # would hang on workers that inherited an ignored SIGTERM
    return lines


def commit_results(run_root: Path, committed_root: Path, profile_name: str) -> int:
    """Copy every complete cell result of a profile (not its checkpoints) into the committed
    store; returns the number of cells copied."""
    n = 0
    for result in sorted((Path(run_root) / profile_name).glob(f"*/*/{RESULT_FILE}")):
        src = result.parent
        if not all((src / f).is_file() for f in CELL_FILES):
            continue
        dst = Path(committed_root) / src.relative_to(run_root)
        dst.mkdir(parents=True, exist_ok=True)
        for f in CELL_FILES:  # result.json last: a cell is complete once it is there
            atomic_write_bytes(dst / f, (src / f).read_bytes())
        n += 1
    return n


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=("run", "commit", "list"))
    ap.add_argument("--profile", default="quick", choices=list(DRL_COMPARISON_PROFILES))
    ap.add_argument("--run-root", type=Path, default=None,
                    help="run store (default: the data root's artifacts/drl_comparison)")
    ap.add_argument("--committed", type=Path, default=None,
                    help="committed store for 'commit' (default: data/drl_comparison)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--actions", nargs="*", default=list(PRIMITIVES))
    args = ap.parse_args(argv)
    from h2r_pipeline.settings import DataPaths

    paths = DataPaths.default()
    run_root = args.run_root or paths.artifact_dir("drl_comparison")
    if args.command == "list":
        for c in profile_cells(comparison_profile(args.profile), args.actions):
            print(c.action, c.name, cell_steps(c, comparison_profile(args.profile)))
        return 0
    if args.command == "commit":
        committed = args.committed or Path(__file__).resolve().parents[2] / "data" / "drl_comparison"
        print(f"committed {commit_results(run_root, committed, args.profile)} cells to {committed}")
        return 0
    lines = run_profile(args.profile, run_root, args.workers, args.actions)
    return 1 if any("FAILED" in line for line in lines) else 0


if __name__ == "__main__":
    sys.exit(main())
