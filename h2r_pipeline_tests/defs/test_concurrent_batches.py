import shutil
import subprocess
import sys
import textwrap

from h2r_pipeline.storage.catalog import Catalog

RUN_BATCH = textwrap.dedent(
    """
    import sys
    import dagster as dg
    from h2r_pipeline.defs import ingest, video
    from h2r_pipeline.defs.common import H2RPaths, video_batches
    from h2r_pipeline.storage.io_manager import ParquetIOManager
    root, batch = sys.argv[1], sys.argv[2]
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    res = dg.materialize(
        dg.load_assets_from_modules([ingest, video]), partition_key=batch, instance=instance,
        resources={"io_manager": ParquetIOManager(root=root), "paths": H2RPaths(root=root)},
    )
    sys.exit(0 if res.success else 1)
    """
)


def test_two_processes_materialising_two_batches_at_once_both_complete(tiny_batch):
    root, batch = tiny_batch
    shutil.copytree(root / "raw" / batch, root / "raw" / "tiny2")
    procs = [
        subprocess.Popen([sys.executable, "-c", RUN_BATCH, str(root), b],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for b in (batch, "tiny2")
    ]
    for p in procs:
        out, _ = p.communicate(timeout=300)
        assert p.returncode == 0, out.decode()[-3000:]
        assert b"database is locked" not in out and b"Could not set lock" not in out
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    counts = cat.query("SELECT partition, count(*) AS n FROM raw_videos GROUP BY 1 ORDER BY 1")
    assert counts.to_dict("list") == {"partition": ["tiny", "tiny2"], "n": [3, 3]}
    lineage = cat.query("SELECT partition, count(DISTINCT asset) AS n FROM lineage "
                        "WHERE kind = 'table' GROUP BY 1 ORDER BY 1")
    assert lineage["n"].tolist() == [5, 5]  # raw, rejected, annotations, clips, keyframes
