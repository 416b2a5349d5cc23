"""Crash-safe file writes: write to a temporary file beside the target, fsync, then rename.

A reader (or a re-run after SIGKILL) sees either the old complete file or the new complete file,
never a half-written one; stray temporary files carry a ``.tmp-`` prefix and are ignored by globs.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

TMP_PREFIX = ".tmp-"


@contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success rename it onto the target.

    The temporary name keeps the target's suffix (or ``suffix``, for a target without one) so
    that writers which infer a format from the extension (OpenCV, PyArrow, PNG writers) behave
    the same.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, suffix=target.suffix if suffix is None
                               else suffix, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp_path, 0o644)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def stage_file(target: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a hidden temporary file beside ``target``, fsync it and return it.

    The first half of :func:`atomic_path`, for writers that must do something (commit a
    lineage row) between writing and :func:`publish_file`; the temporary is removed if
    ``write`` fails, and a kill leaves it hidden for :func:`remove_stale_temporaries`.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target.parent, recursive=False)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, suffix=target.suffix, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp_path, 0o644)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return tmp_path


def publish_file(staged: Path, target: str | os.PathLike[str]) -> None:
    """Rename a file from :func:`stage_file` onto ``target`` (atomic on one file system)."""
    os.replace(staged, target)


def atomic_write_bytes(target: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically and return the target path."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def atomic_write_text(target: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``target`` atomically and return the target path."""
    return atomic_write_bytes(target, text.encode())


def atomic_write_with(target: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``target`` atomically."""
    with atomic_path(target) as tmp:
        write(tmp)
    return Path(target)


def sha256_file(path: str | os.PathLike[str], chunk_size: int = 1 << 20) -> str:
    """Hex sha256 of a file, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_size):
            h.update(block)
    return h.hexdigest()


#: a temporary untouched this long belongs to a killed writer (a live writer keeps touching
#: its file or folder); younger ones may be another run's work in progress and are kept
STALE_AFTER_S = 3600.0


def remove_stale_temporaries(folder: str | os.PathLike[str], max_age_s: float = STALE_AFTER_S,
                             recursive: bool = True) -> int:
    """Delete leftover ``.tmp-*`` files, folders and lock files below ``folder`` that have not
    been modified for ``max_age_s`` seconds (a killed writer's); return how many went.

    A lock file is removed only when no process holds it. Writers call this on the folder they
    write into (``stage_file``, ``artifacts.atomic_dir``), so leftovers do not pile up.
    """
    import shutil
    import time

    from filelock import FileLock, Timeout

    root = Path(folder)
    if not root.is_dir():
        return 0
    found = root.rglob(f"{TMP_PREFIX}*") if recursive else root.glob(f"{TMP_PREFIX}*")
    cutoff = time.time() - max_age_s
    n = 0
    for p in sorted(found, key=lambda q: len(q.parts), reverse=True):
        try:
            if p.lstat().st_mtime > cutoff:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            elif p.suffix == ".lock":
                try:
                    with FileLock(str(p), timeout=0):
                        p.unlink(missing_ok=True)
                except Timeout:
                    continue  # held by a live process
            else:
                p.unlink(missing_ok=True)
        except FileNotFoundError:
            continue  # removed with its folder, or by another cleaner
        n += 1
    return n


def atomic_torch_save(obj: object, target: str | os.PathLike[str]) -> Path:
    """``torch.save`` to ``target`` atomically (checkpoints are never seen half-written)."""
    import torch

    with atomic_path(target) as tmp:
        torch.save(obj, tmp)
    return Path(target)
