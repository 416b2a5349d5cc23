"""Skip unchanged work: reuse an asset partition's stored output when nothing it depends on changed.

An output is a function of its inputs (the sha256 of each upstream partition the IO manager
loaded, plus the sha256 of the model and policy files or source folders the asset declares),
its code version and its run config. The lineage table already records exactly these for every
table the IO manager wrote, so the output stored by the latest lineage rows of a partition can be
reused when the current values are equal, the Parquet file still has the recorded sha256, and
every artifact recorded beside it (crop folders, rollout videos) is still intact. Anything else
is a miss with a reason, and the asset recomputes. The IO manager keeps a copy of those latest
rows beside the Parquet file, so the decision costs no DuckDB connection.

Nothing here knows Dagster; ``h2r_pipeline.defs.common.reuse_stored`` is the asset-side adapter,
and the IO manager (``storage.io_manager``) writes the copy of the latest rows this module reads.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from h2r_pipeline.storage.artifacts import MANIFEST, read_manifest
from h2r_pipeline.storage.atomic import atomic_write_text, sha256_file
from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.names import UNPARTITIONED, check_asset_name, check_partition_key

#: environment variable forcing a recompute: ``1``/``all``/``true``, or comma-separated asset names
RECOMPUTE_ENV = "H2R_RECOMPUTE"
#: the same as a Dagster run tag (settable in the UI's launchpad)
RECOMPUTE_TAG = "h2r/recompute"
#: ``DataFrame.attrs`` key a reused table carries, so the IO manager does not rewrite the file
REUSED_ATTR = "h2r_reused_sha256"


@dataclass(frozen=True)
class StoredOutput:
    """The latest stored output of one asset partition, as the lineage table describes it."""

    run_id: str
    path: Path
    sha256: str
    code_version: str | None
    config: dict | None
    inputs: list[dict]
    artifacts: list[dict] = field(default_factory=list)


@runtime_checkable
class OutputStore(Protocol):
    """What the reuse decision asks of the store that keeps the outputs (the IO manager)."""

    def forces_recompute(self, asset: str) -> bool:
        """True when the store's settings ask to recompute ``asset``."""

    def loaded_inputs(self, op_name: str) -> list[dict]:
        """The upstream partitions the store loaded for this run's op: [{asset, partition, sha256}]."""

    def stored_output(self, asset: str, partition: str | None) -> StoredOutput | None:
        """The latest stored output of ``asset``/``partition``."""

    def read_stored(self, stored: StoredOutput):
        """The stored table, marked as reused so that the store does not rewrite it."""


def force_recompute(asset: str, value: str | None) -> bool:
    """True when ``value`` (the env var or run tag) asks to recompute ``asset``."""
    if not value:
        return False
    names = {v.strip() for v in value.split(",") if v.strip()}
    return bool(names & {"1", "all", "true", "yes", asset})


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a model or policy file; a folder (a policy directory) hashes the names and
    hashes of all its files. Read every time: these files are small, and a timestamp can miss a
    rewrite within the filesystem's clock tick."""
    p = Path(path)
    if not p.is_dir():
        return sha256_file(p)
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0" + sha256_file(f).encode())
    return h.hexdigest()


def folder_fingerprint(folder: str | os.PathLike[str],
                       hashes: dict[str, str] | None = None) -> str:
    """An exact fingerprint of a source folder: every entry's name and type, and the size and
    sha256 of every regular file's content.

    Used for raw batch folders. A file replaced in place with the same size and modification
    time (``cp -p``, ``rsync --inplace -t``) changes it, as do adding, removing or renaming a
    file. A file's times are left out: they neither prove nor disprove a change of content.
    Entries that cannot be read as files never stop it: a symbolic link contributes its target
    text and what ``stat`` says about the target (or the error: missing, a loop), a FIFO,
    socket or device only its type (it is never opened), a folder its name. ``hashes``, when
    given, is filled with ``{file name: sha256}`` of the regular files, so a scan need not read
    them again. Reading every file costs what the scan's own hashing costs; probing (decoding)
    is what reuse saves.
    """
    h = hashlib.sha256()
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        h.update(_entry_fingerprint(entry, hashes).encode() + b"\n")
    return h.hexdigest()


def _entry_fingerprint(entry: os.DirEntry, hashes: dict[str, str] | None) -> str:
    import stat

    try:
        st = entry.stat(follow_symlinks=False)
    except OSError as exc:  # removed since the listing
        return f"{entry.name}\0gone\0{exc.errno}"
    if stat.S_ISLNK(st.st_mode):
        try:
            target = os.readlink(entry.path)
        except OSError as exc:
            target = f"error {exc.errno}"
        try:
            t = os.stat(entry.path)
            seen = f"{stat.S_IFMT(t.st_mode)}\0{t.st_size}\0{t.st_mtime_ns}\0{t.st_ctime_ns}"
        except OSError as exc:  # dangling (ENOENT) or looping (ELOOP)
            seen = f"error {exc.errno}"
        return f"{entry.name}\0l\0{target}\0{seen}"
    if stat.S_ISDIR(st.st_mode):
        return f"{entry.name}\0d"
    if not stat.S_ISREG(st.st_mode):  # FIFO, socket, device: opening one could block
        return f"{entry.name}\0special {stat.S_IFMT(st.st_mode)}"
    try:
        digest = sha256_file(entry.path)
    except OSError as exc:  # unreadable (permissions) or removed meanwhile
        return f"{entry.name}\0f\0{st.st_size}\0error {exc.errno}"
    if hashes is not None:
        hashes[entry.name] = digest
    return f"{entry.name}\0f\0{st.st_size}\0{digest}"


def extra_inputs(files: list | tuple = (), sources: dict[str, str] | None = None) -> list[dict]:
    """Lineage input records of model/policy files (hashed now) and source fingerprints."""
    records = [{"asset": "file", "partition": str(Path(f).resolve()), "sha256": file_sha256(f)}
               for f in files]
    return records + [{"asset": "source", "partition": name, "sha256": digest}
                      for name, digest in (sources or {}).items()]


def merge_inputs(inputs: list[dict], more: list[dict]) -> list[dict]:
    """``inputs`` with ``more`` added; a record naming the same (asset, partition) as an
    earlier one replaces it."""
    merged = {(r["asset"], r["partition"]): dict(r) for r in inputs}
    for rec in more:
        merged.pop((rec["asset"], rec["partition"]), None)
        merged[(rec["asset"], rec["partition"])] = dict(rec)
    return list(merged.values())


def latest_file(warehouse: Path, asset: str, partition: str | None) -> Path:
    """The hidden file beside a partition's Parquet holding its latest lineage rows (JSON)."""
    name = check_partition_key(partition) if partition is not None else UNPARTITIONED
    return warehouse / check_asset_name(asset) / f".{name}.lineage.json"


def write_latest(warehouse: Path, asset: str, partition: str | None,
                 records: list[LineageRecord]) -> None:
    """Keep the lineage rows of the partition's latest write beside it, so deciding whether it
    can be reused needs no DuckDB connection (:func:`latest_stored`)."""
    from dataclasses import asdict

    atomic_write_text(latest_file(warehouse, asset, partition),
                      json.dumps([asdict(r) for r in records], default=str))


def _canonical_inputs(inputs: list[dict]) -> list[tuple]:
    return sorted((str(i.get("asset")), str(i.get("partition")), str(i.get("sha256")))
                  for i in inputs)


def _canonical(value: object) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def latest_stored(catalog: Catalog, asset: str, partition: str | None) -> StoredOutput | None:
    """The output recorded by the latest lineage rows of ``asset``/``partition``, with its artifacts.

    Read from the copy the IO manager keeps beside the Parquet file (no DuckDB connection);
    the lineage table is asked only when that copy is missing (a warehouse written before it).
    """
    copy = latest_file(catalog.warehouse, asset, partition)
    if copy.is_file():
        try:
            rows = json.loads(copy.read_text())
            table = next(r for r in rows if r["kind"] == "table")
            return StoredOutput(
                run_id=table["run_id"], path=Path(table["output_path"]), sha256=table["sha256"],
                code_version=table["code_version"], config=table["config"],
                inputs=table["inputs"] or [],
                artifacts=[{"path": r["output_path"], "sha256": r["sha256"]}
                           for r in rows if r["kind"] == "artifact"],
            )
        except (OSError, ValueError, KeyError, StopIteration):
            pass  # unreadable copy: ask the lineage table
    return _latest_from_lineage(catalog, asset, partition)


def _latest_from_lineage(catalog: Catalog, asset: str, partition: str | None) -> StoredOutput | None:
    if not catalog.db_path.exists():
        return None
    with catalog.connect(read_only=True) as con:
        tables = {r[0] for r in con.execute(
            "SELECT table_name FROM information_schema.tables").fetchall()}
        if "lineage" not in tables:
            return None
        row = con.execute(
            "SELECT run_id, output_path, sha256, code_version, config, inputs FROM lineage "
            "WHERE asset = ? AND partition IS NOT DISTINCT FROM ? AND kind = 'table' "
            "ORDER BY finished_at DESC LIMIT 1",
            [asset, partition],
        ).fetchone()
        if row is None:
            return None
        arts = con.execute(
            "SELECT output_path, sha256 FROM lineage WHERE run_id = ? AND asset = ? "
            "AND partition IS NOT DISTINCT FROM ? AND kind = 'artifact'",
            [row[0], asset, partition],
        ).fetchall()
    return StoredOutput(
        run_id=row[0], path=Path(row[1]), sha256=row[2], code_version=row[3],
        config=json.loads(row[4]) if row[4] else None,
        inputs=json.loads(row[5]) if row[5] else [],
        artifacts=[{"path": a[0], "sha256": a[1]} for a in arts],
    )


def artifact_problem(artifact: dict) -> str | None:
    """Why a recorded artifact is no longer what lineage says, or None when it is intact.

    A folder is checked by its manifest's hash and the presence of every file it lists; a file
    by its own hash.
    """
    path = Path(artifact["path"])
    if path.is_dir():
        manifest = read_manifest(path)
        if manifest is None:
            return f"{path}: artifact folder has no readable {MANIFEST}"
        if sha256_file(path / MANIFEST) != artifact["sha256"]:
            return f"{path}: artifact folder was rewritten"
        missing = [f for f in manifest.get("files", {}) if not (path / f).is_file()]
        if missing:
            return f"{path}: artifact file {missing[0]} is missing"
        return None
    if not path.is_file():
        return f"{path}: artifact is missing"
    if file_sha256(path) != artifact["sha256"]:
        return f"{path}: artifact changed"
    return None


def miss_reason(stored: StoredOutput | None, code_version: str | None, config: dict | None,
                inputs: list[dict]) -> str | None:
    """Why ``stored`` cannot stand for the output of (code_version, config, inputs); None if it can."""
    if stored is None:
        return "no stored output"
    if stored.code_version != code_version:
        return f"code version changed ({stored.code_version} -> {code_version})"
    if _canonical(stored.config or {}) != _canonical(config or {}):
        return "run config changed"
    old, new = _canonical_inputs(stored.inputs), _canonical_inputs(inputs)
    if old != new:
        changed = sorted({f"{a}[{p}]" for a, p, _ in set(old) ^ set(new)})
        return "inputs changed: " + ", ".join(changed[:5])
    if not stored.path.is_file():
        return f"{stored.path}: stored table is missing"
    if sha256_file(stored.path) != stored.sha256:
        return f"{stored.path}: stored table changed on disk"
    for art in stored.artifacts:
        problem = artifact_problem(art)
        if problem:
            return problem
    return None
