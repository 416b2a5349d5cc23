"""The DuckDB catalog: one view per asset over its Parquet files, and the lineage table.

Tabular truth lives in Parquet (one file per asset partition); DuckDB only holds views and the
``lineage`` table. DuckDB allows one writing process per file, so every connection here is short
and taken under a file lock (``h2r.duckdb.lock``): concurrent runs on different batches queue for
a few milliseconds instead of failing with a lock error.

Queries (``h2r query``, the demo's summary) never hold that lock while they run: they copy the
lineage rows out in one short locked read, then run in an in-memory sandbox whose views are
Arrow datasets over the Parquet files and which has no file-system access at all
(``Catalog.reader``).
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
import warnings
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


#: settings of the sandbox a query runs in (``Catalog.reader``): no file access at all (the
#: views are Arrow datasets that PyArrow reads), no spilling to a temporary directory
SANDBOX_CONFIG = {
    **QUERY_CONFIG,
    "enable_external_access": False,
    "temp_directory": "",
}
#: what ``h2r query`` allows a query by default before interrupting it
DEFAULT_QUERY_TIMEOUT_S = 300.0

_EXPLAIN_PREFIX = re.compile(r"^\s*EXPLAIN\s+(?:ANALY[SZ]E\s+)?(?:\([^()]*\)\s*)?",
                             re.IGNORECASE)


class ReadOnlyQueryError(ValueError):
    """A statement ``h2r query`` refuses because it could change or read outside the warehouse."""


class QueryTimeout(ReadOnlyQueryError):
    """A query interrupted because it ran past its timeout."""


def read_statements(sql: str) -> list[str]:
    """The statements of ``sql``, each a read (``SELECT``, ``PIVOT``, or ``EXPLAIN [ANALYZE]``
    of one of those); anything else refuses the whole text before any of it runs.

    The sandbox (``Catalog.reader``) would stop a write anyway; this check gives the refusal a
    clear message. ``EXPLAIN ANALYZE`` runs the statement it explains, so that statement must
    itself be a read.
    """
    statements = duckdb.extract_statements(sql)
    if not statements:
        raise ReadOnlyQueryError("no statement given")
    refused = set()
    for st in statements:
        if st.type not in READ_STATEMENTS:
            refused.add(st.type.name)
        elif st.type == duckdb.StatementType.EXPLAIN:
            inner = _EXPLAIN_PREFIX.sub("", st.query, count=1)
            try:
                inner_types = [s.type for s in duckdb.extract_statements(inner)]
            except duckdb.Error:
                inner_types = []
            if (inner == st.query or len(inner_types) != 1
                    or inner_types[0] == duckdb.StatementType.EXPLAIN
                    or inner_types[0] not in READ_STATEMENTS):
                refused.add("EXPLAIN of " + (inner_types[0].name if len(inner_types) == 1
                                             else "a statement that is not a SELECT"))
    if refused:
        raise ReadOnlyQueryError(
            f"{', '.join(sorted(refused))} statements are refused: the query path is read-only "
            "(SELECT, PIVOT, and EXPLAIN [ANALYZE] of those only)")
    return [st.query.strip().rstrip(";").strip() for st in statements]


def _run_with_timeout(con: duckdb.DuckDBPyConnection, sql: str, left_s: float | None,
                      timeout_s: float | None) -> pd.DataFrame:
    """``con.execute(sql).fetch_df()``, interrupted once ``left_s`` seconds have passed."""
    if left_s is None:
        return con.execute(sql).fetch_df()
    if left_s <= 0:
        raise QueryTimeout(f"query interrupted: the timeout of {timeout_s:g} s ran out before "
                           "this statement started")
    timer = threading.Timer(left_s, con.interrupt)
    timer.daemon = True
    timer.start()
    try:
        return con.execute(sql).fetch_df()
    except duckdb.InterruptException as exc:
        raise QueryTimeout(f"query interrupted after its timeout of {timeout_s:g} s "
                           "(h2r query --timeout SECONDS allows more)") from exc
    finally:
        timer.cancel()


def _dataset(files: Sequence[Path]):
    """One Arrow dataset over an asset's Parquet files, columns united by name (as DuckDB's
    ``union_by_name``): a column a file lacks reads as null."""
    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    try:
        schema = pa.unify_schemas([pq.read_schema(f) for f in files],
                                  promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        schema = None  # a column whose types cannot be united: that view fails when read, alone
    return ds.dataset([str(f) for f in files], schema=schema, format="parquet")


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

    def query(self, sql: str, timeout_s: float | None = None) -> pd.DataFrame:
        """Run one read-only statement (``SELECT``, ``EXPLAIN`` of one, ``PIVOT``) and return a
        frame; more than one statement is refused (:meth:`query_all` runs each).

        The statement runs in a sandbox (:meth:`reader`) that can neither write nor read a file,
        and without holding the catalog's lock, so writers never wait for it. ``timeout_s``
        interrupts it (:class:`QueryTimeout`).
        """
        statements = read_statements(sql)
        if len(statements) > 1:
            raise ReadOnlyQueryError(f"{len(statements)} statements given; Catalog.query runs "
                                     "one (query_all runs each)")
        return self.query_all(sql, timeout_s)[0][1]

    def query_all(self, sql: str, timeout_s: float | None = None
                  ) -> list[tuple[str, pd.DataFrame]]:
        """Run each read-only statement of ``sql`` in order: ``[(statement, frame), ...]``.

        Every statement is checked before the first runs (see :func:`read_statements`);
        ``timeout_s`` bounds them all together.
        """
        statements = read_statements(sql)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        out = []
        with self.reader() as con:
            for text in statements:
                left = None if deadline is None else deadline - time.monotonic()
                out.append((text, _run_with_timeout(con, text, left, timeout_s)))
        return out

    @contextmanager
    def reader(self) -> Iterator[duckdb.DuckDBPyConnection]:
        """A sandboxed in-memory connection over a snapshot of the warehouse, lock-free.

        The lineage table (with journalled rows) is copied out of ``h2r.duckdb`` under the lock,
        in one short read; then the lock is released, and the query runs while writers go on.
        Each asset's view is an Arrow dataset over its Parquet files (read by PyArrow, so DuckDB
        itself needs no file access): the connection is in memory, has
        ``enable_external_access=false`` with no allowed path, no temporary directory (nothing
        spills to disk), cannot install or load extensions, and its configuration is locked.
        It can neither read nor write a file, whatever the statement; what a statement creates
        lives in memory and is gone with the connection.
        """
        lineage = self._lineage_snapshot()
        datasets = {name: _dataset(found) for name in self._asset_folders()
                    if (found := parquet_files(self.warehouse / name))}
        con = duckdb.connect(":memory:", config=SANDBOX_CONFIG)
        try:
            con.execute("SET lock_configuration = true")
            for name, data in datasets.items():
                con.register(name, data)
            if lineage is not None:
                con.register("lineage", lineage)
            yield con
        finally:
            con.close()

    def _lineage_snapshot(self):
        """The lineage table and the journalled rows as one Arrow table (None when neither
        exists), read under the lock from a read-only connection that is closed at once."""
        with self.lock:
            rows = self._pending_records()
            if self.db_path.exists():
                con = duckdb.connect(str(self.db_path), read_only=True, config=QUERY_CONFIG)
            else:
                con = duckdb.connect(":memory:", config=QUERY_CONFIG)
            try:
                has_table = con.execute(
                    "SELECT count(*) FROM information_schema.tables WHERE table_name = "
                    "'lineage' AND table_schema = 'main' AND table_catalog = current_database()"
                ).fetchone()[0]
                if not has_table and not rows:
                    return None
                con.execute(LINEAGE_DDL.replace("CREATE TABLE IF NOT EXISTS lineage",
                                                "CREATE TEMP TABLE pending_lineage"))
                self._insert(con, rows, table="pending_lineage")
                db = con.execute("SELECT current_database()").fetchone()[0]
                stored = f'SELECT * FROM "{db}".main.lineage UNION ALL ' if has_table else ""
                result = con.execute(f"{stored}SELECT * FROM pending_lineage")
                with warnings.catch_warnings():  # "an extra copy": a small table, read once
                    warnings.simplefilter("ignore", UserWarning)
                    return result.to_arrow_table()
            finally:
                con.close()

    def _asset_folders(self) -> list[str]:
        if not self.warehouse.is_dir():
            return []
        return sorted(p.name for p in self.warehouse.iterdir() if p.is_dir() and _IDENT.match(p.name))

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
