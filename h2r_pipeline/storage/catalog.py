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
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import duckdb
import pandas as pd
from filelock import FileLock

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

#: statement types ``Catalog.query`` runs (PIVOT parses as MULTI); COPY, EXPORT, ATTACH, INSTALL,
#: LOAD, SET, CALL, PRAGMA, CREATE, INSERT, DROP and the rest are refused before anything runs
READ_STATEMENTS = frozenset({
    duckdb.StatementType.SELECT, duckdb.StatementType.EXPLAIN, duckdb.StatementType.MULTI,
})
#: settings of a query connection: no extension is installed or loaded behind the user's back
QUERY_CONFIG = {
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "allow_community_extensions": False,
}


class ReadOnlyQueryError(ValueError):
    """A statement ``h2r query`` refuses because it could change or read outside the warehouse."""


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
        """A connection held only for the ``with`` block, under the catalog's file lock.

        A read-only connection stays read-only (journalled lineage rows wait for the next
        writer); a read-write one moves them into the table first.
        """
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        with self.lock:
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
        self._insert(con, self._pending_records())
        self.pending.unlink()

    def _pending_records(self) -> list[LineageRecord]:
        """The journalled lineage rows (none when there is no journal)."""
        rows = []
        if self.pending.exists():
            for line in self.pending.read_text().splitlines():
                try:
                    rows.append(LineageRecord(**json.loads(line)))
                except (json.JSONDecodeError, TypeError):
                    continue  # a line cut short by a killed writer
        return rows

    @staticmethod
    def _insert(con: duckdb.DuckDBPyConnection, records: Sequence[LineageRecord],
                table: str = "lineage") -> None:
        if table == "lineage":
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
                f"INSERT INTO {table} VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, "
                "to_timestamp(?), to_timestamp(?), ?)",
                rows,
            )

    def refresh_view(self, asset: str, con: duckdb.DuckDBPyConnection | None = None) -> None:
        """(Re)create the view ``asset`` over ``warehouse/<asset>/*.parquet``."""
        if not _IDENT.match(asset):
            raise ValueError(f"asset name {asset!r} is not a valid SQL identifier")
        files = parquet_files(self.warehouse / asset)
        if con is None:
            with self.connect() as c:
                self.refresh_view(asset, c)
            return
        if not files:
            con.execute(f'DROP VIEW IF EXISTS "{asset}"')
            return
        con.execute(
            f'CREATE OR REPLACE VIEW "{asset}" AS '
            f"SELECT * FROM read_parquet([{_sql_strings(files)}], union_by_name = true)"
        )

    def refresh_all_views(self) -> list[str]:
        """Recreate the view of every asset folder in the warehouse; return their names."""
        names = self._asset_folders()
        with self.connect() as con:
            for name in names:
                self.refresh_view(name, con)
        return names

    def record(self, records: Sequence[LineageRecord], refresh: Sequence[str] = (),
               defer: bool = False, publish: Callable[[], None] | None = None) -> None:
        """Append lineage rows and refresh the named views, in one short locked connection.

        ``defer`` journals the rows without opening DuckDB (they reach the table at the next
        connection); it is for outputs that did not change the warehouse, so no view needs a
        refresh. ``publish`` (the rename that makes a new Parquet file visible) runs after the
        rows are committed and before the views are refreshed: a kill in between leaves a
        lineage row whose file did not appear (its sha256 matches nothing, so reuse misses), never
        a visible table without a lineage row.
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
            if publish is not None:
                publish()
            for asset in refresh:
                self.refresh_view(asset, con)

    def query(self, sql: str) -> pd.DataFrame:
        """Run read-only SQL (``SELECT``, ``EXPLAIN``, ``PIVOT``) and return a frame.

        Nothing is written, and nothing outside the warehouse is read: only read statements are
        accepted; the database file is opened read-only; every asset's view is a temporary view
        over the Parquet files on disk now (journalled lineage rows included), and then the
        connection loses file-system access except to exactly those files
        (``enable_external_access=false`` with ``allowed_paths``), cannot install or load
        extensions, and its configuration is locked so the query cannot undo any of it.
        """
        statements = duckdb.extract_statements(sql)
        refused = sorted({s.type.name for s in statements if s.type not in READ_STATEMENTS})
        if refused:
            raise ReadOnlyQueryError(
                f"{', '.join(refused)} statements are refused: the query path is read-only "
                "(SELECT, EXPLAIN and PIVOT only)")
        with self.lock:
            con = self._query_connection()
            try:
                return con.execute(sql).fetch_df()
            finally:
                con.close()

    def _query_connection(self) -> duckdb.DuckDBPyConnection:
        """A read-only, sandboxed connection with a temporary view per asset (see ``query``)."""
        files = {name: parquet_files(self.warehouse / name) for name in self._asset_folders()}
        files = {name: found for name, found in files.items() if found}
        if self.db_path.exists():
            con = duckdb.connect(str(self.db_path), read_only=True, config=QUERY_CONFIG)
        else:
            con = duckdb.connect(":memory:", config=QUERY_CONFIG)
        try:
            allowed = [str(p) for found in files.values() for p in found]
            con.execute(f"SET allowed_paths = [{_sql_strings(allowed)}]")
            con.execute("SET enable_external_access = false")
            con.execute("SET lock_configuration = true")
            for name, found in files.items():
                con.execute(f'CREATE TEMP VIEW "{name}" AS SELECT * FROM '
                            f"read_parquet([{_sql_strings(found)}], union_by_name = true)")
            self._pending_lineage_view(con)
        except BaseException:
            con.close()
            raise
        return con

    def _asset_folders(self) -> list[str]:
        if not self.warehouse.is_dir():
            return []
        return sorted(p.name for p in self.warehouse.iterdir() if p.is_dir() and _IDENT.match(p.name))

    def _pending_lineage_view(self, con: duckdb.DuckDBPyConnection) -> None:
        """Make journalled lineage rows visible as part of ``lineage`` without writing them."""
        rows = self._pending_records()
        if not rows:
            return
        has_table = con.execute(
            "SELECT count(*) FROM information_schema.tables WHERE table_name = 'lineage' "
            "AND table_schema = 'main' AND table_catalog = current_database()").fetchone()[0]
        con.execute(LINEAGE_DDL.replace("CREATE TABLE IF NOT EXISTS lineage",
                                        "CREATE TEMP TABLE pending_lineage"))
        self._insert(con, rows, table="pending_lineage")
        db = con.execute("SELECT current_database()").fetchone()[0]
        stored = (f'SELECT * FROM "{db}".main.lineage UNION ALL ' if has_table else "")
        con.execute(f"CREATE TEMP VIEW lineage AS {stored}SELECT * FROM pending_lineage")

    def tables(self) -> list[str]:
        with self.connect(read_only=True) as con:
            rows = con.execute(
                "SELECT table_name FROM information_schema.tables ORDER BY table_name"
            ).fetchall()
        return [r[0] for r in rows]


def parquet_files(folder: Path) -> list[Path]:
    """The visible Parquet partitions of one asset folder (``.tmp-*`` and hidden files skipped)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.parquet") if not p.name.startswith("."))


def _sql_strings(values: Sequence[object]) -> str:
    return ", ".join("'" + str(v).replace("'", "''") + "'" for v in values)


def now() -> float:
    return time.time()
