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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import dagster as dg
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import PrivateAttr

from h2r_pipeline.settings import DataPaths, data_root
from h2r_pipeline.storage.atomic import (
    publish_file,
    remove_stale_temporaries,
    sha256_file,
    stage_file,
)
from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.column_schema import table_schema
from h2r_pipeline.storage.names import (
    UNPARTITIONED,
    UnsafeNameError,
    check_asset_name,
    check_partition_key,
)
from h2r_pipeline.storage.reuse import (
    RECOMPUTE_ENV,
    REUSED_ATTR,
    StoredOutput,
    force_recompute,
    latest_stored,
    merge_inputs,
    write_latest,
)

#: Output metadata key an asset may set to list binary artifacts for lineage: [{path, sha256}]
ARTIFACTS_METADATA_KEY = "artifacts"
#: Output metadata key the asset side (``defs.common.reuse_stored``) sets for lineage: the
#: op config and the inputs besides upstream tables (model files, source folders)
LINEAGE_METADATA_KEY = "lineage"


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


@dataclass
class _StepInputs:
    """The upstream partitions one step loaded, and when it loaded the first of them."""

    first_load: float
    records: list[dict] = field(default_factory=list)


class ParquetIOManager(dg.ConfigurableIOManager):
    """Stores DataFrame outputs as Parquet partitions and records lineage in DuckDB.

    Dagster makes a fresh copy of this resource for every run it sets up, so what it notes
    while loading a step's inputs (for the lineage row of that step's outputs) lives as long
    as the run and is held by this object only.
    """

    root: str = ""
    #: force recomputing: ``1``/``all`` or comma-separated asset names; None reads
    #: ``$H2R_RECOMPUTE`` when the run sets the resource up
    recompute: str | None = None

    _recompute: str = PrivateAttr(default="")
    _loaded: dict[str, _StepInputs] = PrivateAttr(default_factory=dict)
    _lock: threading.Lock = PrivateAttr(default_factory=threading.Lock)

    @property
    def paths(self) -> DataPaths:
        return DataPaths(Path(self.root).resolve() if self.root else data_root())

    @property
    def catalog(self) -> Catalog:
        return Catalog(self.paths.duckdb, self.paths.warehouse)

    def setup_for_execution(self, context: dg.InitResourceContext) -> None:
        """Resolve ``recompute`` and clear a killed writer's leftovers from the warehouse."""
        import os

        self._recompute = (os.environ.get(RECOMPUTE_ENV, "") if self.recompute is None
                           else self.recompute)
        remove_stale_temporaries(self.paths.warehouse)

    # --- what the asset side (defs.common.reuse_stored) asks of the store ----------------

    def forces_recompute(self, asset: str) -> bool:
        """True when this run's ``recompute`` setting names ``asset`` (or all assets)."""
        return force_recompute(asset, self._recompute)

    def loaded_inputs(self, op_name: str) -> list[dict]:
        """The upstream partitions this run loaded so far for op ``op_name``:
        [{asset, partition, sha256}]."""
        with self._lock:
            step = self._loaded.get(op_name)
            return [dict(r) for r in step.records] if step else []

    def stored_output(self, asset: str, partition: str | None) -> StoredOutput | None:
        """The output the latest lineage rows of ``asset``/``partition`` describe."""
        return latest_stored(self.catalog, asset, partition)

    def read_stored(self, stored: StoredOutput) -> pd.DataFrame:
        """The stored table, marked so that :meth:`handle_output` does not rewrite it."""
        df = read_table(stored.path)
        df.attrs[REUSED_ATTR] = stored.sha256
        return df

    # --- Dagster's IO manager interface ---------------------------------------------------

    def handle_output(self, context: dg.OutputContext, obj: Any) -> None:
        if obj is None:
            return
        if not isinstance(obj, pd.DataFrame):
            raise TypeError(
                f"asset {context.asset_key.to_user_string()} returned {type(obj).__name__}; "
                "the Parquet IO manager stores pandas DataFrames"
            )
        asset = context.asset_key.to_python_identifier()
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
                "dagster/column_schema": table_schema(obj, asset),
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
        lineage = _metadata_json(context, LINEAGE_METADATA_KEY) or {}
        with self._lock:
            step = self._loaded.get(context.op_def.name)
        inputs = merge_inputs(step.records if step else [], lineage.get("inputs") or [])
        common = dict(
            run_id=context.run_id, asset=asset, partition=partition,
            code_version=context.asset_spec.code_version, started_at=step.first_load if step
            else finished, finished_at=finished, inputs=inputs, config=lineage.get("config"))
        records = [LineageRecord(kind="table", output_path=str(path), sha256=digest,
                                 row_count=row_count, **common)]
        records += [LineageRecord(kind="artifact", output_path=a["path"], sha256=a["sha256"],
                                  row_count=None, **common)
                    for a in _artifacts_from_metadata(context, self.paths.root)]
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
        asset = context.asset_key.to_python_identifier()
        keys = list(context.asset_partition_keys) if context.has_asset_partitions else [None]
        # fan-in (an unpartitioned asset reading every batch) skips batches not materialised
        # yet; a single partition that is missing is an error naming the file
        same_partition = (
            len(keys) == 1 and context.has_partition_key and keys[0] == context.partition_key
        )
        fan_in = context.has_asset_partitions and not same_partition
        frames, consumed = self._read_partitions(context, asset, keys, fan_in)
        self._note_loaded(context.op_def.name, consumed)
        if fan_in and not frames:
            # e.g. no baseline trained yet: the consumer gets an empty table and decides
            context.log.warning(f"{self.paths.warehouse / asset}: no partition materialised yet")
            return pd.DataFrame()
        # a partition with no rows (e.g. a run outside the profile) adds no dtype information
        frames = [f for f in frames if len(f)] or frames[:1]
        if len(frames) == 1:
            return frames[0]
        return pd.concat(frames, ignore_index=True)

    def _read_partitions(self, context: dg.InputContext, asset: str, keys: list[str | None],
                         fan_in: bool) -> tuple[list[pd.DataFrame], list[dict]]:
        """Read the partitions ``keys`` of ``asset``; a fan-in skips (and warns about) missing
        ones and ones whose names no path may have, a single partition raises."""
        frames, consumed, missing, unsafe = [], [], [], []
        for key in keys:
            try:
                path = partition_file(self.paths.warehouse, asset, key)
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
        if unsafe:
            context.log.warning(f"{asset}: skipping {len(unsafe)} partition(s) whose names are "
                                "refused as paths: " + ", ".join(map(repr, unsafe[:10])))
        if missing:
            context.log.warning(
                f"{asset}: skipping {len(missing)} partition(s) not materialised yet: "
                + ", ".join(missing[:10])
            )
        return frames, consumed

    def _note_loaded(self, op_name: str, records: list[dict]) -> None:
        with self._lock:
            step = self._loaded.setdefault(op_name, _StepInputs(first_load=time.time()))
            step.records[:] = merge_inputs(step.records, records)


def _reused_digest(obj: pd.DataFrame, path: Path) -> str | None:
    """The file's sha256 when ``obj`` is the table already stored at ``path`` (a reused output,
    marked by ``reuse.REUSED_ATTR``) and the file still has it; None means write it."""
    expected = obj.attrs.get(REUSED_ATTR)
    if not expected or not path.is_file():
        return None
    return expected if sha256_file(path) == expected else None


def json_config(op_config) -> dict | None:
    """An op config as plain JSON values, as the lineage table records it (None if it has none
    or cannot be written as JSON)."""
    if op_config is None:
        return None
    try:
        return json.loads(json.dumps(op_config, default=str))
    except TypeError:
        return None


def _metadata_json(context: dg.OutputContext, key: str):
    """The plain value of output metadata ``key`` (set by the asset, or logged by this IO
    manager), JSON text decoded; None when absent."""
    meta = {**context.output_metadata, **context.get_logged_metadata()}
    value = meta.get(key)
    raw = getattr(value, "value", value)
    return json.loads(raw) if isinstance(raw, str) else raw


def _artifacts_from_metadata(context: dg.OutputContext, root: Path) -> list[dict]:
    """The artifacts the asset listed in its ``Output`` metadata (or the IO manager logged),
    paths relative to the data ``root`` (as the asset page shows them) made absolute."""
    raw = _metadata_json(context, ARTIFACTS_METADATA_KEY)
    if raw is None:
        return []
    if isinstance(raw, dict):
        raw = raw.get("files", [])
    return [{**a, "path": str(Path(root) / a["path"]) if not Path(a["path"]).is_absolute()
             else a["path"]}
            for a in raw if isinstance(a, dict) and "path" in a and "sha256" in a]
