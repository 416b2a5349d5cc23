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



#: what a command is scored against where its video is labelled (the verdict's fields)
VERDICT_FIELDS = ("command_matched", "action_matched", "object_matched")
#: the label of a command whose video has no ground truth: nothing says it is right
UNVERIFIED = "unverified"


def _parts(command: str | None) -> tuple[str, str] | None:
    """(action class, object phrase) of a command, None when it does not parse."""
    from h2r_pipeline.vocabulary import CommandError, parse_command

    if not command:
        return None
    try:
        parsed = parse_command(command)
    except CommandError:
        return None
    return parsed.action, parsed.object


def command_verdict(command: str, truth: str | None) -> dict[str, bool | None]:
    """Whether ``command`` is the labelled ``truth``: the whole command, its action class and
    its object phrase; every field is None when the video has no labelled command."""
    if not truth:
        return dict.fromkeys(VERDICT_FIELDS)
    said, meant = _parts(command), _parts(truth)
    norm = " ".join(str(command).lower().split()) == " ".join(truth.lower().split())
    return {"command_matched": norm,
            "action_matched": said is not None and meant is not None and said[0] == meant[0],
            "object_matched": said is not None and meant is not None and said[1] == meant[1]}


def verdict_label(verdict: dict[str, bool | None], executed: bool, success: bool) -> str:
    """One line of what is known about a command's outcome, truth first: ``command matched``
    only where the ground truth says so, ``unverified`` where there is none, then what the
    simulator did with it (``executed: success`` alone never means the command was right)."""
    ran = ("executed: success" if success else "executed: failure") if executed \
        else "not executed"
    if verdict.get("command_matched") is None:
        return f"{UNVERIFIED} (no ground truth); {ran}"
    if verdict["command_matched"]:
        return f"command matched; {ran}"
    parts = [f"action {'matched' if verdict['action_matched'] else 'wrong'}",
             f"object {'matched' if verdict['object_matched'] else 'wrong'}"]
    return f"command wrong ({', '.join(parts)}); {ran}"


def verified_success(verdict: dict[str, bool | None], executed: bool, success: bool) -> bool:
    """The only outcome shown in green: the labelled command, run, and successful."""
    return bool(verdict.get("command_matched")) and executed and success


#: the headline's keys on an asset page: short, since the page's key column takes the width
#: of its longest key from the pictures beside it
HEADLINE_MATCHED = "label_match"
HEADLINE_EXECUTED = "executed"


def headline(verdicts: list[dict[str, bool | None]], executed: list[bool]) -> dict[str, str]:
    """The two fractions an asset page leads with: videos whose command matches the ground
    truth (over the labelled ones) and commands the simulator executed (over all)."""
    labelled = [v for v in verdicts if v.get("command_matched") is not None]
    matched = sum(bool(v["command_matched"]) for v in labelled)
    ran = sum(bool(e) for e in executed)

    def frac(k: int, n: int) -> str:
        return f"{k}/{n} ({100 * k / n:.0f}%)" if n else f"{k}/{n}"

    return {HEADLINE_MATCHED: frac(matched, len(labelled)) if labelled
            else f"{UNVERIFIED}: no video of the batch has a labelled command",
            HEADLINE_EXECUTED: frac(ran, len(executed))}
