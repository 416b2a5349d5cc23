"""benchmarks/real_clips.py: the per-stage table's noun stage and its groups."""

import importlib.util
from pathlib import Path

import pandas as pd

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "real_clips.py"
_spec = importlib.util.spec_from_file_location("real_clips", _PATH)
real_clips = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(real_clips)


def test_noun_right_reads_the_phrase_noun_against_the_annotated_object():
    assert real_clips.noun_right("black charger", "mobile charger") is True
    assert real_clips.noun_right("black stethoscope", "mobile charger") is False
    assert real_clips.noun_right("Box", "box") is True
    assert real_clips.noun_right(None, "box") is False
    assert real_clips.noun_right("", "box") is False
    assert real_clips.noun_right("red box", "") is None
    assert real_clips.noun_right("red box", float("nan")) is None


def test_stage_table_gives_noun_right_over_the_positives_only():
    none = real_clips.NONE_COMMAND
    df = pd.DataFrame([
        {"reference": "pick box up", "with_hand": True, "type_ok": True, "noun_ok": True},
        {"reference": "reach book", "with_hand": False, "type_ok": False, "noun_ok": False},
        {"reference": "put cup onto cup", "with_hand": True, "type_ok": True, "noun_ok": False},
        {"reference": none, "with_hand": False, "type_ok": True, "noun_ok": None},
    ]).assign(**{f"bleu{n}": 0.5 for n in range(1, 5)})
    table = real_clips.stage_table(df).set_index("clips")
    assert table.loc["positives", "noun right"] == 1 / 3
    assert table.loc["positives", "action type"] == 2 / 3
    assert pd.isna(table.loc["look-alikes/negatives", "noun right"])
    assert table.loc["all", "n"] == 4
