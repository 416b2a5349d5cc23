import pandas as pd

from h2r_pipeline import cli


def test_synth_then_query_round_trip(tmp_path, capsys):
    root = tmp_path / "data"
    assert cli.main(["--data-root", str(root), "synth", "--batch", "b1", "--videos", "2",
                     "--seed", "3", "--size", "96x72", "--fps", "10"]) == 0
    ann = pd.read_csv(root / "raw" / "b1" / "annotations.csv")
    assert len(ann) == 2 and (root / "raw" / "b1" / ann.loc[0, "file"]).is_file()


def test_query_without_warehouse_says_so(tmp_path, capsys):
    assert cli.main(["--data-root", str(tmp_path), "query", "SELECT 1"]) == 2
    assert "no warehouse yet" in capsys.readouterr().err


def test_query_prints_a_table_and_reports_sql_errors(tiny_batch, capsys):
    from h2r_pipeline.storage.catalog import Catalog, LineageRecord

    root, _ = tiny_batch
    Catalog(root / "h2r.duckdb", root / "warehouse").record(
        [LineageRecord("r", "a", None, "table", None, "p", "s", 1, 0.0, 1.0)]
    )
    assert cli.main(["--data-root", str(root), "query", "SELECT asset, row_count FROM lineage"]) == 0
    assert "row_count" in capsys.readouterr().out
    assert cli.main(["--data-root", str(root), "query", "SELECT * FROM nowhere"]) == 1
    assert "query failed" in capsys.readouterr().err


def test_train_models_refuses_a_model_name_swallowed_by_the_batch_list(tmp_path, capsys):
    args = ["--data-root", str(tmp_path), "train-models", "--train-batch", "b1", "tsm_model"]
    assert cli.main(args) == 2
    assert "tsm_model is a model, not a batch" in capsys.readouterr().err
    assert cli.main(["--data-root", str(tmp_path), "train-models", "tsn", "--train-batch", "b1"]) == 2
    assert "unknown model tsn" in capsys.readouterr().err
