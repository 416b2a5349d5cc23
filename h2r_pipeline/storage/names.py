"""Names that become paths: batch names, partition keys, video ids and asset names, checked once.

Every folder and file the pipeline reads or writes under the data root is built from one of
these names (``raw/<batch>``, ``warehouse/<asset>/<partition>.parquet``,
``artifacts/<asset>/<partition>/<video_id>``). A name such as ``../../escape`` would leave the
data root, and ``bad name!`` or ``ünï`` make folders that shells, URLs and SQL views handle badly,
so each is checked here, before any path is built from it, and refused with an error that names
the name, what it is and the rule.
"""

from __future__ import annotations

import re

#: a batch name (a dynamic partition key, a folder under ``raw/``): an ASCII letter or digit,
#: then up to 63 ASCII letters, digits, ``_`` or ``-``
BATCH_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
#: a video id (a folder under an artifact partition): as a batch name, and also ``.`` inside,
#: never ``..``, and ``_`` first; never ``-`` first (a shell would read an option); up to 128
#: characters
VIDEO_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,127}$")
#: an asset name (a warehouse folder and a DuckDB view): a Python/SQL identifier
ASSET_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,127}$")
#: multi-dimensional partition keys join one key per dimension with this character
MULTI_KEY_SEPARATOR = "|"
#: the partition folder/file name of an unpartitioned asset
UNPARTITIONED = "_all"

RULES = {
    "batch name": "1-64 ASCII letters, digits, '_' or '-', starting with a letter or digit",
    "partition key": "one batch-name-like key per dimension (1-64 ASCII letters, digits, '_' or "
                     "'-', starting with a letter or digit), joined by '|'",
    "video id": "1-128 ASCII letters, digits, '.', '_' or '-', not starting with '.' or '-' "
                "and without '..'",
    "asset name": "an identifier: ASCII letters, digits and '_', not starting with a digit",
}


class UnsafeNameError(ValueError):
    """A name that may not become part of a path; ``kind`` says which sort of name it is."""

    def __init__(self, kind: str, name: object) -> None:
        self.kind = kind
        self.name = name
        super().__init__(f"{kind} {name!r} refused: a {kind} must be {RULES[kind]}")


def _check(kind: str, name: object, pattern: re.Pattern[str]) -> str:
    if not isinstance(name, str) or not pattern.fullmatch(name) or ".." in name:
        raise UnsafeNameError(kind, name)
    return name


def check_batch_name(name: object) -> str:
    """``name`` if it is a valid batch name, else :class:`UnsafeNameError`."""
    return _check("batch name", name, BATCH_NAME)


def check_partition_key(key: object) -> str:
    """``key`` if every ``|``-separated part of it is a valid batch-like name."""
    if not isinstance(key, str):
        raise UnsafeNameError("partition key", key)
    for part in key.split(MULTI_KEY_SEPARATOR):
        if not BATCH_NAME.fullmatch(part):
            raise UnsafeNameError("partition key", key)
    return key


def check_video_id(video_id: object) -> str:
    """``video_id`` if it is a valid video id, else :class:`UnsafeNameError`."""
    return _check("video id", video_id, VIDEO_ID)


def check_asset_name(asset: object) -> str:
    """``asset`` if it is a valid asset name, else :class:`UnsafeNameError`."""
    return _check("asset name", asset, ASSET_NAME)


def is_batch_name(name: object) -> bool:
    """True when ``name`` would pass :func:`check_batch_name`."""
    try:
        check_batch_name(name)
    except UnsafeNameError:
        return False
    return True
