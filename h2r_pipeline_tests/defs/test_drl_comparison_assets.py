"""The DRL comparison through real materialisations (smoke profile): the partitioned runs, the
pooled table and curves in DuckDB, the figures on the asset pages."""

import dagster as dg
import pytest

from h2r_pipeline.defs import drl_comparison as assets
from h2r_pipeline.defs.common import H2RPaths, H2RProfile
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager

TRAIN = {"ops": {"drl_comparison": {"config": {"allow_training": True}}}}


@pytest.fixture(scope="module")
def materialised(tmp_path_factory):
    root = tmp_path_factory.mktemp("drl") / "data"
    resources = {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root)),
                 "profile": H2RProfile(name="smoke")}
    instance = dg.DagsterInstance.ephemeral()
    for run in ("ppo-s0", "td3_paper-s1"):
        res = dg.materialize([assets.drl_comparison], instance=instance, resources=resources,
                             partition_key=dg.MultiPartitionKey({"action": "reach", "run": run}),
                             run_config=TRAIN)
        assert res.success
    res = dg.materialize([assets.drl_comparison, assets.drl_comparison_report],
                         selection=[assets.drl_comparison_report], instance=instance,
                         resources=resources)
    assert res.success
    return root, resources, instance, res


def test_the_pooled_table_and_curves_are_in_duckdb(materialised):
    root, *_ = materialised
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    table = cat.query("SELECT * FROM drl_comparison_table ORDER BY prior, threshold_cm")
    # ppo with and without demonstrations; td3_paper-s1 is outside the profile (one seed)
    assert sorted(set(zip(table["algorithm"], table["prior"], strict=True))) == [
        ("ppo", "demos"), ("ppo", "none")]
    assert table["threshold_cm"].tolist() == [1.0, 2.0, 3.0, 4.0] * 2
    assert (table["wilson_low"] <= table["success_rate"]).all()
    curves = cat.query("SELECT prior, count(*) AS n FROM drl_learning_curves GROUP BY prior")
    assert set(curves["prior"]) == {"demos", "none"} and (curves["n"] > 0).all()
    runs = cat.query("SELECT DISTINCT source FROM drl_comparison")
    assert runs["source"].tolist() == ["trained"]


def test_the_report_shows_the_figures_on_the_asset_pages(materialised):
    *_, res = materialised
    meta = {e.asset_key.to_user_string(): e.materialization.metadata
            for e in res.get_asset_materialization_events()}
    table_meta, curve_meta = meta["drl_comparison_table"], meta["drl_learning_curves"]
    for name in ("box_demos", "success_none", "return_demos"):
        assert name in table_meta
    for name in ("steps_demos", "episodes_none"):
        assert name in curve_meta
    best = [r.data for r in table_meta["best_at_2cm"].value.records]
    assert {r["prior"] for r in best} == {"demos", "none"} and {r["best"] for r in best} == {"ppo"}


def test_a_partition_with_no_stored_run_fails_with_how_to_train_it(materialised):
    _, resources, instance, _ = materialised
    with pytest.raises(dg.Failure, match="drl_comparison_job allows training"):
        dg.materialize([assets.drl_comparison], instance=instance, resources=resources,
                       partition_key=dg.MultiPartitionKey({"action": "pick", "run": "sac-s2"}))


def test_a_stored_partition_is_reused_without_training(materialised):
    _, resources, instance, _ = materialised
    res = dg.materialize([assets.drl_comparison], instance=instance, resources=resources,
                         partition_key=dg.MultiPartitionKey({"action": "reach", "run": "ppo-s0"}))
    meta = res.get_asset_materialization_events()[0].materialization.metadata
    assert meta["sources"].value == "run store"
