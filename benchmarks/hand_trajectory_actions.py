"""Do hand trajectories help the TSM? Action top-1 of each alone and fused, synthetic and real.

1. Renders (or reuses, in ``--work``) a synthetic training batch and a synthetic test batch with
   ground truth (``h2r synth``'s ``frame_truth.parquet``).
2. Trains :class:`~h2r_pipeline.video_understanding.actions.hand_trajectory.TrajectoryClassifier` on
   the training batch's ground-truth hand boxes at 8 evenly spaced frames of F~ (MediaPipe's
   palm model finds the renderer's cartoon hand in a fifth of its frames, so the synthetic side
   uses the truth), with a fifth held out to pick the fusion weight.
3. Synthetic test: the committed TSM (``data/models/tsm_quick``) on F~, the trajectory model on
   the truth boxes, and their fusion (TSM x trajectory^w), action-class and robot action-type
   top-1.
4. ``--real FOLDER`` (videos + ``annotations.csv`` as ``benchmarks/real_clips.py`` reads):
   the same three on real clips, hands from the pretrained landmarker; the action type as the
   chain would report it (``none`` without a hand in any sampled frame) and from the bare top-1.

    .venv/bin/python benchmarks/hand_trajectory_actions.py --work /tmp/traj --real ../shared/real-dev
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))


def _frames(path: Path) -> list[np.ndarray]:
    from h2r_pipeline.video_understanding.video.frames import DownsampleConfig, downsample_video
    from h2r_pipeline.video_understanding.video.video_io import probe_video

    info = probe_video(path)
    return [f for _, _, f in downsample_video(path, info.fps, DownsampleConfig())]


def _render(folder: Path, n: int, seed: int, test_fraction: float) -> Path:
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    if not (folder / "annotations.csv").is_file():
        t0 = time.time()
        generate_batch(folder, SynthConfig(n_videos=n, seed=seed, size=(160, 120), fps=15,
                                           test_fraction=test_fraction))
        print(f"rendered {n} videos into {folder} in {time.time() - t0:.0f} s", flush=True)
    return folder


def synthetic_features(batch: Path) -> tuple[np.ndarray, list[str], list[Path]]:
    """Truth-box trajectory features, action names and video paths of a rendered batch."""
    import cv2

    from h2r_pipeline.video_understanding.actions import hand_trajectory as ht

    ann = pd.read_csv(batch / "annotations.csv")
    truth = pd.read_parquet(batch / "frame_truth.parquet")
    n_frames = truth.groupby("video_id")["frame_index"].max() + 1
    feats, paths = [], []
    for r in ann.itertuples():
        cap = cv2.VideoCapture(str(batch / r.file))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        cap.release()
        boxes = ht.truth_hand_boxes(truth, r.video_id, int(n_frames[r.video_id]))
        feats.append(ht.trajectory_features(boxes, w, h))
        paths.append(batch / r.file)
    return np.array(feats), list(ann["action"]), paths


def top1(p: np.ndarray, labels: list[str]) -> float:
    from h2r_pipeline.vocabulary import ACTION_NAMES

    return float(np.mean([ACTION_NAMES[i] == a for i, a in zip(p.argmax(1), labels, strict=True)]))


def type_top1(p: np.ndarray, labels: list[str]) -> float:
    from real_clips import action_type

    from h2r_pipeline.vocabulary import ACTION_NAMES

    return float(np.mean([action_type(ACTION_NAMES[i]) == action_type(a)
                          for i, a in zip(p.argmax(1), labels, strict=True)]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/hand_trajectory_actions"))
    ap.add_argument("--train-videos", type=int, default=400)
    ap.add_argument("--test-videos", type=int, default=120)
    ap.add_argument("--real", type=Path, default=None, help="a folder of real clips")
    ap.add_argument("--save", type=Path, default=None,
                    help="write the trajectory model (trained on the whole training batch) here")
    args = ap.parse_args(argv)

    from real_clips import action_probabilities, action_type, clip_list, load_models

    from h2r_pipeline.video_understanding.actions import hand_trajectory as ht
    from h2r_pipeline.video_understanding.hoi.hands import HandLandmarker
    from h2r_pipeline.vocabulary import ACTION_NAMES

    train = _render(args.work / "train", args.train_videos, 41, 0.0)
    test = _render(args.work / "test", args.test_videos, 43, 1.0)
    x, y, train_paths = synthetic_features(train)
    order = np.random.default_rng(0).permutation(len(y))
    val, fit_part = order[: len(y) // 5], order[len(y) // 5:]
    held = ht.TrajectoryClassifier.fit(x[fit_part], [y[i] for i in fit_part])
    tsm, tsm_config, _ = load_models("embedded")
    p_val_tsm = np.array([action_probabilities(tsm, tsm_config, _frames(train_paths[i]))
                          for i in val])
    p_val_traj = held.probabilities(x[val])
    y_val = [y[i] for i in val]
    weights = (0.0, 0.25, 0.5, 1.0, 2.0)
    scores = {w: top1(ht.fuse(p_val_tsm, p_val_traj, w), y_val) for w in weights}
    weight = max(weights, key=lambda w: (scores[w], -w))
    print("validation (synthetic train clips the trajectory model did not see; the TSM was "
          "trained on other batches): fused top-1 by weight "
          + ", ".join(f"{w}: {s:.3f}" for w, s in scores.items()) + f" -> weight {weight}")
    model = ht.TrajectoryClassifier.fit(x, y)
    if args.save:
        model.save(args.save)
        print(f"trajectory model -> {args.save} (fusion weight {weight})")

    xt, yt, paths = synthetic_features(test)
    p_tsm = np.array([action_probabilities(tsm, tsm_config, _frames(p)) for p in paths])
    p_traj = model.probabilities(xt)
    p_fused = ht.fuse(p_tsm, p_traj, weight)
    print(f"\nsynthetic test ({len(yt)} clips, seed 43):")
    for name, p in (("TSM", p_tsm), ("trajectory (truth boxes)", p_traj), ("fused", p_fused)):
        print(f"  {name:26s} class top-1 {top1(p, yt):.3f}  type top-1 {type_top1(p, yt):.3f}")

    if args.real is None:
        return 0
    clips = clip_list(args.real)
    landmarker = HandLandmarker()
    rows = []
    for c in clips.itertuples():
        frames = _frames(args.real / c.file)
        boxes = []
        for i in ht.sample_positions(len(frames)):
            hands = landmarker(frames[i])
            boxes.append(hands[0].box() if hands else None)
        h, w = frames[0].shape[:2]
        p = {"TSM": action_probabilities(tsm, tsm_config, frames)[None]}
        p["trajectory"] = model.probabilities(ht.trajectory_features(boxes, w, h))
        p["fused"] = ht.fuse(p["TSM"], p["trajectory"], weight)
        hand = any(b is not None for b in boxes)
        row = {"clip": Path(c.file).stem[:30], "truth": action_type(c.action), "hand": hand}
        for name, q in p.items():
            pred = action_type(ACTION_NAMES[int(np.argmax(q))])
            row[name] = pred if hand else "none"
            row[f"{name} top-1"] = pred
        rows.append(row)
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 200)
    print(f"\nreal clips ({args.real}, {len(df)}): action type per clip (`none` without a hand "
          f"in the sampled frames, as the chain gates it)")
    print(df[["clip", "truth", "hand", "TSM", "trajectory", "fused"]].to_string(index=False))
    for name in ("TSM", "trajectory", "fused"):
        print(f"  {name:10s} type top-1 {(df[name] == df['truth']).mean():.3f} (gated), "
              f"{(df[f'{name} top-1'] == df['truth']).mean():.3f} (bare top-1)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
