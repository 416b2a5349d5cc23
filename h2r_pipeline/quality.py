"""Data-quality rules on the pipeline's tables: boxes inside their frames, commands that parse,
rates within [0, 1], complete evaluations, no regression against the last run.

Plain pandas; the Dagster asset checks in ``h2r_pipeline.defs.checks`` call these and report
what they return.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import pandas as pd

from h2r_pipeline import vocabulary


def boxes_outside_frame(boxes: pd.DataFrame, frame_sizes: Mapping[str, tuple[int, int]],
                        slack: float = 1.0) -> list[str]:
    """``video_id@frame_index`` of every box not inside its frame (width, height) or empty.

    ``slack`` pixels are allowed past the border (detectors round outward).
    """
    bad = []
    for r in boxes.itertuples():
        size = frame_sizes.get(str(r.video_id))
        if size is None:
            continue
        w, h = size
        inside = (-slack <= r.x1 < r.x2 <= w + slack) and (-slack <= r.y1 < r.y2 <= h + slack)
        if not inside:
            bad.append(f"{r.video_id}@{int(r.frame_index)}")
    return bad


def command_problems(commands: pd.DataFrame, accepted: Iterable[str]) -> dict[str, str]:
    """Per video id, why its command is unusable: missing for an accepted video, empty, or
    neither ``none`` nor a command the vocabulary parses."""
    problems: dict[str, str] = {}
    have = set(commands["video_id"].astype(str)) if len(commands) else set()
    for vid in sorted(set(map(str, accepted)) - have):
        problems[vid] = "accepted video without a command row"
    for r in commands.itertuples():
        text = " ".join(str(r.command or "").split())
        if not text:
            problems[str(r.video_id)] = "empty command"
        elif text.lower() != vocabulary.NONE_COMMAND:
            try:
                vocabulary.parse_command(text)
            except ValueError as e:
                problems[str(r.video_id)] = f"does not parse: {e}"
    return problems


def values_outside(df: pd.DataFrame, columns: Sequence[str], low: float, high: float) -> int:
    """How many non-null values of ``columns`` lie outside [low, high]."""
    n = 0
    for c in columns:
        if c in df:
            v = pd.to_numeric(df[c], errors="coerce").dropna()
            n += int(((v < low) | (v > high)).sum())
    return n


def missing_combinations(df: pd.DataFrame, expected: Iterable[tuple[str, str]],
                         columns: tuple[str, str] = ("algorithm", "action")) -> list[str]:
    """``a/b`` of each expected (algorithm, action) pair with no row in ``df``."""
    have = set(zip(df[columns[0]], df[columns[1]], strict=True)) if len(df) else set()
    return [f"{a}/{b}" for a, b in expected if (a, b) not in have]


def regressions(current: Mapping[str, float], previous: Mapping[str, float],
                tolerance: float) -> dict[str, dict[str, float]]:
    """The metrics that dropped by more than ``tolerance`` since ``previous`` (higher is better).

    Metrics only one side has are not compared.
    """
    out = {}
    for name, now in current.items():
        before = previous.get(name)
        if before is None or pd.isna(before) or pd.isna(now):
            continue
        if before - now > tolerance:
            out[name] = {"previous": float(before), "current": float(now)}
    return out
