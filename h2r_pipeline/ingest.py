"""Admission of a video batch: which demonstrations enter the pipeline and why others do not.

A batch is one folder of video files. An ``annotations.csv`` is optional: it may assign videos
an id and a split, and give ground-truth labels (action, object, target, command), and any of
those columns may be left empty. ``scan_batch`` returns three tables: the accepted videos with
their header facts, hash and split (the ``raw_videos`` asset, which carries no labels), the
rejected files with a reason code from ``REJECTION_REASONS`` (``rejected_videos``), and the
ground truth of the accepted videos that have any (``annotations``, read only by evaluation).
One bad video never stops the rest.

File-name rule (``check_filename``): a plain name in the batch folder, at most 255 characters,
made of ASCII letters, digits, ``.``, ``_``, ``-`` and inner spaces, not starting with a dot
or ``-`` (an option to a shell, refused as batch names with it are), without ``..``, and ending in one of ``VIDEO_EXTENSIONS`` (any case). Names travel into artifact
paths, shells and URLs, so anything else is refused rather than guessed at. Files in the folder
whose suffix marks them as documentation or metadata (``SIDECAR_SUFFIXES``), the ``READY``
marker and sub-folders are ignored; every other entry is a video of the batch or reported: a
dangling or looping link is ``broken_link``, a FIFO, socket, device or a folder named like a
video is ``not_a_regular_file`` (never opened). A symbolic link is followed only when it points
at a file inside the batch folder, and a batch folder that is a link to a place outside the data
root is refused (``batch_folder_problem``).

A video without an annotation row (or in a folder without ``annotations.csv``) is accepted
unlabelled, with its file name's stem as ``video_id`` (spaces become ``_``) and split ``test``.

``annotations.csv`` needs a ``file`` column; ``video_id``, ``action``, ``object``, ``target``,
``command``, ``split`` and ``seed`` are optional, other columns are ignored. A column named
twice refuses the file. Checks run per row, in file order, and the first failing one names the
rejection: field content (NUL bytes, over ``MAX_FIELD_CHARS``), video id, file name, split,
duplicate id, duplicate file, file presence, link target, then ``probe_video``. Labels
are open-vocabulary (``vocabulary.parse_command``): ``put can onto tray`` is accepted verbatim;
an object or target column may give the command's phrase or its last word (``block`` for
``wooden block``); an empty column defers to the command, and a command left empty is rendered
from the action, object and target columns when they suffice.

A label never rejects a video (``check_labels``): a command as people write it, outside the
grammar (``move wooden block``, ``put marker next to watch``), is kept as free text for BLEU and
the UI, parsed as far as the grammar allows, and the row's ``label_note`` says what could not be
used (codes in ``LABEL_NOTES``); the video is accepted and runs through inference like any other.
"""

from __future__ import annotations

import csv
import os
import re
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from h2r_pipeline import vocabulary
from h2r_pipeline.video_understanding.video.video_io import (
    VIDEO_EXTENSIONS,
    VIDEO_REASONS,
    VideoError,
    VideoLimits,
    probe_video,
    sha256_file,
)

ANNOTATIONS_FILE = "annotations.csv"
#: an empty file that says a batch folder is complete (see ``defs.sensors``); not a video
READY_MARKER = "READY"
REQUIRED_COLUMNS: tuple[str, ...] = ("file",)
LABEL_COLUMNS: tuple[str, ...] = ("action", "object", "target", "command")
OPTIONAL_COLUMNS: tuple[str, ...] = ("video_id", *LABEL_COLUMNS, "split", "seed")
ACCEPTED_COLUMNS: tuple[str, ...] = (
    "video_id", "file", "path", "sha256", "codec", "fps", "frame_count", "width", "height",
    "duration_s", "split", "size_bytes",
)
#: ``label_note``: why some label of the row could not be used as given (empty when all could)
ANNOTATION_COLUMNS: tuple[str, ...] = ("video_id", *LABEL_COLUMNS, "split", "seed", "label_note")
REJECTED_COLUMNS: tuple[str, ...] = ("file", "video_id", "reason", "detail")
#: files in a batch folder that are not videos and are not reported (notes, manifests)
SIDECAR_SUFFIXES: tuple[str, ...] = (".csv", ".json", ".md", ".txt", ".yaml", ".yml", ".parquet")
#: The splits a video may be in; an empty split means ``DEFAULT_SPLIT``.
SPLITS: dict[str, str] = {
    "train": "trains the models (never evaluated)",
    "test": "evaluated on the standard object set (Table 3 test set 1, Tables 5-6 standard)",
    "novel": "evaluated on novel objects (Table 3 test set 2, Tables 5-6 novel)",
}
#: a video is never trained on unless its row says so; labelled ones fill the evaluation tables
DEFAULT_SPLIT = "test"
#: longest annotation field accepted; a longer one refuses its row (not the file)
MAX_FIELD_CHARS = 4096
#: the csv module's own limit while reading, so a long field reaches the per-row check
_READ_FIELD_LIMIT = 64 * 1024 * 1024

#: Every reason a video can be rejected for, with its one-line meaning (shown in the user guide).
REJECTION_REASONS: dict[str, str] = {
    **VIDEO_REASONS,
    "missing_file": "an annotation row names a file that is not in the batch folder",
    "unreadable_annotations_file": f"{ANNOTATIONS_FILE} is not a readable UTF-8 CSV table; "
    "every video of the batch waits until it is fixed",
    "annotation_missing_columns": f"{ANNOTATIONS_FILE} has no 'file' column",
    "duplicate_annotation_columns": f"{ANNOTATIONS_FILE} names a column twice (which one "
    "holds the labels is unknowable), so the file is refused",
    "bad_annotation": "an annotation row with an unsafe video_id, a NUL byte or an over-long "
    "field",
    "bad_filename": "a file name that is not a plain, safe video file name (see ingest docs)",
    "unknown_split": f"the split is not one of {', '.join(SPLITS)} (or empty)",
    "link_outside_batch": "a symbolic link to a file outside the batch folder",
    "broken_link": "a symbolic link whose target does not exist, or a link that loops",
    "not_a_regular_file": "a FIFO (named pipe), socket, device or folder where a video file "
    "was expected (a folder is reported only when named like a video)",
    "duplicate_video_id": "a video_id already used by an earlier annotation row or video",
    "duplicate_file": "a file already claimed by an earlier annotation row",
}

#: What a label problem is called in ``annotations.label_note``. None rejects the video: the
#: labels that can be used are kept (a command outside the grammar as free text).
LABEL_NOTES: dict[str, str] = {
    "unknown_action": "the action column is not one of the vocabulary's action classes; "
    "left empty",
    "unknown_action_word": "the command starts with a word that starts no command form; kept "
    "as free text",
    "bad_command": "the command has a known action word but not its form, or a phrase that is "
    "not 1-3 plain words; kept as free text, its action taken from the first word when that "
    "word has one form",
    "bad_phrase": "an object or target column that is not 1-3 plain words; left empty",
    "bad_annotation": "labels that disagree with each other; the command's are kept, a "
    "disagreeing action column leaves the action empty",
}

_NAME_CHARS = re.compile(r"^[A-Za-z0-9._\- ]+$")
_VIDEO_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._\-]*$")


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
    if name.startswith("-"):
        return ("starts with '-' (a shell would take it for an option, so batch names and "
                "video ids may not either); rename it")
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


def video_id_for(file: str) -> str:
    """The id of a video that has no row (or an empty video_id): its stem, spaces as ``_``."""
    return os.path.splitext(file)[0].replace(" ", "_")


def check_video_id(video_id: str) -> str | None:
    """Why ``video_id`` is unsafe, or None."""
    if not _VIDEO_ID.match(video_id) or ".." in video_id or len(video_id) > 128:
        return (f"video_id {video_id!r} must be 1-128 characters of A-Z a-z 0-9 . _ - not "
                "starting with a dot or '-'")
    return None


def _phrase_matches(column: str, phrase: str | None) -> bool:
    """An object/target column agrees with the command's phrase: the phrase or its last word."""
    if not column:
        return True  # an empty column defers to the command
    if phrase is None:
        return False
    return column.lower() in (phrase, phrase.split()[-1])


def check_labels(row: dict[str, str]) -> tuple[dict[str, str], str]:
    """The row's labels completed from each other (``action``, ``object``, ``target``,
    ``command``; empty where unknown) and a note, empty when every label could be used.

    A label never removes its video (module rule): a command outside the grammar
    (``move wooden block``, ``put marker next to watch``) is kept as free text, which BLEU
    scores and the UI shows, with the action taken from its first word when that word has
    one action class (``move``); an unknown action or a column that disagrees with the command
    is left empty; each such case is named in the note (``LABEL_NOTES`` codes first).
    """
    action, obj, target, command = (row.get(c, "") for c in LABEL_COLUMNS)
    obj, target = obj.lower(), target.lower()
    notes: list[str] = []
    if action and action not in vocabulary.ACTIONS:
        notes.append(f"unknown_action: action {action!r} is not one of "
                     f"{', '.join(vocabulary.ACTION_NAMES)}; left empty")
        action = ""
    for name, phrase in (("object", obj), ("target", target)):
        why = phrase and vocabulary.phrase_problem(phrase)
        if why:
            notes.append(f"bad_phrase: {name} column: {why}; left empty")
            obj, target = (("", target) if name == "object" else (obj, ""))
    if not command:
        if action and obj and (bool(target) == vocabulary.ACTIONS[action].needs_target):
            command = vocabulary.render_command(action, obj, target or None, max_words=None)
        return ({"action": action, "object": obj, "target": target, "command": command},
                "; ".join(notes))
    command = " ".join(command.lower().split())
    try:
        parsed = vocabulary.parse_command(command)
    except vocabulary.CommandError as exc:
        kind = "unknown_action_word" if exc.kind == "unknown_action_word" else "bad_command"
        templates = vocabulary.ACTION_WORDS.get(command.split()[0], [])
        word_action = next((a.name for a in vocabulary.ACTIONS.values()
                            if len(templates) == 1 and a.template == templates[0]), "")
        if action and word_action and action != word_action:
            notes.append(f"bad_annotation: the action column says {action!r}, the command's "
                         f"first word {word_action!r}; action left empty")
            action = ""
        notes.append(f"{kind}: {exc}; kept as free text (scored by BLEU, not parsed)"
                     + (f", action {action or word_action!r} from its first word"
                        if (action or word_action) and not row.get("action") else ""))
        return ({"action": action or word_action, "object": obj, "target": target,
                 "command": command}, "; ".join(notes))
    if action and parsed.action != action:
        notes.append(f"bad_annotation: command {command!r} is a {parsed.action!r} command, the "
                     f"action column says {action!r}; action left empty")
    if not _phrase_matches(obj, parsed.object):
        notes.append(f"bad_annotation: object {obj!r} disagrees with command {command!r}; the "
                     "command's object kept")
    if target and not _phrase_matches(target, parsed.target):
        notes.append(f"bad_annotation: target {target!r} disagrees with command {command!r}; "
                     "the command's target kept")
    agrees = not action or parsed.action == action
    return ({"action": parsed.action if agrees else "", "object": parsed.object,
             "target": parsed.target or "", "command": command}, "; ".join(notes))


def check_annotation(row: dict[str, str]) -> tuple[str, str] | None:
    """(reason, detail) for a row whose fields, id, file name or split are unusable, or None.
    Labels (``check_labels``) and the file itself are judged separately."""
    for column, value in row.items():
        if "\x00" in value:
            return "bad_annotation", f"column {column!r} contains a NUL byte"
        if len(value) > MAX_FIELD_CHARS:
            return "bad_annotation", (f"column {column!r} has {len(value)} characters "
                                      f"(at most {MAX_FIELD_CHARS})")
    file = row.get("file", "")
    if not file:
        return "bad_annotation", "empty file"
    why = check_filename(file)
    if why:
        return "bad_filename", f"file {file!r} {why}"
    why = check_video_id(row.get("video_id") or video_id_for(file))
    if why:
        return "bad_annotation", why
    split = row.get("split", "")
    if split and split not in SPLITS:
        return "unknown_split", (f"split {split!r} is not one of {', '.join(SPLITS)}; leave it "
                                 f"empty for {DEFAULT_SPLIT!r}")
    return None


def _read_annotations(path: Path) -> tuple[list[dict[str, str]] | None, Rejection | None]:
    """Rows of annotations.csv as stripped strings (None, None without the file), or a
    batch-wide rejection template."""
    if not path.exists():
        return None, None
    old_limit = csv.field_size_limit()
    try:
        csv.field_size_limit(min(sys.maxsize, _READ_FIELD_LIMIT))
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = [c.strip() for c in next(reader, [])]
            raw_rows = list(reader)
    except (UnicodeDecodeError, csv.Error, OSError) as exc:
        return None, Rejection("", "", "unreadable_annotations_file", f"{path}: {exc}")
    finally:
        csv.field_size_limit(old_limit)
    twice = sorted(c for c, n in Counter(c for c in header if c).items() if n > 1)
    if twice:
        return None, Rejection("", "", "duplicate_annotation_columns",
                               f"{path} names column(s) {', '.join(map(repr, twice))} more than "
                               "once; keep one of each")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        return None, Rejection("", "", "annotation_missing_columns",
                               f"{path} lacks column(s): {', '.join(missing)} (optional: "
                               f"{', '.join(OPTIONAL_COLUMNS)})")
    keep = [(i, c) for i, c in enumerate(header) if c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    rows = []
    for raw in raw_rows:
        if not any(v.strip() for v in raw):
            continue  # blank line
        rows.append({c: (raw[i].strip() if i < len(raw) else "") for i, c in keep})
    return rows, None


def _folder_files(batch_dir: Path) -> list[str]:
    """Names of the entries in the batch folder that are videos or must be reported: files,
    links (also dangling or looping ones), FIFOs and other special files, and folders named
    like a video; sidecars, ``annotations.csv``, ``READY`` and other folders are left out."""
    names = []
    for entry in os.scandir(batch_dir):
        if entry.name in (ANNOTATIONS_FILE, READY_MARKER):
            continue
        ext = os.path.splitext(entry.name)[1].lower()
        if ext in SIDECAR_SUFFIXES:
            continue
        try:
            is_dir = entry.is_dir()  # follows a link; a looping link raises ELOOP
        except OSError:
            is_dir = False
        if is_dir and ext not in VIDEO_EXTENSIONS:
            continue  # a sub-folder (of notes, say) is not part of the batch
        names.append(entry.name)
    return sorted(names)


def entry_problem(path: Path) -> tuple[str, str] | None:
    """(reason, detail) when ``path`` is no regular file a video can be read from (missing, a
    dangling or looping link, a folder, a FIFO, socket or device), else None. Never opens it."""
    import errno
    import stat

    try:
        st = os.lstat(path)
    except OSError:
        return "missing_file", f"{path} does not exist"
    if stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(path)
        except OSError as exc:
            target = os.readlink(path)
            if exc.errno == errno.ELOOP:
                return "broken_link", (f"{path} is a symbolic link that loops ({target!r}); "
                                       "replace it with the video")
            return "broken_link", (f"{path} is a symbolic link to {target!r}, which does not "
                                   "exist; replace it with the video")
    if stat.S_ISREG(st.st_mode):
        return None
    kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO (named pipe)"
            if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
            else "a device")
    return "not_a_regular_file", f"{path} is {kind}, not a video file"


def batch_folder_problem(batch_dir: Path, root: Path) -> str | None:
    """Why the batch folder ``batch_dir`` may not be read, or None: it (or a folder above it)
    is a symbolic link to a place outside the data root ``root``. Refused like a video link
    that leaves its batch folder: the pipeline reads and records only what is under its root."""
    try:
        target = batch_dir.resolve(strict=True)
    except (OSError, RuntimeError) as exc:  # dangling or looping
        return f"{batch_dir} cannot be resolved ({exc})"
    real_root = root.resolve()
    if target != real_root and real_root not in target.parents:
        return (f"{batch_dir} is a symbolic link to {target}, outside the data root {real_root}; "
                "move or copy the videos into it instead")
    return None


def _outside_link(batch_dir: Path, file: str) -> str | None:
    """Where ``file`` links to when that is outside the batch folder, else None."""
    path = batch_dir / file
    if not path.is_symlink():
        return None
    target = path.resolve()
    return None if target.parent == batch_dir.resolve() else str(target)


class _Admission:
    """The running state of one scan: what was claimed, accepted and rejected so far."""

    def __init__(self, batch_dir: Path, limits: VideoLimits,
                 known_sha256: dict[str, str] | None = None):
        self.batch_dir, self.limits = batch_dir, limits
        self.known_sha256 = known_sha256 or {}
        self.rejected: list[Rejection] = []
        self.accepted: list[dict[str, object]] = []
        self.labels: list[dict[str, object]] = []
        self.ids: set[str] = set()

    def reject(self, file: str, video_id: str, reason: str, detail: str) -> None:
        self.rejected.append(Rejection(file, video_id, reason, detail))

    def admit(self, file: str, video_id: str, split: str, where: str,
              labels: dict[str, str] | None = None, seed: str = "") -> None:
        """Probe one video and accept it (with its labels, if any) or reject it."""
        path = self.batch_dir / file
        problem = entry_problem(path)
        if problem:
            return self.reject(file, video_id, problem[0], where + problem[1])
        outside = _outside_link(self.batch_dir, file)
        if outside:
            return self.reject(file, video_id, "link_outside_batch",
                               f"{where}{file} is a symbolic link to {outside}, outside the "
                               f"batch folder {self.batch_dir}; copy the video in instead")
        if video_id in self.ids:
            return self.reject(file, video_id, "duplicate_video_id",
                               f"{where}video_id {video_id!r} already used by another video")
        try:
            info = probe_video(path, self.limits)
        except VideoError as exc:
            return self.reject(file, video_id, exc.reason, exc.detail)
        self.ids.add(video_id)
        self.accepted.append({
            "video_id": video_id, "file": file, "path": str(path.resolve()),
            "sha256": self.known_sha256.get(file) or sha256_file(path), "codec": info.codec, "fps": info.fps,
            "frame_count": info.frame_count, "width": info.width, "height": info.height,
            "duration_s": info.duration_s, "split": split, "size_bytes": path.stat().st_size,
        })
        if labels and any(labels.get(c) for c in (*LABEL_COLUMNS, "label_note")):
            self.labels.append({"label_note": "", **labels, "video_id": video_id,
                                "split": split, "seed": seed})


def scan_batch(batch_dir: Path | str, limits: VideoLimits = VideoLimits(),
               known_sha256: dict[str, str] | None = None
               ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Validate one batch folder; return ``(accepted, rejected, annotations)`` sorted by video_id.

    ``accepted`` has ``ACCEPTED_COLUMNS``; ``rejected`` has ``REJECTED_COLUMNS`` with reasons
    from ``REJECTION_REASONS``; ``annotations`` has ``ANNOTATION_COLUMNS``, one row per accepted
    video with any label (empty strings where a label is unknown). Raises FileNotFoundError only
    when ``batch_dir`` itself is not a folder. ``known_sha256`` ({file name: sha256}, from
    ``storage.reuse.folder_fingerprint``) saves hashing the regular files a second time.
    """
    batch_dir = Path(batch_dir)
    if not batch_dir.is_dir():
        raise FileNotFoundError(f"{batch_dir}: batch folder does not exist")
    on_disk = _folder_files(batch_dir)
    scan = _Admission(batch_dir, limits, known_sha256)
    rows, batch_problem = _read_annotations(batch_dir / ANNOTATIONS_FILE)
    if batch_problem is not None:
        for name in on_disk:
            why = check_filename(name)
            if why:
                scan.reject(name, "", "bad_filename", f"file {name!r} {why}")
            else:
                scan.reject(name, "", batch_problem.reason, batch_problem.detail)
        return _frames(scan)

    claimed: set[str] = set()
    valid_files: set[str] = set()  # files of earlier rows that passed the row checks
    for line, row in enumerate(rows or [], start=2):  # line 1 is the header
        file = row.get("file", "")
        if file and "\x00" not in file:
            claimed.add(file)
        video_id = row.get("video_id") or (video_id_for(file) if file else "")
        where = f"line {line}: "
        problem = check_annotation(row)
        labels, note = check_labels(row) if not problem else (None, "")
        if note:
            labels = {**labels, "label_note": f"{where}{note}"}
        if problem:
            scan.reject(_shown(file), _shown(video_id), problem[0], where + problem[1])
            continue
        if file in valid_files:
            scan.reject(file, video_id, "duplicate_file",
                        f"{where}file {file!r} already annotated above")
            continue
        valid_files.add(file)
        scan.admit(file, video_id, row.get("split") or DEFAULT_SPLIT, where, labels,
                   row.get("seed", ""))

    for name in on_disk:  # videos without a row: accepted unlabelled
        if name in claimed:
            continue
        why = check_filename(name)
        if why:
            scan.reject(name, "", "bad_filename", f"file {name!r} {why}")
            continue
        video_id = video_id_for(name)
        why = check_video_id(video_id)
        if why:
            scan.reject(name, "", "bad_filename", f"{why}; give {name} a row with a shorter "
                        f"video_id in {ANNOTATIONS_FILE}")
            continue
        scan.admit(name, video_id, DEFAULT_SPLIT, "")
    return _frames(scan)


def _shown(value: str) -> str:
    """A field as a rejection may store it: no NUL bytes, at most 255 characters."""
    value = value.replace("\x00", "")
    return value if len(value) <= 255 else value[:255] + "..."


def _frames(scan: _Admission) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    return (_accepted_frame(scan.accepted), _rejected_frame(scan.rejected),
            _annotation_frame(scan.labels))


def _accepted_frame(records: list[dict[str, object]]) -> pd.DataFrame:
    df = pd.DataFrame.from_records(records, columns=list(ACCEPTED_COLUMNS))
    dtypes = {"fps": "float64", "duration_s": "float64", "frame_count": "int64",
              "width": "int64", "height": "int64", "size_bytes": "int64"}
    df = df.astype(dtypes)
    for col in ACCEPTED_COLUMNS:
        if col not in dtypes:
            df[col] = df[col].astype("object")
    return df.sort_values(["video_id", "file"], kind="stable").reset_index(drop=True)


def _annotation_frame(records: list[dict[str, object]]) -> pd.DataFrame:
    df = pd.DataFrame.from_records(records, columns=list(ANNOTATION_COLUMNS))
    for col in ANNOTATION_COLUMNS:
        if col != "seed":
            df[col] = df[col].astype("object")
    df["seed"] = pd.to_numeric(df["seed"], errors="coerce").astype("Int64")
    return df.sort_values("video_id", kind="stable").reset_index(drop=True)


def _rejected_frame(rejections: list[Rejection]) -> pd.DataFrame:
    df = pd.DataFrame([(r.file, r.video_id, r.reason, r.detail) for r in rejections],
                      columns=list(REJECTED_COLUMNS), dtype="object")
    return df.sort_values(["video_id", "file", "reason"], kind="stable").reset_index(drop=True)


def rejection_summary(rejected: pd.DataFrame) -> str:
    """``'3 rejected: 2 unknown_split, 1 not_a_video'`` (most frequent first, or
    ``'nothing rejected'``)."""
    if rejected.empty:
        return "nothing rejected"
    counts = sorted(rejected["reason"].value_counts().items(), key=lambda rn: (-rn[1], rn[0]))
    return f"{len(rejected)} rejected: " + ", ".join(f"{n} {r}" for r, n in counts)
