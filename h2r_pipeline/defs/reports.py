"""Per-video pages: for each video of a batch, the keyframes with the boxes the chain drew, the
selected objects with their names, the command and the robot's execution of it, as pictures."""

from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline import ground_truth, visualization
from h2r_pipeline.defs.common import (
    GROUP_REPORTS,
    H2RPaths,
    code_version,
    file_artifact_metadata,
    markdown_preview,
    picture_metadata,
    video_batches,
)

REPORT_VERSION = code_version("h2r_pipeline.visualization", "h2r_pipeline.defs.reports",
                              "h2r_pipeline.ground_truth")
PAGE_COLUMNS = ["video_id", "command", "ground_truth", "verdict", "pickable", "placeable",
                "executed", "success", "contact_sheet", "crops", "rollout"]
BOX_COLUMNS = ["frame_index", "kind", "x1", "y1", "x2", "y2"]


def _rows_of(df: pd.DataFrame, video_id: str, columns: list[str]) -> pd.DataFrame:
    """The video's rows with ``columns`` (empty when the table lacks any of them)."""
    if df.empty or not set(columns) <= set(df.columns) or "video_id" not in df:
        return pd.DataFrame(columns=columns)
    return df[df["video_id"] == video_id]


@dg.asset(partitions_def=video_batches, group_name=GROUP_REPORTS, code_version=REPORT_VERSION)
def video_pages(
    context: dg.AssetExecutionContext,
    paths: H2RPaths,
    keyframes: pd.DataFrame,
    hand_object_crops: pd.DataFrame,
    selected_objects: pd.DataFrame,
    object_names: pd.DataFrame,
    commands: pd.DataFrame,
    command_execution: pd.DataFrame,
) -> dg.Output[pd.DataFrame]:
    """Each row is one video's page: its keyframe contact sheet (hand and object boxes, the
    selected objects in red with their names), the crops of the selected objects, the fused
    command and, when the robot ran it, a filmstrip of the rollout with the outcome. The
    pictures are shown on this asset's page, one entry per video."""
    out = paths.data.artifact_dir("video_pages", context.partition_key)
    executed = command_execution.set_index("video_id").to_dict("index") \
        if len(command_execution) else {}
    truths = _truths(command_execution)
    rows, meta, files, verdicts = [], {}, [], []
    for c in commands.sort_values("video_id").itertuples():
        vid = str(c.video_id)
        names_df = _rows_of(object_names, vid, ["role", "phrase"])
        names = dict(zip(names_df["role"], names_df["phrase"], strict=True))
        run = executed.get(vid)
        pics = visualization.video_pictures(
            vid, _rows_of(keyframes, vid, ["frame_index", "path"]),
            _rows_of(hand_object_crops, vid, BOX_COLUMNS),
            _rows_of(selected_objects, vid, ["frame_index", "role", "crop_path", *BOX_COLUMNS[2:]]),
            names, str(c.command), run, out)
        ran = run is not None and run.get("used") is not None and not pd.isna(run.get("used"))
        truth = truths.get(vid)
        verdict = ground_truth.command_verdict(str(c.command), truth)
        verdicts.append(verdict)
        rows.append({"video_id": vid, "command": c.command, "ground_truth": truth,
                     "verdict": ground_truth.verdict_label(
                         verdict, ran, bool(run["success"]) if ran else False),
                     "pickable": names.get("pickable"),
                     "placeable": names.get("placeable"), "executed": ran,
                     "success": bool(run["success"]) if ran else None,
                     "contact_sheet": _str(pics.contact_sheet), "crops": _str(pics.crops),
                     "rollout": _str(pics.rollout)})
        # a short key: the page's key column is as wide as its longest key
        meta[f"video {len(rows):02d}"] = _page(context, rows[-1], pics)
        files += [p for p in (pics.contact_sheet, pics.crops, pics.rollout) if p is not None]
    df = pd.DataFrame(rows, columns=PAGE_COLUMNS)
    context.log.info(f"{len(df)} video pages, {len(files)} pictures in {out}")
    return dg.Output(df, metadata={
        **ground_truth.headline(verdicts, list(df["executed"])), "videos": len(df),
        "pages": markdown_preview(df.drop(columns=["contact_sheet", "crops", "rollout"]), 50),
        **meta, **file_artifact_metadata(files)})


def _truths(command_execution: pd.DataFrame) -> dict[str, str]:
    """Video id -> labelled command, from the execution table (which scores against it)."""
    if "ground_truth" not in command_execution or command_execution.empty:
        return {}
    gt = command_execution.dropna(subset=["ground_truth"])
    return {str(v): str(t) for v, t in zip(gt["video_id"], gt["ground_truth"], strict=True) if t}


def _str(p) -> str | None:
    return str(p) if p is not None else None


def _page(context, row: dict, pics: visualization.VideoPictures) -> dg.MetadataValue:
    """One video's entry: command, its outcome against the ground truth, its pictures."""
    parts = [f"**{row['video_id']}**: `{row['command']}` - {row['verdict']}"
             + (f" (labelled: `{row['ground_truth']}`)" if row["ground_truth"] else "")]
    for label, png in (("keyframes", pics.contact_sheet), ("crops", pics.crops),
                       ("rollout", pics.rollout)):
        if png is not None:
            md = picture_metadata(context, png, f"{row['video_id']}_{label}")
            parts.append(md.value)
    return dg.MetadataValue.md("\n\n".join(parts))


def named_crops_metadata(context, selected: pd.DataFrame, names: pd.DataFrame,
                         out_dir, limit: int = 48) -> dict:
    """``{"named_crops": picture}``: the batch's selected crops, each under its video, role and
    the name it was given (empty when nothing was selected)."""
    if selected.empty or "crop_path" not in selected:
        return {}
    phrase = {(r.video_id, r.role): r.phrase for r in names.itertuples()} if len(names) else {}
    tiles = [(visualization._read_image(r.crop_path),
              f"{r.video_id} {r.role}\n{phrase.get((r.video_id, r.role), '?')}")
             for r in selected.head(limit).itertuples()]
    png = visualization.write_png(visualization.crop_grid(tiles, width=112, columns=3),
                                  f"{out_dir}/named_crops.png")
    return {"named_crops": picture_metadata(context, png)}


#: bar colours (BGR): green only for what the ground truth confirms; the simulator's own
#: counts in blue-grey, since a command that ran may still be the wrong one
TRUTH_BAR = (90, 170, 60)
SIM_BAR = (170, 140, 110)


def rollout_metadata(context, executions: pd.DataFrame, out_dir) -> dict:
    """One filmstrip per recorded rollout, under its command and its outcome against the
    ground truth, and bars of the batch: command / action / object matched over the labelled
    videos (green), executed and simulated success over every command (not green)."""
    meta = {}
    for r in executions.sort_values("video_id").to_dict("records"):
        video = r.get("rollout_video")
        if isinstance(video, str) and video and Path(video).is_file():
            strip = visualization.rollout_filmstrip(video, f"{r['video_id']}: {r['command']}",
                                                    *visualization.rollout_outcome(r))
            png = visualization.write_png(strip, Path(out_dir) / f"{r['video_id']}_filmstrip.png")
            # a short key (the key column is as wide as the longest key); the id is on the strip
            meta[f"rollout {len(meta) + 1:02d}"] = picture_metadata(context, png)
    if len(executions):
        verdicts = [ground_truth.command_verdict(r.command, r.ground_truth)
                    for r in executions.itertuples()]
        labelled = [v for v in verdicts if v["command_matched"] is not None]
        ran = executions["used"].notna()
        won = executions["success"].astype(bool) & ran
        labels, ok, total, colours = [], [], [], []
        for field, label in (("command_matched", "command matched"),
                             ("action_matched", "action matched"),
                             ("object_matched", "object matched")):
            labels.append(label if labelled else f"{label}: n/a")
            ok.append(sum(bool(v[field]) for v in labelled))
            total.append(len(labelled))
            colours.append(TRUTH_BAR)
        labels += ["executed (sim.)", "sim. success"]
        ok += [int(ran.sum()), int(won.sum())]
        total += [len(ran)] * 2
        colours += [SIM_BAR] * 2
        png = visualization.write_png(
            visualization.outcome_bars(labels, ok, total, colours=colours),
            Path(out_dir) / "outcomes.png")
        meta["outcome_bars"] = picture_metadata(context, png)
    return meta
