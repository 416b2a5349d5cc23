import dagster as dg
import pandas as pd
import pytest

from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager

parts = dg.StaticPartitionsDefinition(["b1", "b2"])


@dg.asset(partitions_def=parts, code_version="v7")
def upstream(context: dg.AssetExecutionContext) -> pd.DataFrame:
    return pd.DataFrame({"batch": [context.partition_key] * 3, "x": [1, 2, 3]})


@dg.asset(partitions_def=parts)
def downstream(upstream: pd.DataFrame) -> pd.DataFrame:
    return upstream.assign(y=upstream["x"] * 2)


@dg.asset
def summary(downstream: pd.DataFrame) -> pd.DataFrame:
    return downstream.groupby("partition", as_index=False)["y"].sum()


def test_partitions_written_as_parquet_with_views_and_lineage(tmp_path):
    io = ParquetIOManager(root=str(tmp_path))
    for key in ["b1", "b2"]:
        res = dg.materialize([upstream, downstream], partition_key=key, resources={"io_manager": io})
        assert res.success
    assert (tmp_path / "warehouse/upstream/b1.parquet").is_file()
    assert (tmp_path / "warehouse/downstream/b2.parquet").is_file()
    res = dg.materialize([summary, downstream, upstream], selection=[summary],
                         resources={"io_manager": io})
    assert res.success
    cat = Catalog(tmp_path / "h2r.duckdb", tmp_path / "warehouse")
    assert cat.query("SELECT * FROM summary ORDER BY partition")["y"].tolist() == [12, 12]
    lin = cat.query("SELECT asset, partition, code_version, inputs, row_count FROM lineage "
                    "WHERE kind = 'table' ORDER BY asset, partition")
    up = lin[lin.asset == "upstream"]
    assert up["code_version"].tolist() == ["v7", "v7"]
    down_b1 = lin[(lin.asset == "downstream") & (lin.partition == "b1")].iloc[0]
    assert '"upstream"' in down_b1["inputs"] and '"b1"' in down_b1["inputs"]
    summ = lin[lin.asset == "summary"].iloc[0]
    assert summ["inputs"].count('"downstream"') == 2


def test_non_dataframe_output_is_a_clear_error(tmp_path):
    @dg.asset
    def bad() -> dict:
        return {"a": 1}

    with pytest.raises(Exception, match="stores pandas DataFrames"):
        dg.materialize([bad], resources={"io_manager": ParquetIOManager(root=str(tmp_path))})


def test_missing_upstream_partition_names_the_file(tmp_path):
    io = ParquetIOManager(root=str(tmp_path))
    with pytest.raises(Exception, match="has not been materialised"):
        dg.materialize([upstream, downstream], selection=[downstream], partition_key="b1",
                       resources={"io_manager": io})


def test_a_run_clears_stale_temporaries_anywhere_in_the_warehouse(tmp_path):
    import os
    import time

    other = tmp_path / "warehouse" / "other_asset"
    other.mkdir(parents=True)
    stale, fresh = other / ".tmp-killed.parquet", other / ".tmp-live.parquet"
    stale.write_bytes(b"half")
    fresh.write_bytes(b"in progress")
    old = time.time() - 2 * 3600
    os.utime(stale, (old, old))
    assert dg.materialize([upstream], partition_key="b1",
                          resources={"io_manager": ParquetIOManager(root=str(tmp_path))}).success
    assert not stale.exists() and fresh.exists()


def test_recompute_setting_of_the_io_manager_forces_a_recompute(tmp_path, monkeypatch):
    from h2r_pipeline.defs.common import reuse_stored
    from h2r_pipeline.storage.reuse import RECOMPUTE_ENV

    @dg.asset
    def counted(context: dg.AssetExecutionContext) -> dg.Output[pd.DataFrame]:
        if (hit := reuse_stored(context)) is not None:
            return hit
        return dg.Output(pd.DataFrame({"x": [1]}))

    def reused(**io) -> bool:
        res = dg.materialize([counted], resources={
            "io_manager": ParquetIOManager(root=str(tmp_path), **io)})
        return res.asset_materializations_for_node("counted")[0].metadata["reused"].value

    monkeypatch.delenv(RECOMPUTE_ENV, raising=False)
    assert reused() is False and reused() is True
    assert reused(recompute="counted") is False
    monkeypatch.setenv(RECOMPUTE_ENV, "all")
    assert reused() is False and reused(recompute="") is True
