"""Helpers of the crash and concurrency tests: batches, runs in subprocesses, integrity checks."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from h2r_pipeline.storage.artifacts import MANIFEST
from h2r_pipeline.storage.atomic import sha256_file
from h2r_pipeline.storage.catalog import Catalog

RUN_BATCH = Path(__file__).with_name("run_batch.py")
KILL_BEFORE_REPLACE = Path(__file__).with_name("kill_before_replace.py")
REPO = Path(__file__).resolve().parents[2]


def write_batch(folder: Path, n_videos: int, n_frames: int = 48, size=(96, 72),
                fps: float = 24.0) -> list[str]:
    """``n_videos`` real mp4 demonstrations of a moving square and their annotations.csv."""
    folder.mkdir(parents=True)
    w, h = size
    rows = []
    for i in range(n_videos):
        vid = f"v{i:03d}"
        writer = cv2.VideoWriter(str(folder / f"{vid}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                 fps, (w, h))
        rng = np.random.default_rng(i)
        colour = tuple(int(c) for c in rng.integers(40, 255, 3))
        side = max(8, h // 4)
        for k in range(n_frames):
            frame = np.full((h, w, 3), 120, np.uint8)
            x = int(4 + k * (w - side - 8) / max(1, n_frames - 1))
            cv2.rectangle(frame, (x, h // 3), (x + side, h // 3 + side), colour, -1)
            writer.write(frame)
        writer.release()
        rows.append(dict(video_id=vid, file=f"{vid}.mp4", action="pick", object="red block",
                         target="", command="pick red block up", split="test"))
    pd.DataFrame(rows).to_csv(folder / "annotations.csv", index=False)
    return [r["video_id"] for r in rows]


def start_batch_run(root: Path, batch: str,
                    kill_before: tuple[str, int] | None = None) -> subprocess.Popen:
    """The per-batch video assets of ``batch`` in a new process group (so it can be killed).

    With ``kill_before=(pattern, nth)`` the run SIGKILLs itself right before its ``nth`` rename
    onto a path matching ``pattern`` (``kill_before_replace.py``): an exact kill point.
    """
    from h2r_pipeline.definitions import BATCH_ASSET_MODULES

    modules = [m.__name__ for m in BATCH_ASSET_MODULES]
    return start_script([str(RUN_BATCH), str(root), batch, *modules], REPO, kill_before)


def start_script(argv: list[str], cwd: Path,
                 kill_before: tuple[str, int] | None = None) -> subprocess.Popen:
    """``python argv...`` in a new process group, optionally through ``kill_before_replace.py``."""
    prefix = [str(KILL_BEFORE_REPLACE), kill_before[0], str(kill_before[1])] if kill_before else []
    return subprocess.Popen(
        [sys.executable, *prefix, *argv], cwd=cwd,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )


def wait_killed(proc: subprocess.Popen, timeout: float = 400) -> str:
    """Wait for a run that kills itself at its kill point; fail if it ended any other way."""
    out, _ = proc.communicate(timeout=timeout)
    text = out.decode(errors="replace")
    assert proc.returncode == -signal.SIGKILL, \
        f"the run did not reach its kill point (exit {proc.returncode}):\n{text[-4000:]}"
    return text


def finish(proc: subprocess.Popen, timeout: float = 400) -> str:
    out, _ = proc.communicate(timeout=timeout)
    text = out.decode(errors="replace")
    assert proc.returncode == 0, f"run failed (exit {proc.returncode}):\n{text[-4000:]}"
    return text


def visible(path: Path) -> bool:
    return not path.name.startswith(".")


def visible_dirs(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and visible(p))


def assert_no_visible_temporaries(root: Path) -> None:
    """Every temporary name a writer uses is hidden (``.tmp-*``); no visible path looks like one."""
    for sub in ("warehouse", "artifacts"):
        for p in (root / sub).rglob("*"):
            hidden_above = any(part.startswith(".") for part in p.relative_to(root).parts)
            if not hidden_above:
                assert "tmp" not in p.name.lower(), f"{p}: a visible temporary file"


def assert_parquet_readable(root: Path) -> dict[str, list[Path]]:
    """Every visible Parquet file of the warehouse reads whole; return them per asset."""
    found: dict[str, list[Path]] = {}
    for p in sorted((root / "warehouse").rglob("*")):
        if not p.is_file() or not visible(p):
            continue
        assert p.suffix == ".parquet", f"{p}: a visible non-Parquet file in the warehouse"
        pq.read_table(p)  # raises on a half-written file
        found.setdefault(p.parent.name, []).append(p)
    return found


def assert_artifact_folders_complete(folder: Path) -> int:
    """Every visible artifact folder under ``folder`` has a manifest whose files all exist with
    the listed sha256, and holds no other visible file; return the number of folders."""
    dirs = visible_dirs(folder)
    for d in dirs:
        manifest_path = d / MANIFEST
        assert manifest_path.is_file(), f"{d}: visible artifact folder without {MANIFEST}"
        manifest = json.loads(manifest_path.read_text())
        files = manifest["files"]
        assert files, f"{manifest_path}: lists no files"
        for name, digest in files.items():
            assert (d / name).is_file(), f"{d / name}: listed in the manifest but missing"
            assert sha256_file(d / name) == digest, f"{d / name}: sha256 differs from manifest"
        on_disk = {p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file() and visible(p)}
        assert on_disk == set(files) | {MANIFEST}, f"{d}: files not in its manifest: " \
            f"{sorted(on_disk - set(files) - {MANIFEST})}"
    return len(dirs)


def assert_duckdb_opens(root: Path) -> Catalog:
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    assert cat.query("select 1 as one")["one"].tolist() == [1]
    return cat


def normalised_table(path: Path, root: Path) -> pd.DataFrame:
    """A partition's rows with the data root replaced by ``<root>`` and a canonical order."""
    df = pq.read_table(path).to_pandas()
    prefix = str(root.resolve())
    for col in df.columns:
        if df[col].dtype == object:
            df[col] = df[col].map(lambda v: v.replace(prefix, "<root>") if isinstance(v, str) else v)
    df = df[sorted(df.columns)]
    return df.sort_values(list(df.columns), kind="stable").reset_index(drop=True)


def artifact_contents(folder: Path, root: Path) -> dict[str, dict[str, str]]:
    """Per visible artifact folder and file: the sha256 of binary files, and the text of JSON
    files (which name absolute paths) with the data root replaced by ``<root>``."""
    prefix = str(root.resolve())
    out = {}
    for d in visible_dirs(folder):
        files = json.loads((d / MANIFEST).read_text())["files"]
        out[d.name] = {
            name: json.dumps(json.loads((d / name).read_text()), sort_keys=True)
            .replace(prefix, "<root>") if name.endswith(".json") else digest
            for name, digest in files.items()
        }
    return out
