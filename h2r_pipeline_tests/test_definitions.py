import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import dagster as dg

REPO = Path(__file__).resolve().parent.parent
GRAPHQL_ASSETS = b'{"query": "{ assetNodes { assetKey { path } } }"}'


def test_definitions_load_with_the_whole_chain():
    from h2r_pipeline.definitions import defs

    keys = {k.to_user_string() for k in defs.resolve_asset_graph().get_all_asset_keys()}
    assert {"raw_videos", "rejected_videos", "downsampled_clips", "keyframes"} <= keys
    assert defs.resolve_job_def("video_batch_job") is not None


def test_dagster_definitions_validate_cli(tmp_path):
    env = {**os.environ, "DAGSTER_HOME": str(tmp_path)}
    (tmp_path / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    out = subprocess.run(
        [str(Path(sys.executable).parent / "dagster"), "definitions", "validate",
         "-m", "h2r_pipeline.definitions"],
        cwd=REPO, capture_output=True, text=True, timeout=240, env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dagster_dev_serves_the_asset_graph(tmp_path):
    port = _free_port()
    env = {**os.environ, "DAGSTER_HOME": str(tmp_path), "H2R_DATA_ROOT": str(tmp_path / "data")}
    (tmp_path / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    # its own process group: `dagster dev` started in the background ignores SIGINT/SIGTERM
    proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "dagster"), "dev", "-m", "h2r_pipeline.definitions",
         "-h", "127.0.0.1", "-p", str(port)],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        body, deadline = b"", time.time() + 180
        while time.time() < deadline:
            try:
                req = urllib.request.Request(
                    f"http://127.0.0.1:{port}/graphql", data=GRAPHQL_ASSETS,
                    headers={"Content-Type": "application/json"},
                )
                body = urllib.request.urlopen(req, timeout=5).read()
                if b"keyframes" in body:
                    break
            except OSError:
                pass
            time.sleep(1.0)
        assert b"keyframes" in body and b"raw_videos" in body
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def test_batch_sensor_adds_partitions_for_new_folders(tmp_path):
    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import H2RPaths

    raw = tmp_path / "raw"
    (raw / "b_one").mkdir(parents=True)
    (raw / "b_one" / "clip.mp4").write_bytes(b"video")
    (raw / "b_one" / "READY").touch()
    (raw / "copying").mkdir()  # no labels, no marker and just written: not ready yet
    (raw / "copying" / "clip.mp4").write_bytes(b"video")
    sensor = defs.resolve_sensor_def("new_video_batch_sensor")
    instance = dg.DagsterInstance.ephemeral()
    ctx = dg.build_sensor_context(instance=instance, resources={"paths": H2RPaths(root=str(tmp_path))})
    result = sensor(ctx)
    assert [r.partition_key for r in result.run_requests] == ["b_one"]
    assert result.dynamic_partitions_requests[0].partition_keys == ["b_one"]
    instance.add_dynamic_partitions("video_batches", ["b_one"])
    skip = sensor(dg.build_sensor_context(instance=instance,
                                          resources={"paths": H2RPaths(root=str(tmp_path))}))
    assert "copying: changed" in skip.skip_message and "until 60 s without change" in skip.skip_message
