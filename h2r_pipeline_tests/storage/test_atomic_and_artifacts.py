import os
import signal
import subprocess
import sys
import textwrap

import pytest

from h2r_pipeline.storage.artifacts import atomic_dir, cache_key, is_cached, read_manifest
from h2r_pipeline.storage.atomic import atomic_path, atomic_write_bytes, sha256_file


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "a.bin"
    atomic_write_bytes(target, b"first")
    atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_failed_write_keeps_previous_content_and_no_temporary(tmp_path):
    target = tmp_path / "t.parquet"
    atomic_write_bytes(target, b"good")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("crash mid-write")
    assert target.read_bytes() == b"good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.parquet"]


def test_sigkill_mid_write_leaves_no_visible_partial_file(tmp_path):
    target = tmp_path / "out.bin"
    code = textwrap.dedent(
        f"""
        import os, time
        from h2r_pipeline.storage.atomic import atomic_path
        with atomic_path({str(target)!r}) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"x" * 1000)
                fh.flush()
                print("writing", flush=True)
                time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not target.exists()


def test_atomic_dir_writes_manifest_and_cache_hits_only_for_same_key(tmp_path):
    folder = tmp_path / "clip"
    key = cache_key(sha="abc", config={"fps": 8})
    with atomic_dir(folder, key) as tmp:
        (tmp / "000001.jpg").write_bytes(b"jpeg")
    manifest = read_manifest(folder)
    assert manifest["files"]["000001.jpg"] == sha256_file(folder / "000001.jpg")
    assert is_cached(folder, key)
    assert not is_cached(folder, cache_key(sha="abc", config={"fps": 10}))


def test_atomic_dir_failure_keeps_old_folder(tmp_path):
    folder = tmp_path / "clip"
    with atomic_dir(folder, "k1") as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(ValueError):
        with atomic_dir(folder, "k2") as tmp:
            (tmp / "a.txt").write_text("new")
            raise ValueError("boom")
    assert (folder / "a.txt").read_text() == "old"
    assert is_cached(folder, "k1")
    # only the folder is visible (the hidden per-target lock file may stay)
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == ["clip"]


def test_two_processes_writing_one_folder_never_fail(tmp_path):
    code = textwrap.dedent(
        f"""
        from pathlib import Path
        from h2r_pipeline.storage.artifacts import atomic_dir
        target = Path({str(tmp_path / "clip")!r})
        for i in range(150):
            with atomic_dir(target, f"k{{i % 3}}") as tmp:
                (tmp / "a.txt").write_text(str(i))
        """
    )
    procs = [subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-2000:]
    manifest = read_manifest(tmp_path / "clip")
    assert manifest is not None and (tmp_path / "clip" / "a.txt").is_file()


def test_per_video_records_makes_each_folder_once_and_reads_it_back(tmp_path):
    from h2r_pipeline.storage.artifacts import per_video_records

    made = []

    def make(video, tmp, folder):
        made.append(video)
        (tmp / "a.txt").write_text(video)
        return [{"video_id": video, "path": str(folder / "a.txt"), "x": 1 / 3}]

    items = {v: (tmp_path / v, cache_key(v=v)) for v in ("v1", "v2")}
    first = per_video_records(items, make, "rows.json")
    assert made == ["v1", "v2"] and first.reused == 0
    assert first.folders == [tmp_path / "v1", tmp_path / "v2"]
    assert (tmp_path / "v2" / "a.txt").read_text() == "v2"
    again = per_video_records(items, make, "rows.json")
    assert made == ["v1", "v2"] and again.reused == 2 and again.rows == first.rows
    # a changed key remakes only that video; a failing make leaves its old folder whole
    items["v1"] = (tmp_path / "v1", cache_key(v="v1", changed=True))
    with pytest.raises(RuntimeError, match="boom"):
        per_video_records(items, lambda v, tmp, f: (_ for _ in ()).throw(RuntimeError("boom")))
    assert is_cached(tmp_path / "v1", cache_key(v="v1"))
    third = per_video_records(items, make, "rows.json")
    assert made == ["v1", "v2", "v1"] and third.reused == 1
