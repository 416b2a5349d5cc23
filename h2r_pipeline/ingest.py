"""Admission of a video batch: which demonstrations enter the pipeline and why others do not.

A batch is one folder with video files and an ``annotations.csv`` (one row per video, its
ground-truth command). ``scan_batch`` validates both and returns two tables: the accepted
videos with their header facts and hash (the ``raw_videos`` asset) and the rejected files with a
reason code from ``REJECTION_REASONS`` (the ``rejected_videos`` asset). One bad video never stops
the rest.

File-name rule (``check_filename``): a plain name in the batch folder, at most 255 characters,
made of ASCII letters, digits, ``.``, ``_``, ``-`` and inner spaces, not starting with a dot,
without ``..``, and ending in one of ``VIDEO_EXTENSIONS`` (any case). Names travel into artifact
paths, shells and URLs, so anything else is refused rather than guessed at. Files in the folder
whose suffix marks them as documentation or metadata (``SIDECAR_SUFFIXES``) and sub-folders
are ignored; every other file is either a video of an annotation row or reported.

Checks run per annotation row, in file order, and the first failing one names the rejection:
duplicate id, row fields (``bad_annotation``, ``bad_filename``, ``unknown_action``), duplicate
file, file presence, then ``probe_video``. Commands are ground truth, so a command must parse
with ``vocabulary.parse_command`` and agree with the row's action, object and target (an
object or target column may give the full phrase, ``red block``, or the category, ``block``;
an empty one defers to the command).
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from h2r_pipeline import vocabulary
from h2r_pipeline.video_understanding.video_io import (
    VIDEO_EXTENSIONS,
    VIDEO_REASONS,
    VideoError,
    VideoLimits,
    probe_video,
    sha256_file,
)

ANNOTATIONS_FILE = "annotations.csv"
REQUIRED_COLUMNS: tuple[str, ...] = ("video_id", "file", "action", "object", "target", "command",
                                     "split")
OPTIONAL_COLUMNS: tuple[str, ...] = ("seed",)
ACCEPTED_COLUMNS: tuple[str, ...] = (
    "video_id", "file", "path", "sha256", "codec", "fps", "frame_count", "width", "height",
    "duration_s", "action", "object", "target", "command", "split", "size_bytes",
)
REJECTED_COLUMNS: tuple[str, ...] = ("file", "video_id", "reason", "detail")
#: files in a batch folder that are not videos and are not reported (notes, manifests)
SIDECAR_SUFFIXES: tuple[str, ...] = (".csv", ".json", ".md", ".txt", ".yaml", ".yml", ".parquet")

#: Every reason a video can be rejected for, with its one-line meaning (shown in the user guide).
REJECTION_REASONS: dict[str, str] = {
    **VIDEO_REASONS,
    "missing_file": "an annotation row names a file that is not in the batch folder",
    "missing_annotations_file": f"the batch folder has no {ANNOTATIONS_FILE}: no video can be "
    "labelled",
    "unreadable_annotations_file": f"{ANNOTATIONS_FILE} is not a readable UTF-8 CSV table",
    "annotation_missing_columns": f"{ANNOTATIONS_FILE} lacks required columns "
    f"({', '.join(REQUIRED_COLUMNS)})",
    "bad_annotation": "an annotation row with an empty or unsafe video_id, an empty file, or a "
    "command that does not parse or disagrees with its action/object/target columns",
    "bad_filename": "a file name that is not a plain, safe video file name (see ingest docs)",
    "unknown_action": "the action is not one of the vocabulary's action classes",
    "duplicate_video_id": "a video_id already used by an earlier annotation row",
    "duplicate_file": "a file already claimed by an earlier annotation row",
    "no_annotation": "a video file in the folder without an annotation row",
}

_NAME_CHARS = re.compile(r"^[A-Za-z0-9._\- ]+$")
_VIDEO_ID = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9._\-]*$")


@dataclass(frozen=True)
class Rejection:
    """One rejected file or annotation row."""

    file: str
    video_id: str
    reason: str
    detail: str


def check_filename(name: str) -> str | None:
    """Why ``name`` is not an acceptable video file name, or None when it is (module rule)."""
    if not name:
        return "empty file name"
    if "/" in name or "\\" in name or os.sep in name:
        return "contains a path separator"
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in name):
        return "contains control characters"
    if ".." in name:
        return "contains '..'"
    if name.startswith("."):
        return "starts with a dot (hidden file)"
    if len(name) > 255:
        return "longer than 255 characters"
    if not _NAME_CHARS.match(name):
        return "has characters outside A-Z a-z 0-9 . _ - and space"
    if name != name.strip():
        return "starts or ends with a space"
    stem, ext = os.path.splitext(name)
    if ext.lower() not in VIDEO_EXTENSIONS or not stem:
        return f"extension is not one of {' '.join(VIDEO_EXTENSIONS)}"
    return None


def _phrase_matches(column: str, phrase: str | None) -> bool:
    """An object/target column agrees with the command's phrase: the phrase or its category."""
    if not column:
        return True  # an empty column defers to the command
    if phrase is None:
        return False
    return column.lower() in (phrase, phrase.split()[-1])


def check_annotation(row: dict[str, str]) -> tuple[str, str] | None:
    """(reason, detail) for a row that cannot be ground truth, or None. File checks are separate."""
    video_id, file = row["video_id"], row["file"]
    if not video_id:
        return "bad_annotation", "empty video_id"
    if not _VIDEO_ID.match(video_id) or ".." in video_id or len(video_id) > 128:
        return "bad_annotation", (f"video_id {video_id!r} must be 1-128 characters of "
                                  "A-Z a-z 0-9 . _ - not starting with a dot")
    if not file:
        return "bad_annotation", "empty file"
    why = check_filename(file)
    if why:
        return "bad_filename", f"file {file!r} {why}"
    action = row["action"]
    if action not in vocabulary.ACTIONS:
        return "unknown_action", (f"action {action!r} is not one of "
                                  f"{', '.join(vocabulary.ACTION_NAMES)}")
    try:
        parsed = vocabulary.parse_command(row["command"])
    except ValueError as exc:
        return "bad_annotation", str(exc)
    if parsed.action != action:
        return "bad_annotation", (f"command {row['command']!r} is a {parsed.action!r} command, "
                                  f"the action column says {action!r}")
    if not _phrase_matches(row["object"], parsed.object):
        return "bad_annotation", (f"object {row['object']!r} disagrees with command "
                                  f"{row['command']!r}")
    if row["target"] and not _phrase_matches(row["target"], parsed.target):
        return "bad_annotation", (f"target {row['target']!r} disagrees with command "
                                  f"{row['command']!r}")
    return None


def _read_annotations(path: Path) -> tuple[list[dict[str, str]] | None, Rejection | None]:
    """Rows of annotations.csv as stripped strings, or a batch-wide rejection template."""
    if not path.is_file():
        return None, Rejection("", "", "missing_annotations_file", f"{path} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            columns = [c.strip() for c in (reader.fieldnames or [])]
            raw_rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as exc:
        return None, Rejection("", "", "unreadable_annotations_file", f"{path}: {exc}")
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        return None, Rejection("", "", "annotation_missing_columns",
                               f"{path} lacks column(s): {', '.join(missing)}")
    rows = []
    for raw in raw_rows:
        row = {(k or "").strip(): (v if isinstance(v, str) else "").strip()
               for k, v in raw.items()}
        rows.append(row)
    return rows, None


def _folder_files(batch_dir: Path) -> list[str]:
    """Names of the regular files in the batch folder that may be videos."""
    names = []
    for entry in os.scandir(batch_dir):
        if not entry.is_file() or entry.name == ANNOTATIONS_FILE:
            continue
        if os.path.splitext(entry.name)[1].lower() in SIDECAR_SUFFIXES:
            continue
        names.append(entry.name)
    return sorted(names)


def scan_batch(batch_dir: Path | str,
               limits: VideoLimits = VideoLimits()) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Validate one batch folder; return ``(accepted, rejected)`` DataFrames sorted by video_id.

    ``accepted`` has ``ACCEPTED_COLUMNS`` (plus ``seed`` when the annotations carry it);
    ``rejected`` has ``REJECTED_COLUMNS`` with reasons from ``REJECTION_REASONS``. Raises
    FileNotFoundError only when ``batch_dir`` itself is not a folder.
    """
    batch_dir = Path(batch_dir)
    if not batch_dir.is_dir():
        raise FileNotFoundError(f"{batch_dir}: batch folder does not exist")
    on_disk = _folder_files(batch_dir)
    rejected: list[Rejection] = []
    accepted: list[dict[str, object]] = []

    rows, batch_problem = _read_annotations(batch_dir / ANNOTATIONS_FILE)
    if batch_problem is not None:
        for name in on_disk:
            why = check_filename(name)
            if why:
                rejected.append(Rejection(name, "", "bad_filename", f"file {name!r} {why}"))
            else:
                rejected.append(Rejection(name, "", batch_problem.reason, batch_problem.detail))
        return _accepted_frame(accepted, False), _rejected_frame(rejected)

    assert rows is not None
    has_seed = any("seed" in r for r in rows)
    claimed: set[str] = set()
    seen_ids: set[str] = set()
    valid_files: set[str] = set()  # files of earlier rows that passed the annotation checks
    for line, row in enumerate(rows, start=2):  # line 1 is the header
        video_id, file = row["video_id"], row["file"]
        if file:
            claimed.add(file)
        if video_id and video_id in seen_ids:
            rejected.append(Rejection(file, video_id, "duplicate_video_id",
                                      f"line {line}: video_id {video_id!r} already used above"))
            continue
        if video_id:
            seen_ids.add(video_id)
        problem = check_annotation(row)
        if problem:
            rejected.append(Rejection(file, video_id, problem[0], f"line {line}: {problem[1]}"))
            continue
        if file in valid_files:
            rejected.append(Rejection(file, video_id, "duplicate_file",
                                      f"line {line}: file {file!r} already annotated above"))
            continue
        valid_files.add(file)
        path = batch_dir / file
        if not path.is_file():
            rejected.append(Rejection(file, video_id, "missing_file",
                                      f"line {line}: {path} does not exist"))
            continue
        try:
            info = probe_video(path, limits)
        except VideoError as exc:
            rejected.append(Rejection(file, video_id, exc.reason, exc.detail))
            continue
        record: dict[str, object] = {
            "video_id": video_id, "file": file, "path": str(path.resolve()),
            "sha256": sha256_file(path), "codec": info.codec, "fps": info.fps,
            "frame_count": info.frame_count, "width": info.width, "height": info.height,
            "duration_s": info.duration_s, "action": row["action"], "object": row["object"],
            "target": row["target"], "command": row["command"], "split": row["split"],
            "size_bytes": path.stat().st_size,
        }
        if has_seed:
            record["seed"] = row.get("seed", "")
        accepted.append(record)

    for name in on_disk:
        if name in claimed:
            continue
        why = check_filename(name)
        if why:
            rejected.append(Rejection(name, "", "bad_filename", f"file {name!r} {why}"))
        else:
            rejected.append(Rejection(name, "", "no_annotation",
                                      f"{name} has no row in {ANNOTATIONS_FILE}"))
    return _accepted_frame(accepted, has_seed), _rejected_frame(rejected)


def _accepted_frame(records: list[dict[str, object]], has_seed: bool) -> pd.DataFrame:
    columns = list(ACCEPTED_COLUMNS) + (["seed"] if has_seed else [])
    df = pd.DataFrame.from_records(records, columns=columns)
    dtypes = {"fps": "float64", "duration_s": "float64", "frame_count": "int64",
              "width": "int64", "height": "int64", "size_bytes": "int64"}
    df = df.astype(dtypes)
    for col in columns:
        if col not in dtypes and col != "seed":
            df[col] = df[col].astype("object")
    if has_seed:
        df["seed"] = pd.to_numeric(df["seed"], errors="coerce").astype("Int64")
    return df.sort_values(["video_id", "file"], kind="stable").reset_index(drop=True)


def _rejected_frame(rejections: list[Rejection]) -> pd.DataFrame:
    df = pd.DataFrame([(r.file, r.video_id, r.reason, r.detail) for r in rejections],
                      columns=list(REJECTED_COLUMNS), dtype="object")
    return df.sort_values(["video_id", "file", "reason"], kind="stable").reset_index(drop=True)
