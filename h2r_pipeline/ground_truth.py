"""Ground truth beside predictions, for evaluation only.

Inference never reads a batch's labels (the ``annotations`` asset); the evaluation assets
join them to what the pipeline predicted, by ``(partition, video_id)``. Videos whose ground
truth lacks the label being scored are left out of that score, so a partly labelled batch
gives a table over its labelled videos and an unlabelled one gives none.
"""

from __future__ import annotations

import pandas as pd

KEY = ["partition", "video_id"]


def with_ground_truth(predictions: pd.DataFrame, annotations: pd.DataFrame,
                      label: str) -> pd.DataFrame:
    """The prediction rows whose video has a non-empty ground-truth ``label`` (``action`` or
    ``command``), with columns ``gt_<label>`` and ``split`` from the annotations added."""
    gt = f"gt_{label}"
    columns = list(dict.fromkeys([*KEY, *predictions.columns, gt, "split"]))
    if predictions.empty or annotations.empty or label not in annotations:
        return pd.DataFrame(columns=columns)
    key = [k for k in KEY if k in predictions and k in annotations]
    truth = annotations.loc[annotations[label].fillna("") != "", [*key, label, "split"]]
    truth = truth.rename(columns={label: gt})
    preds = predictions.drop(columns=[c for c in ("split", gt) if c in predictions])
    return preds.merge(truth, on=key, how="inner").reset_index(drop=True)

