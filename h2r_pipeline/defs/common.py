"""Shared pieces of the Dagster layer: partitions, resources, code versions, metadata helpers."""


from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline.settings import DataPaths, data_root, default_profile
from h2r_pipeline.storage.artifacts import manifest_digest, source_digest
from h2r_pipeline.storage.io_manager import (
    ARTIFACTS_METADATA_KEY,
    LINEAGE_METADATA_KEY,
    json_config,
)
from h2r_pipeline.vocabulary import PRIMITIVES

#: One dynamic partition per batch folder in data/raw/ (the sensor adds new ones).
video_batches = dg.DynamicPartitionsDefinition(name="video_batches")
#: The robot primitives, for policies and their evaluation.
robot_actions = dg.StaticPartitionsDefinition(list(PRIMITIVES))

GROUP_INGEST = "ingest"
GROUP_VIDEO = "video_understanding"
GROUP_ACTION = "action_understanding"
GROUP_ROBOT = "robot_imitation"
GROUP_EVAL = "evaluation"
GROUP_REPORTS = "reports"
#: the DRL comparison (Table 7, Figs. 12-14): its runs, table and curves
GROUP_DRL = "drl_comparison"


class H2RPaths(dg.ConfigurableResource):
    """Where the pipeline reads and writes; empty ``root`` means ``$H2R_DATA_ROOT`` or ``data/``."""

    root: str = ""

    @property
    def data(self) -> DataPaths:
        return DataPaths(Path(self.root).resolve() if self.root else data_root())


class H2RProfile(dg.ConfigurableResource):
    """Run profile for expensive steps: smoke (tests), quick (demo), paper (GPU)."""

    name: str = ""

    @property
    def value(self) -> str:
        return self.name or default_profile()


def code_version(*module_names: str) -> str:
    """A code version from the source files of the domain modules an asset calls.

    Changing any of those modules changes the version, so Dagster marks the asset stale and the
    caches keyed on it are invalidated; unrelated edits leave it unchanged. The files are read,
    not imported, so loading the definitions stays cheap (torch is imported only by the steps
    that need it).
    """
    return source_digest(*module_names)


#: decimals shown in metadata tables (a BLEU of 5.37e-155 reads 0.0)
TABLE_DECIMALS = 3


def _cell(value):
    """A table cell the UI shows as is: floats rounded, NaN and None empty, the rest text."""
    import math

    import numpy as np

    if value is None or (isinstance(value, float | np.floating) and math.isnan(value)):
        return None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return round(float(value), TABLE_DECIMALS)
    return str(value)


def markdown_preview(df: pd.DataFrame, rows: int = 10) -> dg.MetadataValue:
    """The first rows as a table the asset page shows inline, floats rounded to
    ``TABLE_DECIMALS`` (the name is kept from when this was a markdown table)."""
    from h2r_pipeline.storage.column_schema import table_schema

    head = df.head(rows)
    records = [dg.TableRecord({c: _cell(v) for c, v in zip(map(str, head.columns), r, strict=True)})
               for r in head.itertuples(index=False)]
    return dg.MetadataValue.table(records, schema=table_schema(head))


#: folder under the instance's local compute-log directory that holds the pictures the
#: webserver serves (its ``/logs/`` route), so that they show inline on the asset page
PICTURES_DIR = "h2r_pictures"


def picture_metadata(context: dg.AssetExecutionContext | dg.OpExecutionContext, png: Path,
                     name: str = "") -> dg.MetadataValue:
    """A PNG shown inline on the asset page, no wider than the page's cell, and linked to
    itself at full size.

    Dagster 1.13 draws markdown metadata inline only under 1,000 characters, so a picture is
    referenced by URL rather than embedded: it is copied into the instance's local compute-log
    directory, which the webserver serves under ``/logs/<path>/<extension>``. A picture wider
    than ``visualization.CELL_WIDTH`` is shown shrunk to it (the UI does not scale pictures
    down: it cuts them off), and the full-size copy is the link's target. Without a local
    compute-log manager (e.g. an ephemeral instance) the PNG is embedded as a data URI instead,
    which the UI shows behind "[Show Markdown]".
    """
    import re

    from h2r_pipeline.storage.atomic import atomic_write_bytes
    from h2r_pipeline.visualization import CELL_WIDTH, fit_width_png

    png = Path(png)
    manager = context.instance.compute_log_manager
    # the local manager's own method maps a log key to the file the /logs/ route serves
    local_path = getattr(manager, "get_captured_local_path", None)
    if local_path is None:
        return image_metadata(png)
    stem = re.sub(r"[^A-Za-z0-9_-]+", "_", f"{context.op.name}_{name or png.stem}")[:74]
    data = png.read_bytes()
    inline = fit_width_png(data, CELL_WIDTH)
    full = stem
    if inline is not data:
        full = f"{stem}_full"
        atomic_write_bytes(Path(local_path([PICTURES_DIR, context.run.run_id, full], "png")),
                           data)
    atomic_write_bytes(Path(local_path([PICTURES_DIR, context.run.run_id, stem], "png")),
                       inline)
    return dg.MetadataValue.md(picture_markdown(context.run.run_id, stem, name or png.stem,
                                                full))


def picture_markdown(run_id: str, stem: str, alt: str, full: str | None = None) -> str:
    """Markdown of a picture stored by :func:`picture_metadata` (under 1,000 characters),
    linked to its full-size copy ``full`` (itself when None)."""
    url = f"/logs/{PICTURES_DIR}/{run_id}"
    return f"[![{alt}]({url}/{stem}/png)]({url}/{full or stem}/png)"


def data_relative(path: str | Path) -> str:
    """``path`` relative to the data root when it lies inside it (how pages name artifacts, so
    that they read the same on every machine), else as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(data_root().resolve()))
    except ValueError:
        return str(p)


def _relative_files(files: list[dict]) -> list[dict]:
    return [{**f, "path": data_relative(f["path"])} for f in files]


def artifact_metadata(folders: list[Path]) -> dict:
    """Metadata listing artifact folders (relative to the data root) with their manifest
    hashes (the IO manager's lineage reads the ``artifacts`` key)."""
    files = [{"path": str(f), "sha256": manifest_digest(f)} for f in folders if f.exists()]
    return {ARTIFACTS_METADATA_KEY: dg.MetadataValue.json({"files": _relative_files(files)})}


def file_artifact_metadata(paths: list[Path]) -> dict:
    """Metadata listing single artifact files (relative to the data root) with their hashes."""
    from h2r_pipeline.storage.atomic import sha256_file

    files = [{"path": str(p), "sha256": sha256_file(p)} for p in paths if p.exists()]
    return {ARTIFACTS_METADATA_KEY: dg.MetadataValue.json({"files": _relative_files(files)})}


def image_metadata(path: Path) -> dg.MetadataValue:
    """A PNG shown inline on the asset's page (markdown with the image as a data URI)."""
    import base64

    data = base64.b64encode(Path(path).read_bytes()).decode()
    return dg.MetadataValue.md(f"![{Path(path).stem}](data:image/png;base64,{data})")


def reuse_stored(
    context: dg.AssetExecutionContext,
    files: list | tuple = (),
    sources: dict[str, str] | None = None,
    output_name: str | None = None,
) -> dg.Output | None:
    """The partition's stored output when nothing it is a function of has changed, else None.

    Call it at the top of an asset body, after Dagster loaded the inputs: the key is the sha256 of
    every upstream partition the IO manager read, of each model/policy file in ``files``, each
    fingerprint in ``sources`` (``{name: digest}``, e.g. a raw folder's), the asset's code version
    and its run config. On a hit (equal to the latest lineage row of the partition, table and
    artifacts intact) the stored table is returned with the previous materialisation's metadata
    and ``reused_from_run``; the IO manager records lineage without rewriting it and sets
    ``reused: True``. ``files``, ``sources`` and the config reach the lineage row either way,
    as the output's ``lineage`` metadata. The IO manager's ``recompute`` setting
    (``$H2R_RECOMPUTE`` by default) or the run tag ``h2r/recompute`` (``1`` or asset names)
    forces a recompute.
    """
    from h2r_pipeline.storage import reuse

    outputs = context.assets_def.keys_by_output_name
    if output_name is None:  # the asset's own output (an asset check has another)
        output_name = next(n for n, k in outputs.items() if k == context.asset_key)
    key = outputs[output_name]
    asset = key.to_python_identifier()
    extra = _file_inputs(files) + reuse.extra_inputs((), sources)
    config = json_config(context.op_config)
    context.add_output_metadata(
        {LINEAGE_METADATA_KEY: dg.MetadataValue.json({"config": config, "inputs": extra})},
        output_name=output_name)
    store = getattr(context.resources, "io_manager", None)
    if not isinstance(store, reuse.OutputStore):
        return None  # an IO manager that keeps no lineage: nothing to reuse
    if store.forces_recompute(asset) or reuse.force_recompute(
            asset, context.run.tags.get(reuse.RECOMPUTE_TAG)):
        context.log.info(f"{asset}: recompute forced")
        return None
    partition = context.partition_key if context.has_partition_key else None
    stored = store.stored_output(asset, partition)
    inputs = reuse.merge_inputs(store.loaded_inputs(context.op_def.name), extra)
    why = reuse.miss_reason(stored, context.assets_def.code_versions_by_key.get(key), config,
                            inputs)
    if why is not None:
        context.log.info(f"{asset}: computing ({why})")
        return None
    meta = _previous_metadata(context, key, partition)
    origin = meta.pop("reused_from_run", None)
    origin = getattr(origin, "value", origin) or stored.run_id
    meta.update({
        "reused_from_run": origin,
        ARTIFACTS_METADATA_KEY: dg.MetadataValue.json({"files": _relative_files(
            stored.artifacts)}),
    })
    context.log.info(f"{asset}: inputs, code version, config and model files unchanged; "
                     f"reusing {stored.path} from run {origin[:8]}")
    return dg.Output(store.read_stored(stored), output_name=output_name, metadata=meta)


def _file_inputs(files: list | tuple) -> list[dict]:
    """Lineage input records of model/policy files: an ``(asset, partition, path)`` entry
    under the asset whose card lists the file, a bare path as a ``file``; paths relative to
    the data root, so that the record reads the same on every machine."""
    from h2r_pipeline.storage.reuse import file_sha256

    records = []
    for f in files:
        if isinstance(f, tuple):
            asset, partition, path = f
            records.append({"asset": asset, "partition": partition,
                            "file": data_relative(path), "sha256": file_sha256(path)})
        else:
            records.append({"asset": "file", "partition": data_relative(f),
                            "sha256": file_sha256(f)})
    return records


def config_lineage(context: dg.AssetExecutionContext) -> dict[str, dg.MetadataValue]:
    """The step's run config and the upstream partitions it read as the output's ``lineage``
    metadata, for an asset that does not call :func:`reuse_stored` (which records it itself)."""
    from h2r_pipeline.storage import reuse

    store = getattr(context.resources, "io_manager", None)
    inputs = store.loaded_inputs(context.op_def.name) \
        if isinstance(store, reuse.OutputStore) else []
    return {LINEAGE_METADATA_KEY: dg.MetadataValue.json(
        {"config": json_config(context.op_config), "inputs": inputs})}


#: metadata the IO manager adds itself on every write, and the lineage key set above
_IO_MANAGER_KEYS = {"path", "sha256", "dagster/row_count", "dagster/column_schema", "duckdb_view",
                    "reused", LINEAGE_METADATA_KEY}


def _previous_metadata(context: dg.AssetExecutionContext, key: dg.AssetKey,
                       partition: str | None) -> dict:
    """The asset's own metadata of the partition's latest materialisation (empty if unknown)."""
    records = context.instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=key, asset_partitions=[partition] if partition else None),
        limit=1,
    ).records
    if not records or records[0].asset_materialization is None:
        return {}
    meta = dict(records[0].asset_materialization.metadata)
    return {k: v for k, v in meta.items() if k not in _IO_MANAGER_KEYS}


