"""Parquet IO manager: one Parquet file per asset partition, a DuckDB view per asset, lineage.

Paths are built in one place: ``<root>/warehouse/<asset>/<partition>.parquet`` (``_all`` for
unpartitioned assets). Every written file carries a ``partition`` column so the DuckDB view
over all partitions can be filtered by batch. Writes are atomic (temp file + rename).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import dagster as dg
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from h2r_pipeline.settings import DataPaths, data_root
from h2r_pipeline.storage.atomic import atomic_write_text, publish_file, sha256_file, stage_file
from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.column_schema import table_schema
from h2r_pipeline.storage.names import UnsafeNameError, check_asset_name, check_partition_key

UNPARTITIONED = "_all"
# inputs consumed per (run, step), so the output's lineage row can name them (kept for every
# output of the step, a multi-asset's included; the oldest steps are dropped past _CONSUMED_MAX)
_CONSUMED: dict[tuple[str, str], list[dict]] = {}
_CONSUMED_LOCK = threading.Lock()
_CONSUMED_MAX = 512
#: Output metadata key an asset may set to list binary artifacts for lineage: [{path, sha256}]
ARTIFACTS_METADATA_KEY = "artifacts"


def partition_file(warehouse: Path, asset: str, partition: str | None) -> Path:
    """The Parquet path of one asset partition (names checked: ``storage.names``)."""
    name = check_partition_key(partition) if partition is not None else UNPARTITIONED
    return warehouse / check_asset_name(asset) / f"{name}.parquet"


def write_table(df: pd.DataFrame, path: Path, partition: str | None) -> str:
    """Write ``df`` (with a ``partition`` column) to ``path`` atomically; return its sha256."""
    staged = stage_table(df, path, partition)
    digest = sha256_file(staged)
    publish_file(staged, path)
    return digest


def stage_table(df: pd.DataFrame, path: Path, partition: str | None) -> Path:
    """Write ``df`` (with a ``partition`` column) to a hidden temporary file beside ``path``."""
    out = df.copy()
    out["partition"] = partition or UNPARTITIONED
    table = pa.Table.from_pandas(out, preserve_index=False)
    return stage_file(path, lambda tmp: pq.write_table(table, tmp))


def read_table(path: Path) -> pd.DataFrame:
    return pq.read_table(path).to_pandas()


def latest_file(warehouse: Path, asset: str, partition: str | None) -> Path:
    """The hidden file beside a partition's Parquet holding its latest lineage rows (JSON)."""
    name = check_partition_key(partition) if partition is not None else UNPARTITIONED
    return warehouse / check_asset_name(asset) / f".{name}.lineage.json"


def write_latest(warehouse: Path, asset: str, partition: str | None,
                 records: list[LineageRecord]) -> None:
    """Keep the lineage rows of the partition's latest write beside it, so deciding whether it
    can be reused needs no DuckDB connection (``storage.reuse.latest_stored``)."""
    from dataclasses import asdict

    atomic_write_text(latest_file(warehouse, asset, partition),
                      json.dumps([asdict(r) for r in records], default=str))


def consumed_inputs(run_id: str, step_key: str) -> list[dict]:
    """The inputs recorded so far for one step of a run: [{asset, partition, sha256}]."""
    with _CONSUMED_LOCK:
        return list(_CONSUMED.get((run_id, step_key), []))


def add_consumed(run_id: str, step_key: str, records: list[dict]) -> None:
    """Add inputs a step used besides its upstream assets (model files, source folders) to its
    lineage; a record naming the same (asset, partition) as an earlier one replaces it."""
    with _CONSUMED_LOCK:
        current = _CONSUMED.setdefault((run_id, step_key), [])
        for rec in records:
            current[:] = [c for c in current
                          if (c["asset"], c["partition"]) != (rec["asset"], rec["partition"])]
            current.append(dict(rec))
        _trim_consumed()


def _trim_consumed() -> None:
    while len(_CONSUMED) > _CONSUMED_MAX:
        _CONSUMED.pop(next(iter(_CONSUMED)))


class ParquetIOManager(dg.ConfigurableIOManager):
    """Stores DataFrame outputs as Parquet partitions and records lineage in DuckDB."""

    root: str = ""

    @property
    def paths(self) -> DataPaths:
        return DataPaths(Path(self.root).resolve() if self.root else data_root())

    @property
    def catalog(self) -> Catalog:
        return Catalog(self.paths.duckdb, self.paths.warehouse)

    def _asset_name(self, context: dg.InputContext | dg.OutputContext) -> str:
        return context.asset_key.to_python_identifier()

    def handle_output(self, context: dg.OutputContext, obj: Any) -> None:
        if obj is None:
            return
        if not isinstance(obj, pd.DataFrame):
            raise TypeError(
                f"asset {context.asset_key.to_user_string()} returned {type(obj).__name__}; "
                "the Parquet IO manager stores pandas DataFrames"
            )
        asset = self._asset_name(context)
        partition = context.partition_key if context.has_partition_key else None
        path = partition_file(self.paths.warehouse, asset, partition)
        digest = _reused_digest(obj, path)
        written = digest is None
        if written:
            # staged, its lineage row committed, and only then renamed into view
            staged = stage_table(obj, path, partition)
            try:
                digest = sha256_file(staged)
                self._record(context, asset, partition, path, digest, len(obj),
                             publish=lambda: publish_file(staged, path))
            finally:
                staged.unlink(missing_ok=True)
        else:
            self._record(context, asset, partition, path, digest, len(obj), publish=None)
        context.add_output_metadata(
            {
                "path": dg.MetadataValue.path(str(path)),
                "sha256": digest,
                "dagster/row_count": len(obj),
                "dagster/column_schema": table_schema(obj),
                "duckdb_view": asset,
                # True when the asset handed back the stored table (unchanged inputs) unwritten
                "reused": not written,
            }
        )

    def _record(self, context: dg.OutputContext, asset: str, partition: str | None, path: Path,
                digest: str, row_count: int, publish: Callable[[], None] | None) -> None:
        """Commit the output's lineage rows (the table's and its artifacts'); ``publish`` renames
        a newly written table into place once they are committed (None: a reused table)."""
        finished = time.time()

        inputs = consumed_inputs(context.run_id, context.step_key)
        started = _step_start_time(context) or finished
        code_version = _code_version(context)
        config = _run_config_for(context)

        records = [
            LineageRecord(
                run_id=context.run_id, asset=asset, partition=partition, kind="table",
                code_version=code_version, output_path=str(path), sha256=digest,
                row_count=row_count, started_at=started, finished_at=finished,
                inputs=inputs, config=config,
            )
        ]
        for art in _artifacts_from_metadata(context):
            records.append(
                LineageRecord(
                    run_id=context.run_id, asset=asset, partition=partition, kind="artifact",
                    code_version=code_version, output_path=art["path"], sha256=art["sha256"],
                    row_count=None, started_at=started, finished_at=finished, inputs=inputs,
                    config=config,
                )
            )
        # a reused table is the file already there: no view to refresh, and its lineage rows
        # are journalled rather than paying for a DuckDB connection
        if publish is None:  # a reused table keeps the latest rows of the run that computed it
            self.catalog.record(records, defer=True)
            return

        def publish_with_latest() -> None:
            write_latest(self.paths.warehouse, asset, partition, records)
            publish()

        self.catalog.record(records, refresh=[asset], publish=publish_with_latest)

    def load_input(self, context: dg.InputContext) -> pd.DataFrame:
        asset = self._asset_name(context)
        warehouse = self.paths.warehouse
        if context.has_asset_partitions:
            keys = list(context.asset_partition_keys)
        else:
            keys = [None]
        # fan-in (an unpartitioned asset reading every batch) skips batches not materialised
        # yet; a single partition that is missing is an error naming the file
        same_partition = (
            len(keys) == 1 and context.has_partition_key and keys[0] == context.partition_key
        )
        fan_in = context.has_asset_partitions and not same_partition
        frames, consumed, missing, unsafe = [], [], [], []
        for key in keys:
            try:
                path = partition_file(warehouse, asset, key)
            except UnsafeNameError:
                if not fan_in:
                    raise
                unsafe.append(key)  # a partition added by hand with a name no path may have
                continue
            if not path.exists():
                if fan_in:
                    missing.append(key)
                    continue
                raise FileNotFoundError(
                    f"{path}: asset {asset} partition {key or UNPARTITIONED} has not been "
                    "materialised yet"
                )
            frames.append(read_table(path))
            consumed.append({"asset": asset, "partition": key, "sha256": sha256_file(path)})
        step_key = context.step_context.step.key if context.step_context is not None else ""
        run_id = context.step_context.run_id if context.step_context is not None else ""
        add_consumed(run_id, step_key, consumed)
        if unsafe:
            context.log.warning(f"{asset}: skipping {len(unsafe)} partition(s) whose names are "
                                "refused as paths: " + ", ".join(map(repr, unsafe[:10])))
        if missing:
            context.log.warning(
                f"{asset}: skipping {len(missing)} partition(s) not materialised yet: "
                + ", ".join(missing[:10])
            )
        if fan_in and not frames:
            # e.g. no baseline trained yet: the consumer gets an empty table and decides
            context.log.warning(f"{warehouse / asset}: no partition materialised yet")
            return pd.DataFrame()
        if len(frames) == 1:
            return frames[0]
        return pd.concat(frames, ignore_index=True)


def _reused_digest(obj: pd.DataFrame, path: Path) -> str | None:
    """The file's sha256 when ``obj`` is the table already stored at ``path`` (a reused output,
    marked by ``reuse.REUSED_ATTR``) and the file still has it; None means write it."""
    from h2r_pipeline.storage.reuse import REUSED_ATTR

    expected = obj.attrs.get(REUSED_ATTR)
    if not expected or not path.is_file():
        return None
    return expected if sha256_file(path) == expected else None


def _code_version(context: dg.OutputContext) -> str | None:
    """The asset's code version (set on every asset from its domain modules' source hash)."""
    step_context = context.step_context
    if step_context is None:
        return None
    try:
        return step_context.job_def.asset_layer.get(context.asset_key).code_version
    except Exception:  # noqa: BLE001 - best effort, lineage still records the rest
        return None


def _step_start_time(context: dg.OutputContext) -> float | None:
    """When this step started, from the instance's event log (None outside a real run)."""
    step_context = context.step_context
    if step_context is None:
        return None
    try:
        records = step_context.instance.all_logs(
            context.run_id, of_type=dg.DagsterEventType.STEP_START
        )
    except Exception:  # noqa: BLE001
        return None
    for rec in records:
        if rec.step_key == context.step_key:
            return rec.timestamp
    return None


def _run_config_for(context: dg.OutputContext) -> dict | None:
    step_context = context.step_context
    if step_context is None:
        return None
    try:
        op_config = step_context.op_config
    except Exception:  # noqa: BLE001
        return None
    return json_config(op_config)


def json_config(op_config) -> dict | None:
    """An op config as plain JSON values, as the lineage table records it (None if it has none
    or cannot be written as JSON)."""
    if op_config is None:
        return None
    try:
        return json.loads(json.dumps(op_config, default=str))
    except TypeError:
        return None


def _artifacts_from_metadata(context: dg.OutputContext) -> list[dict]:
    """The artifacts the asset listed in its ``Output`` metadata (or the IO manager logged)."""
    meta: dict = {}
    try:
        meta.update(context.output_metadata or {})
    except Exception:  # noqa: BLE001 - contexts built by hand in tests may lack it
        pass
    if hasattr(context, "get_logged_metadata"):
        meta.update(context.get_logged_metadata() or {})
    value = meta.get(ARTIFACTS_METADATA_KEY)
    if value is None:
        return []
    raw = getattr(value, "value", value)
    if isinstance(raw, str):
        raw = json.loads(raw)
    if isinstance(raw, dict):
        raw = raw.get("files", [])
    return [a for a in raw if isinstance(a, dict) and "path" in a and "sha256" in a]
