"""The asset checks on evaluation tables, run on real materialisations of stand-in tables."""

import dagster as dg
import pandas as pd

from h2r_pipeline.defs import checks
from h2r_pipeline.defs.common import H2RPaths
from h2r_pipeline.storage.io_manager import ParquetIOManager


def _accuracy(rows):
    @dg.asset(name="action_accuracy")
    def stand_in() -> pd.DataFrame:
        return pd.DataFrame(rows, columns=["test_set", "top1", "top5", "clips"])

    return stand_in


def _evaluations(res):
    return {(e.asset_key.to_user_string(), e.check_name): e
            for e in (ev.event_specific_data for ev in res.all_events
                      if ev.event_type_value == "ASSET_CHECK_EVALUATION")}


def _run(root, instance, rows):
    res = dg.materialize([_accuracy(rows), checks.action_accuracy_checks], instance=instance,
                         resources={"io_manager": ParquetIOManager(root=str(root)),
                                    "paths": H2RPaths(root=str(root))})
    assert res.success
    return _evaluations(res)


def test_accuracy_out_of_range_and_a_drop_since_the_last_run_are_flagged(tmp_path):
    instance = dg.DagsterInstance.ephemeral()
    first = _run(tmp_path, instance, [("test set 1", 80.0, 95.0, 20)])
    assert first[("action_accuracy", "rates_in_range")].passed
    assert first[("action_accuracy", "no_regression")].passed

    second = _run(tmp_path, instance, [("test set 1", 70.0, 140.0, 20)])
    assert not second[("action_accuracy", "rates_in_range")].passed
    drop = second[("action_accuracy", "no_regression")]
    assert not drop.passed and drop.severity == dg.AssetCheckSeverity.WARN
    assert drop.metadata["regressions"].value == {
        "test set 1 top1": {"previous": 80.0, "current": 70.0}}


def test_policy_evaluation_without_baselines_warns_with_the_missing_ones(tmp_path):
    @dg.asset(name="policy_evaluation")
    def only_td3() -> pd.DataFrame:
        return pd.DataFrame([{"algorithm": "td3", "action": a, "threshold_cm": 2.0,
                              "success_rate": 0.9, "wilson_low": 0.8, "wilson_high": 0.95,
                              "episodes": 100} for a in ("reach", "pick", "move", "put")])

    res = dg.materialize([only_td3, checks.policy_evaluation_checks],
                         instance=dg.DagsterInstance.ephemeral(),
                         resources={"io_manager": ParquetIOManager(root=str(tmp_path)),
                                    "paths": H2RPaths(root=str(tmp_path))})
    found = _evaluations(res)
    assert found[("policy_evaluation", "rates_in_range")].passed
    every = found[("policy_evaluation", "every_policy_evaluated")]
    assert not every.passed and every.severity == dg.AssetCheckSeverity.WARN
    assert every.metadata["evaluated"].value == 4 and len(every.metadata["missing"].value) == 16
