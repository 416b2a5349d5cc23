"""Per-stage figures of the understanding chain on rendered batches: hand, object, action, BLEU.

Renders two held-out batches (standard objects, all split ``test``, and novel objects) with the
demo's generator seeds (which no committed model trained on), runs the per-batch assets up to
``commands`` and the evaluation assets (``action_accuracy``, ``command_bleu``) through Dagster
with the committed quick models, and prints, per batch, beside the ground truth of the renders:

- hand found: share of keyframes whose truth shows the hand where ``hand_object_crops`` holds a
  hand box at least half inside the truth box of the hand body (hand and sleeve);
- object right: share of videos whose chosen pickable box overlaps the manipulated object's truth
  box in the same frame with IoU >= 0.3 (the selected pickable of ``selected_objects`` on the
  TSM path; on the physical path the object ``physical_interactions`` segmented and tracked,
  in the frame it was segmented on, else its contact box);
- action type: the command's robot primitive (reach, pick, move, put or none) equals the truth's;
- TSM: top-1 of ``action_labels`` against the ten classes (the TSM runs on both paths);
- sentence BLEU-1..4 of ``commands`` (the authors' style, mean over videos), and the corpus BLEU
  of ``command_bleu`` for ours and its ablations (ours w/o key frame, ours w/o object sel.,
  Video2Command).

``--path`` picks the chain: ``classical`` (the renderer-tuned detector + the TSM, what ``auto``
gives a rendered batch), ``landmarks`` (MediaPipe hands + the physical action
path, what recorded footage runs), ``default`` (whatever ``auto`` resolves to) or ``both``
(the default: classical and landmarks on the same renders, each with a warehouse of its own,
in one table: the pretrained path's figures always beside the classical ones).

    python benchmarks/synthetic_per_stage.py --videos 10 --novel 6 --data-root /tmp/stage
    python benchmarks/synthetic_per_stage.py --path landmarks --data-root /tmp/stage_landmarks
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PATHS = {"classical": ("classical", "tsm"), "landmarks": ("landmarks", "physical"),
         "default": ("auto", "auto")}


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _inside(det, truth) -> float:
    ix = max(0.0, min(det[2], truth[2]) - max(det[0], truth[0]))
    iy = max(0.0, min(det[3], truth[3]) - max(det[1], truth[1]))
    area = max(det[2] - det[0], 1e-6) * max(det[3] - det[1], 1e-6)
    return ix * iy / area


def stage_table(root: Path, batch: str, physical: bool):
    """The per-stage figures of one batch from its warehouse tables and render truth."""
    import numpy as np
    import pandas as pd

    from h2r_pipeline.storage.io_manager import partition_file
    from h2r_pipeline.video_understanding.language.metrics import sentence_bleu_scores
    from h2r_pipeline.vocabulary import ACTIONS, NONE_COMMAND

    wh = root / "warehouse"

    def table(name: str) -> pd.DataFrame:
        return pd.read_parquet(partition_file(wh, name, batch))

    ann = pd.read_csv(root / "raw" / batch / "annotations.csv")
    truth = pd.read_parquet(root / "raw" / batch / "frame_truth.parquet")
    hand_t = truth[(truth["kind"] == "hand") & truth["visible"]].set_index(
        ["video_id", "frame_index"])
    obj_t = truth[truth["role"] == "manipulated"].set_index(["video_id", "frame_index"])
    keys, dets = table("keyframes"), table("hand_object_crops")
    hands = dets[dets["kind"] == "hand"]
    found = []
    for r in keys.itertuples():
        if (r.video_id, r.frame_index) not in hand_t.index:
            continue
        t = hand_t.loc[(r.video_id, r.frame_index)]
        tb = (t["x1"], t["y1"], t["x2"], t["y2"])
        hs = hands[(hands["video_id"] == r.video_id) & (hands["frame_index"] == r.frame_index)]
        found.append(any(_inside((h.x1, h.y1, h.x2, h.y2), tb) >= 0.5 for h in hs.itertuples()))

    right = []
    if physical:
        phys, clips = table("physical_interactions"), table("downsampled_clips")
        for r in phys.itertuples():
            facts = json.loads(r.facts or "{}")
            # the object segmented and tracked (``object_box``, where it was seen whole), else
            # the region the fingertips reached at contact
            box, pos = facts.get("object_box"), facts.get("object_frame")
            if box is None or pos is None:
                box, pos = facts.get("contact_box"), facts.get("contact_frame")
            ok = False
            if box is not None and pos is not None:
                fi = int(clips[clips["video_id"] == r.video_id].sort_values("frame_index")
                         ["frame_index"].iloc[int(pos)])
                t = obj_t.loc[(r.video_id, fi)]
                ok = bool(t["visible"]) and _iou(box, (t["x1"], t["y1"], t["x2"], t["y2"])) >= 0.3
            right.append(ok)
        right += [False] * (len(ann) - len(phys))
    else:
        sel = table("selected_objects")
        sel = sel[sel["role"] == "pickable"].set_index("video_id")
        for vid in ann["video_id"]:
            ok = False
            if vid in sel.index:
                s = sel.loc[[vid]].iloc[0]
                t = obj_t.loc[(vid, int(s["frame_index"]))]
                ok = bool(t["visible"]) and _iou((s["x1"], s["y1"], s["x2"], s["y2"]),
                                                 (t["x1"], t["y1"], t["x2"], t["y2"])) >= 0.3
            right.append(ok)

    cmds = table("commands").set_index("video_id").reindex(ann["video_id"])
    labels = table("action_labels").set_index("video_id").reindex(ann["video_id"])

    def prim(a) -> str:
        return ACTIONS[a].primitive if isinstance(a, str) and a in ACTIONS else "none"

    typ = [prim(p) == prim(t) for p, t in zip(cmds["action"], ann["action"], strict=True)]
    tsm = (labels["action"].to_numpy() == ann["action"].to_numpy())
    hyps = [c if isinstance(c, str) and c != NONE_COMMAND else "" for c in cmds["command"]]
    bleu = sentence_bleu_scores(list(ann["command"]), hyps)
    return {"batch": batch, "videos": len(ann), "hand found": float(np.mean(found)),
            "hand keyframes": len(found), "object right": float(np.mean(right)),
            "action type": float(np.mean(typ)), "TSM top-1": float(np.mean(tsm)),
            **{f"BLEU-{k}": bleu[f"bleu{k}"] for k in range(1, 5)}}


def render_batches(root: Path, videos: int, novel: int, size: tuple[int, int]) -> dict | None:
    """Render the two held-out batches under ``root/raw`` (kept when already there)."""
    from h2r_pipeline.splits import video_batch
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    batches = {"stage_std": ("standard", videos, video_batch("sample").seed),
               "stage_novel": ("novel", novel, video_batch("sample_novel").seed)}
    for name, (objset, n, seed) in batches.items():
        if not (root / "raw" / name / "annotations.csv").is_file():
            t0 = time.time()
            # in a spawned child, as the demo does: torch segfaults in a process that loaded
            # PyBullet's EGL renderer (Mesa llvmpipe) before it loads the TSM
            child = multiprocessing.get_context("spawn").Process(
                target=generate_batch, args=(root / "raw" / name, SynthConfig(
                    n_videos=n, seed=seed, object_set=objset, size=size, test_fraction=1.0)))
            child.start()
            child.join()
            if child.exitcode != 0:
                print(f"rendering {name} failed (exit code {child.exitcode})")
                return None
            print(f"rendered {name}: {n} videos in {time.time() - t0:.0f} s", flush=True)
    return batches


def run_path(root: Path, path: str, batches: dict):
    """Run the chain named by ``path`` on the batches under ``root``: (per-stage rows, corpus
    BLEU table), or None when a job failed."""
    os.environ.update(H2R_DATA_ROOT=str(root), H2R_PROFILE="quick")
    import dagster as dg
    import pandas as pd

    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import video_batches
    from h2r_pipeline.storage.catalog import Catalog

    if not (root / "models").exists():
        (root / "models").symlink_to(REPO / "data" / "models")
    detector, source = PATHS[path]
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, list(batches))
    chain = [dg.AssetKey(k) for k in (
        "raw_videos", "annotations", "rejected_videos", "downsampled_clips", "keyframes",
        "hand_object_crops", "selected_objects", "object_names", "action_labels",
        "physical_interactions", "commands")]
    batch_cfg = {"ops": {"hand_object_crops": {"config": {"backend": detector}},
                         "physical_interactions": {"config": {"source": source,
                                                              "detector": detector}}}}
    t0 = time.time()
    res = defs.resolve_job_def("models_job").execute_in_process(instance=instance,
                                                                 raise_on_error=False)
    if not res.success:
        print("models_job failed")
        return None
    for name in batches:
        res = defs.resolve_job_def("video_batch_job").execute_in_process(
            instance=instance, partition_key=name, asset_selection=chain, run_config=batch_cfg,
            raise_on_error=False)
        if not res.success:
            print(f"video_batch_job failed on {name}")
            return None
        print(f"{path}: chain on {name} done at {time.time() - t0:.0f} s", flush=True)
    res = defs.resolve_job_def("video_evaluation_job").execute_in_process(
        instance=instance, raise_on_error=False,
        run_config={"ops": {"command_bleu": {"config": {"hoi": {"backend": detector}}}}})
    if not res.success:
        print("video_evaluation_job failed")
        return None
    print(f"{path}: chain and evaluation in {time.time() - t0:.0f} s", flush=True)
    physical = path == "landmarks" or (path == "default" and all(
        pd.read_parquet(root / "warehouse" / "physical_interactions" / f"{b}.parquet").shape[0]
        for b in batches))
    rows = [{"path": f"{path} ({detector} + {'physical' if physical else 'TSM'})",
             **stage_table(root, b, physical)} for b in batches]
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    bleu = cat.query("SELECT method, split, bleu1, bleu2, bleu3, bleu4, videos FROM command_bleu "
                     "WHERE style = 'corpus' ORDER BY split, method")
    bleu.insert(0, "path", path)
    return rows, bleu


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--path", choices=[*sorted(PATHS), "both"], default="both",
                    help="the chain; both (the default): classical and landmarks on the same "
                         "renders, side by side")
    ap.add_argument("--data-root", default="", help="reuse this data root (default: a temp dir)")
    ap.add_argument("--videos", type=int, default=20, help="standard-object test videos")
    ap.add_argument("--novel", type=int, default=10, help="novel-object videos")
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    base = Path(args.data_root or tempfile.mkdtemp(prefix="per_stage_"))
    w, h = (int(v) for v in args.size.split("x"))
    paths = ["classical", "landmarks"] if args.path == "both" else [args.path]
    first = base / "data"
    batches = render_batches(first, args.videos, args.novel, (w, h))
    if batches is None:
        return 1
    import pandas as pd
    import torch

    torch.set_num_threads(1)
    rows, bleus = [], []
    for i, path in enumerate(paths):
        root = first if i == 0 else base / f"data_{path}"
        if i and not (root / "raw").exists():
            # the same renders, a warehouse of its own
            root.mkdir(parents=True, exist_ok=True)
            shutil.copytree(first / "raw", root / "raw")
        got = run_path(root, path, batches)
        if got is None:
            return 1
        rows += got[0]
        bleus.append(got[1])
    print("\nper stage (hand found on keyframes; object right: IoU >= 0.3; action type: the "
          "robot primitive):")
    print(pd.DataFrame(rows).round(3).to_string(index=False))
    print("\ncommand_bleu (corpus BLEU, ours and the ablations):")
    print(pd.concat(bleus).round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
