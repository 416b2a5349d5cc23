"""The batch sensor: a complete new folder under data/raw/ becomes a partition and a run.

When is a folder of videos complete? Labels are optional, so an ``annotations.csv`` cannot
be the signal. A folder is **ready** when either

* it holds a file named ``READY`` (any content): the way to say "done" at once, e.g. as the
  last step of a copy script; or
* nothing in it changed for ``SETTLE_SECONDS``: the newest modification or status-change
  time (``st_mtime``/``st_ctime``) of the folder itself and of every entry in it, hidden
  ones included, is at least that old, and it holds at least one file.

Status-change times cannot be set back by ``cp -p`` or ``rsync -a``, and the folder's own
times change whenever a file is created or renamed in it, so a copy in progress (also one
writing hidden temporary files) keeps the folder not ready. Folders whose name is no valid
batch name, and folders that are links to a place outside the data root, are skipped and named
in the sensor's skip message.

A ready folder the sensor already ran is run again when it changed since (its
``stat_fingerprint`` differs from the one kept in the sensor's cursor): a folder taken while a
slow copy paused is re-run once the copy completes. A run is requested once per fingerprint
(the run key), so a folder whose run fails is not requested again until it changes.
"""

import hashlib
import json
import os
import time
from pathlib import Path

import dagster as dg

from h2r_pipeline.defs.common import H2RPaths, video_batches
from h2r_pipeline.ingest import READY_MARKER, batch_folder_problem
from h2r_pipeline.storage.names import is_batch_name

#: how long a folder without READY must stay unchanged before it is a batch
SETTLE_SECONDS = 60.0


def last_change(folder: Path) -> float | None:
    """The newest mtime/ctime of ``folder`` and its entries, or None when it holds no file."""
    st = folder.stat()
    newest, files = max(st.st_mtime, st.st_ctime), 0
    for entry in os.scandir(folder):
        est = entry.stat(follow_symlinks=False)
        newest = max(newest, est.st_mtime, est.st_ctime)
        files += entry.is_file(follow_symlinks=False) or entry.is_symlink()
    return newest if files else None


def stat_fingerprint(folder: Path) -> str:
    """A cheap fingerprint of what ``folder`` holds: each entry's name, type, size and
    modification and status-change times (no file is read, a link is not followed); the
    sensor compares it between ticks to see that a folder changed."""
    h = hashlib.sha256()
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        try:
            st = entry.stat(follow_symlinks=False)
            h.update(f"{entry.name}\0{st.st_mode}\0{st.st_size}\0{st.st_mtime_ns}\0"
                     f"{st.st_ctime_ns}\n".encode())
        except OSError:  # removed since the listing
            h.update(f"{entry.name}\0gone\n".encode())
    return h.hexdigest()


def folder_state(folder: Path, now: float, settle_s: float = SETTLE_SECONDS,
                 root: Path | None = None) -> str | None:
    """None when ``folder`` is a ready batch (module rule), else why it is not (yet).
    ``root`` (the data root) refuses a folder that is a link to a place outside it."""
    if not is_batch_name(folder.name):
        return "not a batch name (A-Z a-z 0-9 _ -, at most 64, starting with a letter or digit)"
    outside = batch_folder_problem(folder, root) if root is not None else None
    if outside:
        return f"refused: {outside}"
    if (folder / READY_MARKER).is_file():
        return None
    changed = last_change(folder)
    if changed is None:
        return "empty"
    quiet = now - changed
    if quiet < settle_s:
        return (f"changed {quiet:.0f} s ago; waiting until {settle_s:.0f} s without change "
                f"(or a {READY_MARKER} file)")
    return None


def discover_batches(paths: H2RPaths, now: float | None = None,
                     settle_s: float = SETTLE_SECONDS) -> tuple[list[str], dict[str, str]]:
    """(ready batch names, {other folder: why not}) under the raw folder, sorted."""
    raw = paths.data.raw
    now = time.time() if now is None else now
    ready, waiting = [], {}
    if not raw.is_dir():
        return ready, waiting
    for folder in sorted(p for p in raw.iterdir() if p.is_dir()):
        if folder.name.startswith("."):
            continue
        why = folder_state(folder, now, settle_s, root=paths.data.root)
        if why is None:
            ready.append(folder.name)
        else:
            waiting[folder.name] = why
    return ready, waiting


def make_batch_sensor(job) -> dg.SensorDefinition:
    """A sensor that adds a partition per new ready batch folder and requests ``job`` for it."""

    @dg.sensor(
        name="new_video_batch_sensor",
        job=job,
        minimum_interval_seconds=30,
        default_status=dg.DefaultSensorStatus.RUNNING,
        description=f"Adds a video_batches partition for each new folder of videos in data/raw/ "
        f"once it is complete (a {READY_MARKER} file in it, or nothing in it changed for "
        f"{SETTLE_SECONDS:.0f} s) and requests a run of the per-batch assets for it.",
    )
    def new_video_batch_sensor(context: dg.SensorEvaluationContext, paths: H2RPaths):
        ready, waiting = discover_batches(paths)
        known = set(context.instance.get_dynamic_partitions(video_batches.name))
        seen = _cursor_fingerprints(context.cursor)
        now = {b: stat_fingerprint(paths.data.batch_dir(b)) for b in ready}
        new = [b for b in ready if b not in known]
        # a batch first seen already known (added by hand, or before this cursor existed) is
        # remembered, not run; one the sensor saw before is run again when it changed
        changed = [b for b in ready if b in known and b in seen and seen[b] != now[b]]
        cursor = {b: fp for b, fp in {**seen, **now}.items()
                  if (paths.data.raw / b).exists()}
        if cursor != seen:
            context.update_cursor(json.dumps(cursor, sort_keys=True))
        if not new and not changed:
            return dg.SkipReason("no new or changed batch folders" + (
                f" (not ready: {'; '.join(f'{k}: {v}' for k, v in waiting.items())})"
                if waiting else ""))
        for b in changed:
            context.log.info(f"batch folder {b} changed since its last run: running it again")
        return dg.SensorResult(
            run_requests=[dg.RunRequest(run_key=f"{b}:{now[b][:16]}", partition_key=b,
                                        tags={"h2r/folder_fingerprint": now[b][:16]})
                          for b in new + changed],
            dynamic_partitions_requests=[video_batches.build_add_request(new)] if new else [],
        )

    return new_video_batch_sensor


def _cursor_fingerprints(cursor: str | None) -> dict[str, str]:
    """The sensor cursor's ``{batch: stat_fingerprint}`` (empty when unset or unreadable)."""
    try:
        value = json.loads(cursor) if cursor else {}
    except json.JSONDecodeError:
        return {}
    return {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else {}
