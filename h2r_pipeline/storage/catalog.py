"""The DuckDB catalog: one view per asset over its Parquet files, and the lineage table.

Tabular truth lives in Parquet (one file per asset partition); DuckDB only holds views and the
``lineage`` table. DuckDB allows one writing process per file, so every connection here is short
and taken under a file lock (``h2r.duckdb.lock``): concurrent runs on different batches queue for
a few milliseconds instead of failing with a lock error.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import duckdb
import pandas as pd
from filelock import FileLock

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

LINEAGE_DDL = """
CREATE TABLE IF NOT EXISTS lineage (
    run_id VARCHAR,
    asset VARCHAR,
    partition VARCHAR,
    kind VARCHAR,            -- 'table' (a Parquet partition) or 'artifact' (a binary file)
    code_version VARCHAR,
    inputs VARCHAR,          -- JSON list of {asset, partition, sha256}
    output_path VARCHAR,
    sha256 VARCHAR,
    row_count BIGINT,
    started_at TIMESTAMP,
    finished_at TIMESTAMP,
    config VARCHAR           -- JSON of the asset's config, when it has one
)
"""


@dataclass
class LineageRecord:
    """One row of the lineage table: what a run wrote and from which inputs."""

    run_id: str
    asset: str
    partition: str | None
    kind: str
    code_version: str | None
    output_path: str
    sha256: str
    row_count: int | None
    started_at: float
    finished_at: float
    inputs: list[dict] = field(default_factory=list)
    config: dict | None = None


class Catalog:
    """Short-lived, lock-serialised access to ``h2r.duckdb``.

    Opening DuckDB costs tens of milliseconds, which dominates a step that reuses its stored
    output; such a step's lineage rows are appended to a small journal
    (``h2r.duckdb.pending.jsonl``) instead, and every later connection through this class (any
    write, ``query``, ``h2r query``) moves them into the table first.
    """

    def __init__(self, db_path: str | Path, warehouse: str | Path, lock_timeout_s: float = 120.0):
        self.db_path = Path(db_path)
        self.warehouse = Path(warehouse)
        self.lock = FileLock(str(self.db_path) + ".lock", timeout=lock_timeout_s)
        self.pending = Path(str(self.db_path) + ".pending.jsonl")

    @contextmanager
    def connect(self, read_only: bool = False) -> Iterator[duckdb.DuckDBPyConnection]:
        """A connection held only for the ``with`` block, under the catalog's file lock."""
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        with self.lock:
            if self.pending.exists():
                read_only = False  # journalled lineage rows go into the table first
            if read_only and not self.db_path.exists():
                con = duckdb.connect(":memory:")
            else:
                con = duckdb.connect(str(self.db_path), read_only=read_only)
            try:
                if not read_only:
                    self._flush_pending(con)
                yield con
            finally:
                con.close()

    def _flush_pending(self, con: duckdb.DuckDBPyConnection) -> None:
        if not self.pending.exists():
            return
        rows = []
        for line in self.pending.read_text().splitlines():
            try:
                rows.append(LineageRecord(**json.loads(line)))
            except (json.JSONDecodeError, TypeError):
                continue  # a line cut short by a killed writer
        self._insert(con, rows)
        self.pending.unlink()

    @staticmethod
    def _insert(con: duckdb.DuckDBPyConnection, records: Sequence[LineageRecord]) -> None:
        con.execute(LINEAGE_DDL)
        rows = []
        for r in records:
            d = asdict(r)
            rows.append([
                d["run_id"], d["asset"], d["partition"], d["kind"], d["code_version"],
                json.dumps(d["inputs"]), d["output_path"], d["sha256"], d["row_count"],
                d["started_at"], d["finished_at"],
                json.dumps(d["config"]) if d["config"] is not None else None,
            ])
        if rows:
            con.executemany(
                "INSERT INTO lineage VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, "
                "to_timestamp(?), to_timestamp(?), ?)",
                rows,
            )

    def refresh_view(self, asset: str, con: duckdb.DuckDBPyConnection | None = None) -> None:
        """(Re)create the view ``asset`` over ``warehouse/<asset>/*.parquet``."""
        if not _IDENT.match(asset):
            raise ValueError(f"asset name {asset!r} is not a valid SQL identifier")
        folder = self.warehouse / asset
        files = sorted(p for p in folder.glob("*.parquet") if not p.name.startswith("."))
        if con is None:
            with self.connect() as c:
                self.refresh_view(asset, c)
            return
        if not files:
            con.execute(f'DROP VIEW IF EXISTS "{asset}"')
            return
        file_list = ", ".join("'" + str(p).replace("'", "''") + "'" for p in files)
        con.execute(
            f'CREATE OR REPLACE VIEW "{asset}" AS '
            f"SELECT * FROM read_parquet([{file_list}], union_by_name = true)"
        )

    def refresh_all_views(self) -> list[str]:
        """Recreate the view of every asset folder in the warehouse; return their names."""
        names = sorted(p.name for p in self.warehouse.glob("*") if p.is_dir() and _IDENT.match(p.name))
        with self.connect() as con:
            for name in names:
                self.refresh_view(name, con)
        return names

    def record(self, records: Sequence[LineageRecord], refresh: Sequence[str] = (),
               defer: bool = False) -> None:
        """Append lineage rows and refresh the named views, in one short locked connection.

        ``defer`` journals the rows without opening DuckDB (they reach the table at the next
        connection); it is for outputs that did not change the warehouse, so no view needs a
        refresh.
        """
        if defer and not refresh:
            lines = "".join(json.dumps(asdict(r)) + "\n" for r in records)
            self.db_path.parent.mkdir(parents=True, exist_ok=True)
            with self.lock, open(self.pending, "a") as fh:
                fh.write(lines)
                fh.flush()
                os.fsync(fh.fileno())
            return
        with self.connect() as con:
            self._insert(con, records)
            for asset in refresh:
                self.refresh_view(asset, con)

    def query(self, sql: str) -> pd.DataFrame:
        """Run SQL on a read-only connection (views are refreshed first) and return a frame."""
        if self.db_path.exists():
            self.refresh_all_views()
        with self.connect(read_only=True) as con:
            return con.execute(sql).fetch_df()

    def tables(self) -> list[str]:
        with self.connect(read_only=True) as con:
            rows = con.execute(
                "SELECT table_name FROM information_schema.tables ORDER BY table_name"
            ).fetchall()
        return [r[0] for r in rows]


def now() -> float:
    return time.time()
