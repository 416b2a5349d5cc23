"""The training curve of a run: one row per finished episode, as CSV (``curve.csv``).

Written with every step checkpoint and beside the exported policy; ``read_curve`` parses it
back (resumed runs, the training-curve pictures of the policy assets, benchmarks).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from h2r_pipeline.storage.atomic import atomic_write_text

CURVE_COLUMNS = ("episode", "steps", "seconds", "return", "discounted_return", "length",
                 "is_success", "final_distance", "termination_reason")


def write_curve(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Write the curve rows (``CURVE_COLUMNS``) to ``path`` atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CURVE_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


def read_curve(path: str | Path) -> list[dict[str, Any]]:
    """The training curve CSV as a list of rows (numbers parsed)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.append({
                "episode": int(r["episode"]), "steps": int(r["steps"]),
                "seconds": float(r["seconds"]), "return": float(r["return"]),
                "discounted_return": float(r["discounted_return"]), "length": int(r["length"]),
                "is_success": r["is_success"] == "True",
                "final_distance": float(r["final_distance"]) if r["final_distance"] else math.nan,
                "termination_reason": r["termination_reason"]})
    return rows
