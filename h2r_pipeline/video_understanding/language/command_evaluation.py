"""BLEU of the commands of Tables 5-6: ours, its Algorithm 1 ablations and Video2Command.

"Ours" is the batch's ``commands`` table (Algorithm 1 step by step); the ablations ("w/o key
frame", "w/o object sel.") rerun :class:`~h2r_pipeline.video_understanding.language.algorithm1.Algorithm1`
in memory with one switch off and the same backends; the Video2Command baseline generates from
the clip. :func:`bleu_table` scores every method on each split against the ground truth.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.language.algorithm1 import Algorithm1
from h2r_pipeline.video_understanding.language.metrics import bleu_rows
from h2r_pipeline.video_understanding.objects.object_selection import SelectionConfig
from h2r_pipeline.vocabulary import ACTION_NAMES

#: the ablations of Tables 5-6: Algorithm 1 with one of its steps switched off
ABLATIONS = ("ours w/o key frame", "ours w/o object sel.")
BLEU_COLUMNS = ["method", "split", "style", "bleu1", "bleu2", "bleu3", "bleu4", "videos"]

Key = tuple[str, str]


def ablations_of(ours: Algorithm1) -> dict[str, Algorithm1]:
    """The ablations of Tables 5-6 with the backends of ``ours``."""
    return dict(zip(ABLATIONS, (ours.ablated(use_keyframes=False),
                                ours.ablated(selection=SelectionConfig(enabled=False))),
                    strict=True))


def hypotheses(
    evaluated: pd.DataFrame,
    clip_of: Callable[[str, str], tuple[Sequence[np.ndarray], list[int]]],
    keyframes: pd.DataFrame,
    action_labels: pd.DataFrame,
    methods_of: Callable[[str], Mapping[str, Algorithm1]],
    video2command,
    log: Callable[[str], object] | None = None,
) -> dict[str, dict[Key, str]]:
    """Each method's command per evaluated ``(partition, video_id)``.

    ``evaluated`` has ``partition``, ``video_id`` and ``command`` (ours); ``clip_of(partition,
    video_id)`` gives a clip's frames and frame indices; ``methods_of(partition)`` the
    ablations with that batch's backends; ``video2command.generate([frames])`` the baseline.
    A video without frames or action label gets ``none`` from every rerun method.
    """
    names = ["ours", *ABLATIONS, "video2command"]
    hyps: dict[str, dict[Key, str]] = {m: {} for m in names}
    labels = action_labels.set_index(["partition", "video_id"])
    columns = [f"p_{a}" for a in ACTION_NAMES]
    for i, v in enumerate(evaluated.itertuples(), start=1):
        key = (v.partition, v.video_id)
        hyps["ours"][key] = v.command
        frames, indices = clip_of(v.partition, v.video_id)
        if not frames or key not in labels.index:
            for m in names[1:]:
                hyps[m][key] = "none"
            continue
        kf = keyframes[(keyframes["partition"] == v.partition)
                       & (keyframes["video_id"] == v.video_id)]
        positions = sorted(int(p) for p in kf["position"])
        probs = labels.loc[key, columns].to_numpy(dtype=float)
        for name, method in methods_of(v.partition).items():
            hyps[name][key] = method.command(frames, indices, positions, probs).command
        hyps["video2command"][key] = video2command.generate([frames])[0]
        if log is not None and i % 10 == 0:
            log(f"BLEU ablations: {i}/{len(evaluated)} videos")
    return hyps


def bleu_table(evaluated: pd.DataFrame, hyps: Mapping[str, Mapping[Key, str]],
               splits: Mapping[str, str]) -> tuple[pd.DataFrame, dict[str, float]]:
    """BLEU-1..4 rows (Tables 5-6 shape) of every method on each split (``splits`` maps a
    video split to its table name), and each method's exact-match rate per split.
    ``evaluated`` has ``partition``, ``video_id``, ``split`` and ``gt_command``."""
    rows, exact = [], {}
    for split, split_name in splits.items():
        sub = evaluated[evaluated["split"] == split]
        if sub.empty:
            continue
        keys = list(zip(sub["partition"], sub["video_id"], strict=True))
        refs = list(sub["gt_command"])
        for method, h in hyps.items():
            rows.extend(bleu_rows(method, split_name, refs, [h[k] for k in keys]))
            exact[f"{method} / {split_name}"] = float(np.mean(
                [h[k] == r for k, r in zip(keys, refs, strict=True)]))
    return pd.DataFrame(rows, columns=BLEU_COLUMNS), exact
