"""Figures of Table 7's evaluation (``policy_evaluation``): success at 1-4 cm with Wilson
intervals and the held-out returns, one panel per action, stacked so that a figure fits an
asset page's cell, each algorithm in one colour and its legend outside the axes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from h2r_pipeline.robot_imitation.drl_comparison_plots import FIG_WIDTH, colour_of
from h2r_pipeline.robot_imitation.evaluation import _pyplot, _save
from h2r_pipeline.vocabulary import PRIMITIVES


def _actions(present: Sequence[str]) -> list[str]:
    """The primitives in their usual order, then any other action present."""
    return [a for a in PRIMITIVES if a in present] + sorted(set(present) - set(PRIMITIVES))


def _legend_below(fig, axes) -> None:
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="upper center", fontsize=8,
                   ncol=min(2, len(seen)), frameon=False, bbox_to_anchor=(0.5, 0.0))


def success_figure(table: pd.DataFrame, path: Path) -> Path:
    """Success held for the hold steps per threshold, one bar per algorithm (Wilson 95% as
    error bars), one panel per action."""
    plt = _pyplot()
    actions = _actions(list(table["action"].unique()))
    algs = sorted(map(str, table["algorithm"].unique()))
    thresholds = sorted(table["threshold_cm"].unique())
    fig, axes = plt.subplots(len(actions), 1, figsize=(FIG_WIDTH, 2.0 * len(actions) + 1.0),
                             squeeze=False, sharex=True)
    width = 0.8 / max(1, len(algs))
    for ax, action in zip(axes[:, 0], actions, strict=True):
        for i, alg in enumerate(algs):
            sub = table[(table["algorithm"] == alg) & (table["action"] == action)]
            if sub.empty:
                continue
            sub = sub.set_index("threshold_cm").reindex(thresholds)
            rate = sub["success_rate"].to_numpy(dtype=float) * 100
            err = np.vstack([rate - sub["wilson_low"].to_numpy(dtype=float) * 100,
                             sub["wilson_high"].to_numpy(dtype=float) * 100 - rate])
            ax.bar(np.arange(len(thresholds)) + i * width, rate, width, yerr=err, capsize=2,
                   label=alg, color=colour_of(alg, algs))
        ax.set_xticks(np.arange(len(thresholds)) + width * (len(algs) - 1) / 2)
        ax.set_xticklabels([f"{t:g} cm" for t in thresholds])
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
        ax.set_title(action, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Success per threshold (Wilson 95%)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    _legend_below(fig, axes[:, 0])
    out = _save(fig, path)
    plt.close(fig)
    return out


def returns_figure(returns: Mapping[str, Sequence[float]], path: Path) -> Path:
    """Box plots of each policy's held-out discounted returns (``"<algorithm> <action>"`` ->
    returns), horizontal so that the algorithms' names never overlap, one panel per action."""
    plt = _pyplot()
    by_action: dict[str, dict[str, Sequence[float]]] = {}
    for name, values in returns.items():
        alg, _, action = name.rpartition(" ")
        by_action.setdefault(action, {})[alg] = values
    actions = _actions(list(by_action))
    fig, axes = plt.subplots(len(actions), 1, squeeze=False,
                             figsize=(FIG_WIDTH, sum(0.4 * len(by_action[a]) + 0.9
                                                     for a in actions) + 0.6))
    for ax, action in zip(axes[:, 0], actions, strict=True):
        algs = sorted(by_action[action])
        ax.boxplot([np.asarray(by_action[action][a], dtype=float) for a in algs],
                   tick_labels=algs, orientation="horizontal")
        ax.set_title(action, fontsize=9)
        ax.set_xlabel("discounted return")
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle("Held-out discounted returns", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    out = _save(fig, path)
    plt.close(fig)
    return out


def evaluation_figures(table: pd.DataFrame, returns: Mapping[str, Sequence[float]],
                       out_dir: Path) -> dict[str, Path]:
    """The success bars and return box plots of an evaluation, by name (none when nothing
    was evaluated)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if not len(table):
        return {}
    figs = {"success_rates": success_figure(table, out_dir / "success_rates.png")}
    if returns:
        figs["returns"] = returns_figure(returns, out_dir / "returns_boxplot.png")
    return figs
