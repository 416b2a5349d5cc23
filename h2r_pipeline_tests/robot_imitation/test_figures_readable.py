"""Figures of the evaluation and the DRL comparison, rendered for real: legends cover no
plotted data, every algorithm is in the legend in a colour of its own, the box plots' labels do
not overlap, titles are whole, and each figure fits an asset page's cell."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.transforms import Bbox

from h2r_pipeline.robot_imitation import drl_comparison_plots as dp
from h2r_pipeline.robot_imitation import evaluation_plots as ep
from h2r_pipeline.visualization import CELL_WIDTH
from h2r_pipeline.vocabulary import PRIMITIVES

#: names as the policies give them (issue 28 renames cloned policies at the source)
ALGORITHMS = ["bc+dagger", "td3 (from bc+dagger)", "sac", "ddpg", "ppo", "asym_ppo"]


def _table(rng) -> pd.DataFrame:
    rows = []
    for alg in ALGORITHMS:
        for a in PRIMITIVES:
            for t in (1, 2, 3, 4):
                r = float(rng.uniform(0, 1))
                rows.append(dict(algorithm=alg, action=a, threshold_cm=float(t), prior="none",
                                 success_rate=r, wilson_low=max(0.0, r - 0.1),
                                 wilson_high=min(1.0, r + 0.1),
                                 avg_discounted_return=float(rng.normal())))
    return pd.DataFrame(rows)


def _curves(rng) -> pd.DataFrame:
    rows = []
    for alg in dp.COLOURS:
        if alg == "td3_paper":
            continue
        for a in PRIMITIVES:
            for seed in (0, 1):
                for ep_ in range(40):
                    rows.append(dict(algorithm=alg, action=a, prior="none", seed=seed,
                                     episode=ep_, steps=50 * ep_, **{"return": rng.normal()}))
    return pd.DataFrame(rows)


@pytest.fixture
def figures(monkeypatch):
    """Every figure saved meanwhile, checked while still open (before it is closed)."""
    seen = []
    for module in (dp, ep):
        real = module._save

        def keep(fig, path, _real=real):
            fig.canvas.draw()
            seen.append(_measure(fig))
            return _real(fig, path)

        monkeypatch.setattr(module, "_save", keep)
    return seen


def _data_boxes(ax) -> list[Bbox]:
    """Display-space boxes of what an axes plots: line points, bars, filled bands."""
    boxes = []
    for line in ax.get_lines():
        xy = ax.transData.transform(np.column_stack(line.get_data()).astype(float))
        boxes += [Bbox.from_extents(x - 1, y - 1, x + 1, y + 1) for x, y in xy
                  if np.isfinite(x) and np.isfinite(y)]
    boxes += [p.get_window_extent() for p in ax.patches]
    for c in ax.collections:  # error bars, shaded seed ranges: their data limits on screen
        lim = c.get_datalim(ax.transData)
        if np.isfinite(lim.get_points()).all():
            boxes.append(lim.transformed(ax.transData))
    return [b for b in boxes if np.isfinite(b.get_points()).all()]


def _colour(handle) -> tuple[float, ...]:
    from matplotlib.colors import to_rgb

    c = handle.get_color() if hasattr(handle, "get_color") else handle.get_facecolor()
    return tuple(round(v, 3) for v in to_rgb(c))


def _measure(fig) -> dict:
    r = fig.canvas.get_renderer()
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
    legend_boxes = [lg.get_window_extent(r) for lg in legends]
    covered = [i for i, ax in enumerate(fig.axes) for b in _data_boxes(ax)
               if any(b.overlaps(lb) for lb in legend_boxes)]
    on_axes = [i for i, ax in enumerate(fig.axes)
               if any(ax.get_window_extent(r).overlaps(lb) for lb in legend_boxes)]
    labels = [t.get_text() for lg in legends for t in lg.get_texts()]
    colours = [_colour(h) for lg in legends for h in lg.legend_handles]
    overlapping_ticks = []
    for i, ax in enumerate(fig.axes):
        for axis in (ax.xaxis, ax.yaxis):
            boxes = [t.get_window_extent(r) for t in axis.get_ticklabels() if t.get_text()]
            overlapping_ticks += [i for a, b in zip(boxes, boxes[1:], strict=False)
                                  if a.overlaps(b)]
    title = fig._suptitle
    fig_box = fig.get_tightbbox(r)
    return {"covered": covered, "on_axes": on_axes, "labels": labels, "colours": colours,
            "overlapping_ticks": overlapping_ticks,
            "title_inside": title is None or title.get_window_extent(r).x0 >= fig_box.x0 - 1,
            "width_px": fig_box.width * 110 / fig.dpi}


def _assert_readable(m: dict, algorithms: list[str] | None) -> None:
    assert not m["covered"], "a legend covers plotted data"
    assert not m["on_axes"], "a legend lies on an axes"
    assert not m["overlapping_ticks"], "tick labels overlap"
    assert m["title_inside"]
    assert m["width_px"] <= CELL_WIDTH, m["width_px"]
    if algorithms is not None:
        assert sorted(m["labels"]) == sorted(algorithms)
        assert len(set(m["colours"])) == len(m["colours"]), m["colours"]


def test_the_evaluation_figures_are_readable(figures, tmp_path):
    rng = np.random.default_rng(0)
    table = _table(rng)
    returns = {f"{alg} {a}": rng.normal(size=30) for alg in ALGORITHMS for a in PRIMITIVES}
    out = ep.evaluation_figures(table, returns, tmp_path)
    assert set(out) == {"success_rates", "returns"}
    success, boxes = figures
    _assert_readable(success, ALGORITHMS)
    _assert_readable(boxes, None)


def test_the_comparison_figures_are_readable(figures, tmp_path):
    rng = np.random.default_rng(1)
    table = _table(rng)
    dp.threshold_figure(table, "none", tmp_path / "s.png", "success_rate")
    dp.threshold_figure(table, "none", tmp_path / "r.png")
    curves = _curves(rng)
    dp.learning_curve_figure(curves, "none", tmp_path / "c.png")
    episodes = pd.DataFrame([dict(algorithm=alg, action=a, prior="none",
                                  discounted_return=float(rng.normal()))
                             for alg in ALGORITHMS for a in PRIMITIVES for _ in range(20)])
    dp.final_return_figure(episodes, "none", tmp_path / "b.png")
    success, ret, learning, box = figures
    _assert_readable(success, ALGORITHMS)
    _assert_readable(ret, ALGORITHMS)
    _assert_readable(learning, sorted(set(curves["algorithm"])))
    _assert_readable(box, None)


def test_an_algorithm_without_a_fixed_colour_gets_one_no_other_has():
    names = ["bc+dagger", "td3 (from bc+dagger)", "td3", "sac"]
    colours = [dp.colour_of(n, names) for n in names]
    assert len(set(colours)) == len(colours)


def _stages(runs: dict[str, str], rng) -> pd.DataFrame:
    rows = []
    for label, alg in runs.items():
        for steps in range(20_000, 200_001, 20_000):
            for t in (1, 2, 3, 4):
                r = float(rng.uniform(0, 1))
                rows.append(dict(label=label, algorithm=alg, steps=steps, threshold_cm=float(t),
                                 success_rate=r, wilson_low=max(0.0, r - 0.15),
                                 wilson_high=min(1.0, r + 0.15)))
    return pd.DataFrame(rows)


@pytest.mark.parametrize("runs", [
    {"sac seed 0": "sac", "td3 seed 1": "td3"},
    # two runs of one algorithm: a colour per run, not per algorithm
    {"td3 seed 0": "td3", "td3 seed 1": "td3", "sac seed 0": "sac"}])
def test_the_stage_success_figure_is_readable(figures, tmp_path, runs):
    stages = _stages(runs, np.random.default_rng(2))
    dp.stage_success_figure(stages, tmp_path / "stages.png", "reach: success after each stage,\n"
                            "30 scenes from seed 50000 (Wilson 95%)")
    (m,) = figures
    _assert_readable(m, list(runs))
