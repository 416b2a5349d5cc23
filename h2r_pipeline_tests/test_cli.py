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


def test_batch_commands_refuse_bad_names_missing_folders_and_a_missing_instance(
        tmp_path, capsys, monkeypatch):
    assert cli.main(["--data-root", str(tmp_path), "batch", "add", "bad name!"]) == 2
    assert "'bad name!' is not a batch name" in capsys.readouterr().err
    assert cli.main(["--data-root", str(tmp_path), "batch", "run", "lab_day3"]) == 2
    assert "raw/lab_day3 does not exist: copy the batch's videos" in capsys.readouterr().err
    (tmp_path / "raw" / "lab_day3").mkdir(parents=True)
    monkeypatch.delenv("DAGSTER_HOME", raising=False)
    assert cli.main(["--data-root", str(tmp_path), "batch", "add", "lab_day3"]) == 2
    assert "DAGSTER_HOME is not set" in capsys.readouterr().err


def test_batch_run_of_a_folder_without_any_good_video_fails_naming_batch_and_counts(
        tmp_path, capsys, monkeypatch):
    import dagster as dg

    batch = tmp_path / "raw" / "junk"
    batch.mkdir(parents=True)
    (batch / "a.mp4").write_bytes(b"not a video")
    (batch / "b.mp4").write_bytes(b"")
    (tmp_path / "models").mkdir()
    home = tmp_path / "home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    # the models are not needed to find that no video is usable: ingest fails first
    from h2r_pipeline.storage.io_manager import partition_file, write_table

    for model in cli.BATCH_MODELS:
        write_table(pd.DataFrame({"checkpoint": ["x"]}),
                    partition_file(tmp_path / "warehouse", model, None), None)
    assert cli.main(["--data-root", str(tmp_path), "batch", "run", "junk"]) == 1
    err = capsys.readouterr().err
    assert "batch 'junk': no video was accepted" in err
    assert "2 rejected: 1 empty_file, 1 not_a_video" in err
    assert dg.DagsterInstance.get().has_dynamic_partition("video_batches", "junk")
