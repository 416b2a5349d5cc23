"""Figures of the DRL comparison (Figs. 12-14 and Table 7 as plots), from its tables.

* ``learning_curve_figure``: episode return against training steps or episodes, one panel per
  action, the mean over seeds with the seeds' range shaded (Fig. 12);
* ``final_return_figure``: box plots of the held-out episodes' discounted returns per
  algorithm (Fig. 13);
* ``threshold_figure``: average discounted return, or pooled success with its Wilson interval,
  against the success threshold 1-4 cm (Fig. 14, Table 7);
* ``paper_td3_figure``: the paper-faithful TD3's long run beside the protocol's TD3;
* ``stage_success_figure``: success on the same seeded scenes after each training stage, one
  line per run (runs of different algorithms compared stage by stage).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from h2r_pipeline.robot_imitation.evaluation import _pyplot, _save, moving_average
from h2r_pipeline.vocabulary import PRIMITIVES

#: one colour per algorithm, the same in every figure
COLOURS: Mapping[str, str] = {"td3": "tab:red", "sac": "tab:blue", "ddpg": "tab:green",
                              "ppo": "tab:orange", "asym_ppo": "tab:purple",
                              "td3_paper": "tab:brown"}
#: colours for algorithms ``COLOURS`` does not name (a policy's own name, e.g. ``bc+dagger``)
_SPARE = ("tab:cyan", "tab:olive", "tab:pink", "tab:gray", "black", "gold")
#: figure width in inches: saved at 110 dpi (tight), a figure is about 350 px wide and fits
#: the ~360 px an asset page shows whole at a 1280 px window (``visualization.CELL_WIDTH``)
FIG_WIDTH = 3.3


def colour_of(algorithm: str, others: Sequence[str] = ()) -> str:
    """The algorithm's colour: ``COLOURS``'s, else a spare one by its rank among ``others``
    (so that two unnamed algorithms of one figure never share a colour)."""
    if algorithm in COLOURS:
        return COLOURS[algorithm]
    rest = sorted(a for a in set(others) | {algorithm} if a not in COLOURS)
    return _SPARE[rest.index(algorithm) % len(_SPARE)]


def binned_curve(curve: pd.DataFrame, x: str, edges: np.ndarray,
                 y: str = "return") -> np.ndarray:
    """Mean ``y`` of the episodes ending in each bin of ``x`` (NaN for an empty bin)."""
    idx = np.digitize(curve[x].to_numpy(), edges[1:-1])
    values = curve[y].to_numpy(dtype=float)
    out = np.full(len(edges) - 1, np.nan)
    for b in range(len(out)):
        sel = values[idx == b]
        if sel.size:
            out[b] = sel.mean()
    return out


def seed_band(curves: pd.DataFrame, x: str, bins: int = 20,
              y: str = "return") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(bin centres, mean over seeds, min, max) of the per-seed binned curves."""
    edges = np.linspace(0.0, float(curves[x].max()), bins + 1)
    per_seed = np.vstack([binned_curve(g, x, edges, y) for _, g in curves.groupby("seed")])
    with warnings.catch_warnings():  # a bin no seed has an episode in is NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        return ((edges[:-1] + edges[1:]) / 2, np.nanmean(per_seed, axis=0),
                np.nanmin(per_seed, axis=0), np.nanmax(per_seed, axis=0))


#: short tags of the env variants in figure keys and file names (keys stay narrow)
VARIANT_TAGS: dict[str, str] = {"learnable": "learn", "learnable_cartesian": "cart",
                                "learnable_cartesian_measured": "cartm"}


def _panels(actions: Sequence[str]):
    """One panel per action, stacked (a 2x2 grid does not fit an asset page's cell)."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(actions), 1, figsize=(FIG_WIDTH, 2.3 * len(actions) + 1.2),
                             squeeze=False)
    return plt, fig, {a: axes.flat[i] for i, a in enumerate(actions)}


def _finish(plt, fig, axes, title: str, path: Path) -> Path:
    """Title, one legend of every algorithm any panel shows (below the panels, outside the
    axes, so it covers no data), and the PNG."""
    seen: dict[str, object] = {}
    for ax in axes.values():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    fig.suptitle(title, fontsize=10, wrap=True)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="upper center", ncol=min(2, len(seen)),
                   fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))
    out = _save(fig, path)
    plt.close(fig)
    return out


def learning_curve_figure(curves: pd.DataFrame, prior: str, path: Path, x: str = "steps",
                          algorithms: Sequence[str] | None = None,
                          actions: Sequence[str] = PRIMITIVES, setting: str = "") -> Path:
    """Fig. 12: return against ``x`` ("steps" or "episode") per action, one line per
    algorithm (mean over seeds, range shaded), for one prior (``setting``: the env, when
    not the paper's, for the title)."""
    plt, fig, axes = _panels(actions)
    sub = curves[curves["prior"] == prior]
    for action, ax in axes.items():
        names = list(algorithms or sorted(sub["algorithm"].unique()))
        for alg in names:
            g = sub[(sub["action"] == action) & (sub["algorithm"] == alg)]
            if g.empty:
                continue
            centres, mean, lo, hi = seed_band(g, x)
            colour = colour_of(alg, names)
            ax.plot(centres, mean, label=alg, color=colour, linewidth=1.4)
            ax.fill_between(centres, lo, hi, color=colour, alpha=0.15)
        ax.set_title(action)
        ax.set_xlabel("training steps" if x == "steps" else "training episodes")
        ax.set_ylabel("episode return")
        ax.grid(alpha=0.3)
    return _finish(plt, fig, axes, f"Learning curves, prior: {prior}{setting}\n(mean over seeds, "
                   "range shaded)", path)


def final_return_figure(episodes: pd.DataFrame, prior: str, path: Path,
                        actions: Sequence[str] = PRIMITIVES, setting: str = "") -> Path:
    """Fig. 13: box plots of the held-out discounted returns per algorithm and action
    (``episodes`` has action, algorithm, prior and discounted_return, all seeds pooled)."""
    plt, fig, axes = _panels(actions)
    sub = episodes[episodes["prior"] == prior]
    for action, ax in axes.items():
        g = sub[sub["action"] == action]
        algs = sorted(g["algorithm"].unique())
        if algs:
            # horizontal boxes: the algorithms' names read on the y axis, never overlapping
            ax.boxplot([g.loc[g["algorithm"] == a, "discounted_return"].to_numpy() for a in algs],
                       tick_labels=algs, orientation="horizontal")
        ax.set_title(action)
        ax.set_xlabel("discounted return")
        ax.grid(alpha=0.3, axis="x")
    return _finish(plt, fig, axes, f"Final returns on held-out scenes,\nprior: {prior}{setting}",
                   path)


def threshold_figure(table: pd.DataFrame, prior: str, path: Path,
                     value: str = "avg_discounted_return", actions: Sequence[str] = PRIMITIVES,
                     setting: str = "") -> Path:
    """Fig. 14 (``value`` = average discounted return) or Table 7 (``success_rate``, with its
    Wilson interval) against the threshold, per action and algorithm."""
    plt, fig, axes = _panels(actions)
    sub = table[table["prior"] == prior]
    names = sorted(map(str, sub["algorithm"].unique()))
    for action, ax in axes.items():
        for alg, g in sub[sub["action"] == action].groupby("algorithm"):
            g = g.sort_values("threshold_cm")
            y = g[value].to_numpy(dtype=float)
            colour = colour_of(str(alg), names)
            if value == "success_rate":
                err = np.vstack([y - g["wilson_low"].to_numpy(), g["wilson_high"].to_numpy() - y])
                ax.errorbar(g["threshold_cm"], y * 100, yerr=err * 100, label=alg, capsize=3,
                            color=colour, marker="o")
            else:
                ax.plot(g["threshold_cm"], y, label=alg, color=colour, marker="o")
        ax.set_title(action)
        ax.set_xlabel("success threshold (cm)")
        ax.set_ylabel("success (%)" if value == "success_rate" else "average discounted return")
        ax.grid(alpha=0.3)
    what = "Success (Wilson 95%)" if value == "success_rate" else "Average return"
    return _finish(plt, fig, axes, f"{what} against the threshold,\nprior: {prior}{setting}",
                   path)


def paper_td3_figure(curves: pd.DataFrame, path: Path, window: int = 100) -> Path | None:
    """The paper-faithful TD3's long run (moving average of ``window`` episodes: return and
    training success) with the protocol's TD3 without demonstrations beside it."""
    paper = curves[curves["algorithm"] == "td3_paper"]
    if paper.empty:
        return None
    plt = _pyplot()
    actions = sorted(paper["action"].unique())
    fig, axes = plt.subplots(2 * len(actions), 1, figsize=(FIG_WIDTH, 3.0 * len(actions) + 1.0),
                             squeeze=False)
    for i, action in enumerate(actions):
        ax_r, ax_s = axes[2 * i, 0], axes[2 * i + 1, 0]
        for alg, label in (("td3_paper", "TD3, Table 4 (paper)"), ("td3", "TD3, protocol")):
            g = curves[(curves["algorithm"] == alg) & (curves["action"] == action)
                       & (curves["prior"] == "none")]
            for seed, gs in g.groupby("seed"):
                gs = gs.sort_values("steps")
                kw = {"color": COLOURS[alg], "linewidth": 1.2,
                      "label": label if seed == g["seed"].min() else None}
                ax_r.plot(gs["steps"], moving_average(gs["return"], window), **kw)
                ax_s.plot(gs["steps"], moving_average(gs["is_success"].astype(float), window)
                          * 100, **kw)
        ax_r.set_title(f"{action}: episode return")
        ax_s.set_title(f"{action}: training success (%)")
        for ax in (ax_r, ax_s):
            ax.set_xlabel("training steps")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:  # below the panels: outside every axes
        fig.legend(handles, labels, loc="upper center", ncol=2, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
    out = _save(fig, path)
    plt.close(fig)
    return out


def comparison_figures(table: pd.DataFrame, curves: pd.DataFrame, episodes: pd.DataFrame,
                       out_dir: Path) -> dict[str, Path]:
    """Every figure of the comparison, by name (the asset page shows each)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Path] = {}

    def variant(df: pd.DataFrame) -> pd.Series:
        col = df["env_variant"] if "env_variant" in df.columns else None
        return (pd.Series("paper", index=df.index) if col is None else col.fillna("paper"))

    for env_variant in sorted(set(variant(table))):
        tab = table[variant(table) == env_variant]
        cur, eps = curves[variant(curves) == env_variant], episodes[variant(episodes) == env_variant]
        protocol = cur[cur["algorithm"] != "td3_paper"]
        paper_env = env_variant == "paper"
        # the paper env's panels show all four actions; a variant's only those it ran
        acts = PRIMITIVES if paper_env else [a for a in PRIMITIVES if a in set(tab["action"])]
        setting = "" if paper_env else f", env {env_variant}"
        for prior in sorted(tab["prior"].unique()):
            # short keys: an asset page's key column is as wide as its longest key
            tag = prior if paper_env else f"{prior}_{VARIANT_TAGS.get(env_variant, env_variant)}"
            kw = {"actions": acts, "setting": setting}
            figs[f"steps_{tag}"] = learning_curve_figure(
                protocol, prior, out_dir / f"curves_steps_{tag}.png", "steps", **kw)
            figs[f"episodes_{tag}"] = learning_curve_figure(
                protocol, prior, out_dir / f"curves_episodes_{tag}.png", "episode", **kw)
            figs[f"box_{tag}"] = final_return_figure(
                eps, prior, out_dir / f"final_returns_{tag}.png", **kw)
            figs[f"success_{tag}"] = threshold_figure(
                tab, prior, out_dir / f"success_{tag}.png", "success_rate", **kw)
            figs[f"return_{tag}"] = threshold_figure(
                tab, prior, out_dir / f"return_vs_threshold_{tag}.png", **kw)
        if paper_env and (paper := paper_td3_figure(cur, out_dir / "paper_td3.png")) is not None:
            figs["paper_td3"] = paper
    return figs


def stage_success_figure(stages: pd.DataFrame, path: Path, title: str,
                         threshold_cm: float = 2.0) -> Path:
    """Success (Wilson 95% bars) against training steps, one line per run (``label``): each
    stage's policy of a run scored on the same seeded scenes, so that runs of different
    algorithms are compared stage by stage on equal terms (``benchmarks/stage_success.py``).

    ``stages`` has label, algorithm (the colour), steps, threshold_cm, success_rate,
    wilson_low and wilson_high; rows at other thresholds are left out."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(FIG_WIDTH, 3.2))
    sub = stages[stages["threshold_cm"] == threshold_cm]
    labels = sorted(map(str, sub["label"].unique()))
    algorithm = {str(lab): str(g["algorithm"].iloc[0]) for lab, g in sub.groupby("label")}
    # the algorithm's colour while it has one run here; else a colour per run
    by_algorithm = len(set(algorithm.values())) == len(algorithm)
    for label in labels:
        g = sub[sub["label"] == label].sort_values("steps")
        y = g["success_rate"].to_numpy(dtype=float)
        err = np.vstack([y - g["wilson_low"].to_numpy(), g["wilson_high"].to_numpy() - y])
        colour = (colour_of(algorithm[label], list(algorithm.values())) if by_algorithm
                  else _SPARE[labels.index(label) % len(_SPARE)])
        ax.errorbar(g["steps"] / 1000, y * 100, yerr=err * 100, label=label, capsize=3,
                    marker="o", color=colour)
    ax.set_xlabel("training steps (thousands)")
    ax.set_ylabel(f"success at {threshold_cm:g} cm (%)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    return _finish(plt, fig, {"": ax}, title, path)
