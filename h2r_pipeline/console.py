"""Terminal output shared by the ``h2r`` command and the demo: tables and progress bars."""

from __future__ import annotations

import sys
from collections.abc import Callable


def print_frame(df, fmt: str = "table") -> None:
    """Print a DataFrame as an aligned table (up to 200 rows) or as CSV."""
    import pandas as pd

    if fmt == "csv":
        csv_safe(df).to_csv(sys.stdout, index=False)
        return
    with pd.option_context("display.max_rows", 200, "display.max_columns", 50,
                           "display.width", 160):
        print(df.to_string(index=False) if len(df) else "(no rows)")


#: first characters that make a spreadsheet read a cell as a formula (OWASP's CSV injection list)
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_safe(df):
    """``df`` with every text cell that starts like a formula prefixed by ``'``, the way
    spreadsheet-safe CSV writers do, so that opening the file runs nothing; numbers (also
    negative ones) and other cells are unchanged. Column names are treated the same."""
    def safe(value):
        return "'" + value if isinstance(value, str) and value.startswith(FORMULA_STARTS) else value

    out = df.copy()
    for col in out.columns:
        if out[col].dtype == object or str(out[col].dtype) in ("string", "str"):
            out[col] = out[col].map(safe)
    out.columns = [safe(str(c)) for c in out.columns]
    return out


def progress_bar(label: str) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback drawing a tqdm bar of videos."""
    from tqdm import tqdm

    bar: dict = {}

    def update(done: int, total: int) -> None:
        if "bar" not in bar:
            bar["bar"] = tqdm(total=total, desc=label, unit="video")
        bar["bar"].n = done
        bar["bar"].refresh()
        if done >= total:
            bar["bar"].close()

    return update
