"""Binary artifacts under ``<root>/artifacts/<asset>/<partition>/``: atomic folders and caching.

A per-item folder (the frames of one clip, the keyframes of one video) is written into a hidden
temporary folder and renamed into place when complete, with a ``manifest.json`` that lists each
file's sha256 and the cache key it was made from. A re-run with the same cache key (same input
hash, config and code version) reuses the folder instead of recomputing it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from filelock import FileLock

from h2r_pipeline.storage.atomic import (
    TMP_PREFIX,
    atomic_write_bytes,
    publish_file,
    remove_stale_temporaries,
    sha256_file,
)

MANIFEST = "manifest.json"
#: the lock file, one per folder of item folders, that serialises swapping an item into place
SWAP_LOCK = ".swap.lock"


def cache_key(**parts: Any) -> str:
    """A stable short hash of the named parts (input hashes, config, code version)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def source_digest(*module_names: str) -> str:
    """A short sha256 of the source files of ``module_names`` (read, not imported): a code
    version for caches of what those modules compute."""
    import importlib.util

    h = hashlib.sha256()
    for name in module_names:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ModuleNotFoundError(f"source_digest: no module named {name!r}")
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:12]


def read_manifest(folder: Path) -> dict | None:
    """The folder's manifest, or None when the folder is missing or incomplete."""
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def is_cached(folder: Path, key: str) -> bool:
    """True when ``folder`` is complete (every file its manifest lists is there) and was made
    from ``key``; a folder that lost a file is remade rather than reused."""
    manifest = read_manifest(folder)
    if manifest is None or manifest.get("cache_key") != key:
        return False
    return all((folder / name).is_file() for name in manifest.get("files", {}))


@contextmanager
def atomic_dir(target: Path, key: str, extra: Mapping[str, Any] | None = None) -> Iterator[Path]:
    """Yield a temporary folder; on success write its manifest and swap it onto ``target``.

    If the body raises (or the process dies), ``target`` keeps its previous complete content
    and the temporary folder is removed (or left hidden with the ``.tmp-`` prefix, for
    ``remove_stale_temporaries`` to delete later). The swap runs under the parent folder's
    file lock, so two runs writing the same folder at once (the same batch materialised twice)
    serialise; if the other run already left a complete folder made
    from the same ``key``, it is kept and this one's copy is dropped.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target.parent, recursive=False)  # a killed writer's leftovers
    tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{target.name}-", dir=target.parent))
    try:
        yield tmp
        files = {
            p.relative_to(tmp).as_posix(): sha256_file(p)
            for p in sorted(tmp.rglob("*"))
            if p.is_file() and p.name != MANIFEST
        }
        manifest = {"cache_key": key, "files": files, **(extra or {})}
        atomic_write_bytes(tmp / MANIFEST, json.dumps(manifest, indent=1).encode())
        # one lock per parent folder (held only for the swap), not a lock file per item
        with FileLock(str(target.parent / SWAP_LOCK)):
            if is_cached(target, key):
                shutil.rmtree(tmp, ignore_errors=True)
                return
            old = None
            if target.exists():
                old = target.parent / f"{TMP_PREFIX}old-{target.name}-{os.getpid()}"
                publish_file(target, old)
            publish_file(tmp, target)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def manifest_digest(folder: Path) -> str:
    """sha256 of a folder's manifest: one content hash for the whole folder."""
    return sha256_file(folder / MANIFEST)


def content_digest(paths: Iterable[str | os.PathLike[str]]) -> str:
    """One sha256 over the contents of ``paths`` (in order), for cache keys of what a step reads.

    A file inside a complete artifact folder is hashed by the sha256 its folder's manifest
    lists (written with it, so no re-reading of every frame); any other file is read. A file
    replaced by one with other content changes the digest even where its path does not.
    """
    h = hashlib.sha256()
    manifests: dict[Path, dict] = {}
    for raw in paths:
        p = Path(raw)
        if p.parent not in manifests:
            manifests[p.parent] = (read_manifest(p.parent) or {}).get("files", {})
        digest = manifests[p.parent].get(p.name) or sha256_file(p)
        h.update(f"{p}\0{digest}\n".encode())
    return h.hexdigest()


def content_digests(table: Any, by: str = "video_id", order: str = "frame_index",
                    column: str = "path") -> dict[str, str]:
    """:func:`content_digest` of each group's files (a clip table's frames per video, in frame
    order): a video replaced by another of the same length keeps its frame paths, not these."""
    return {str(v): content_digest(g.sort_values(order)[column])
            for v, g in table.groupby(by, sort=True)}


def write_records(path: Path, rows: list[dict]) -> None:
    """Write table rows as JSON with every float exact (``repr`` round-trips; pandas' ``to_json``
    keeps 10 digits, so a cached copy read back would differ from a freshly computed one)."""
    path.write_text(json.dumps(rows, default=_plain))


def read_records(path: Path) -> list[dict]:
    """Rows written by :func:`write_records`."""
    return json.loads(path.read_text())


def _plain(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


#: the rows of one item folder, stored beside its files by :func:`per_video_records`
RECORDS = "records.json"


@dataclass
class PerVideoResult:
    """What :func:`per_video_records` produced: every item's rows (in item order), the item
    folders and how many of them were reused."""

    rows: list[dict] = field(default_factory=list)
    folders: list[Path] = field(default_factory=list)
    reused: int = 0


def per_video_records(
    items: Mapping[str, tuple[Path, str]],
    make: Callable[[str, Path, Path], list[dict]],
    records: str = RECORDS,
    log: Callable[[str], object] | None = None,
) -> PerVideoResult:
    """One cached, crash-safe folder per item (video), and the table rows each item made.

    ``items`` maps an item id to ``(folder, cache key)``. A folder that is complete and was
    made from its key is reused (its rows read back from ``records``); otherwise
    ``make(item_id, tmp, folder)`` writes the item's files into the temporary folder ``tmp``
    and returns its rows (which name files by their final path under ``folder``); the rows are
    stored beside them and the folder swapped into place (:func:`atomic_dir`), so a crash
    leaves the previous complete folder or none. ``log`` gets one line per item made.
    """
    out = PerVideoResult()
    for i, (item, (folder, key)) in enumerate(items.items(), start=1):
        if is_cached(folder, key):
            rows = read_records(folder / records)
            out.reused += 1
        else:
            with atomic_dir(folder, key) as tmp:
                rows = make(item, tmp, folder)
                write_records(tmp / records, rows)
            if log is not None:
                log(f"[{i}/{len(items)}] {item}: {len(rows)} rows")
        out.rows.extend(rows)
        out.folders.append(folder)
    return out
