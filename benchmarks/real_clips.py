"""The understanding chain on a folder of real clips: action type, hands, selected object, command.

For each clip: F -> F~ (8 fps) -> keyframes -> hand-object detection (``--detector``) ->
object selection -> naming (``--namer``) -> TSM (the committed quick model), optionally fused
with a hand-trajectory model (``--trajectory``, from ``benchmarks/hand_trajectory_actions.py
--save``) -> command (Eq. 3).
Printed per clip and overall: the action class and its robot action type (reach / pick / move /
put, ``none`` for the look-alikes) against the truth, keyframes with a hand, the selected
objects' names, the command and sentence BLEU-1..4 (a clip without a command has the reference
``none``). A contact sheet per clip (keyframes with hand skeletons, object boxes - red where a
fingertip touches -, the selected pickable in green and placeable in yellow) goes to ``--out``,
to judge by eye whether the right object was selected.

The folder holds videos, and optionally ``annotations.csv`` with columns ``file`` (relative
path), ``action`` (an action class, empty for none) and ``command``; without it only the
predictions are printed. The clips are read where they are and never copied.

    python benchmarks/real_clips.py ../shared/real-dev --out /tmp/real_clips
    python benchmarks/real_clips.py ../shared/real-dev --detector classical --namer embedded
    python benchmarks/real_clips.py ../shared/real-dev --trajectory /tmp/trajectory.pt
    python benchmarks/real_clips.py ../shared/real-dev --tracking exhaustive   # hands as before
    python benchmarks/real_clips.py ../shared/real-dev --physical-config body_control=False
    python benchmarks/real_clips.py ../shared/real-dev --physical-config object_track=off contact=longest
    python benchmarks/real_clips.py ../shared/real-dev --shift 1   # stability: frames moved 1 px

A ``--hands-cache`` folder keeps each clip's hands under a fingerprint of the frames, the hand
config, the schedule and the hand modules' source, so one folder serves every ``--tracking``
and a change to the hand code tracks again.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.defs.object_backends import HOIParams, NamerParams, make_detector
from h2r_pipeline.video_understanding.hoi.hands import draw_hands
from h2r_pipeline.video_understanding.language.algorithm1 import fuse_steps
from h2r_pipeline.video_understanding.language.metrics import sentence_bleu_scores
from h2r_pipeline.video_understanding.objects import interacted_objects as ioum
from h2r_pipeline.video_understanding.objects.object_selection import select_objects
from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes
from h2r_pipeline.video_understanding.video.video_io import VIDEO_EXTENSIONS
from h2r_pipeline.vocabulary import ACTION_NAMES, ACTIONS, NONE_COMMAND

REPO = Path(__file__).resolve().parents[1]
TSM = REPO / "data" / "models" / "tsm_quick" / "model.pt"
NAMER = REPO / "data" / "models" / "namer_quick" / "model.pt"
TILE = (240, 180)


def action_type(action: str | None) -> str:
    """The robot primitive of an action class; ``none`` for look-alikes and no action."""
    if not action or (isinstance(action, float) and np.isnan(action)):
        return "none"
    return ACTIONS[action].primitive if action in ACTIONS else "none"


_TEMPLATES = [(a, re.compile("^" + re.escape(ACTIONS[a].template).replace(r"\{object\}", ".+")
                               .replace(r"\{target\}", ".+") + "$")) for a in ACTION_NAMES]


def command_action(command: str) -> str:
    """The action class a command was rendered from ("" for ``none``)."""
    return next((a for a, rx in _TEMPLATES if rx.match(command)), "")


def clip_list(folder: Path) -> pd.DataFrame:
    """Rows ``file, action, command`` (truth columns empty when there is no annotations.csv)."""
    ann = folder / "annotations.csv"
    if ann.is_file():
        df = pd.read_csv(ann, dtype=str, keep_default_na=False)
        missing = {"file", "action", "command"} - set(df.columns)
        if missing:
            raise SystemExit(f"{ann}: lacks columns {sorted(missing)}")
        df["truth"] = True
        return df
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                   if p.suffix.lower() in VIDEO_EXTENSIONS)
    return pd.DataFrame({"file": files, "action": "", "command": "", "truth": False})


def load_models(namer: str, head: Path | None = None, tsm: Path = TSM):
    """(TSM model, its TrainConfig, namer) for the chain."""
    import torch

    from h2r_pipeline.video_understanding.actions.tsm_inference import load_tsm
    from h2r_pipeline.video_understanding.objects.object_naming import AttributeNamer

    torch.set_num_threads(1)
    model, meta = load_tsm(tsm, device="cpu")
    if namer == "embedded":
        return model, meta["config"], AttributeNamer.load(NAMER)
    if namer == "pretrained":
        from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer

        return model, meta["config"], (PretrainedNamer.load(head) if head
                                       else PretrainedNamer.load_default())
    raise SystemExit(f"unknown namer {namer!r}: expected embedded or pretrained")


def action_probabilities(model, config, frames: list[np.ndarray]) -> np.ndarray:
    import torch

    from h2r_pipeline.video_understanding.actions.tsm_inference import clip_input

    rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]
    with torch.no_grad():
        logits = model(clip_input(rgb, config)).float()
    return torch.softmax(logits, dim=1)[0].numpy()


def contact_sheet(frames, dets, hands, selected, title: str) -> np.ndarray:
    """Keyframes (at most 8) with hands, object boxes and the selected objects, and a caption."""
    chosen = {s.frame_index: s for s in selected}
    picks = [(s.role, s.frame_index, s.box) for s in selected]
    tiles = []
    keep = np.unique(np.linspace(0, len(frames) - 1, min(8, len(frames))).round().astype(int))
    for i in keep:
        f, d = frames[i], dets[i]
        im = draw_hands(f, hands[i]) if hands is not None else f.copy()
        for h in d.hands:
            cv2.rectangle(im, _pt(h.box[:2]), _pt(h.box[2:]), (0, 200, 0), 1)
        for o, c in zip(d.objects, d.contact, strict=True):
            cv2.rectangle(im, _pt(o.box[:2]), _pt(o.box[2:]), (0, 0, 255) if c else (200, 120, 0), 1)
        for role, fi, box in picks:
            if fi == d.frame_index:
                colour = (0, 255, 0) if role == "pickable" else (0, 255, 255)
                cv2.rectangle(im, _pt(box[:2]), _pt(box[2:]), colour, 3)
        tag = "*" if d.frame_index in chosen else ""
        im = cv2.resize(im, TILE)
        cv2.putText(im, f"{d.frame_index}{tag}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    return _sheet(tiles, title)



def _wrap(line: str, width: int, scale: float) -> list[str]:
    """``line`` broken at spaces into pieces that fit ``width`` pixels in OpenCV's simplex font."""
    out, cur = [], ""
    for word in line.split(" "):
        trial = f"{cur} {word}" if cur else word
        if cur and cv2.getTextSize(trial, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] > width:
            out.append(cur)
            cur = word
        else:
            cur = trial
    return out + [cur]


def _sheet(tiles: list[np.ndarray], title: str, max_chars: int | None = None) -> np.ndarray:
    """Tiles in rows of 4 (the last row padded black) under a title band; the title's lines
    are wrapped to the sheet's width, so no caption runs off the picture."""
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[k:k + 4]) for k in range(0, len(tiles), 4)])
    scale = 0.45
    lines = [piece for line in title.split("\n")
             for piece in _wrap(line[:max_chars], grid.shape[1] - 8, scale)]
    band = np.zeros((8 + 18 * len(lines), grid.shape[1], 3), np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(band, line, (4, 15 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([band, grid])


def _pt(xy) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def trajectory_probabilities(model, detector, frames: list[np.ndarray]) -> np.ndarray:
    """The hand-trajectory model's action distribution from the detector's hands at the
    sampled frames of F~."""
    from h2r_pipeline.video_understanding.actions import hand_trajectory as ht

    positions = ht.sample_positions(len(frames))
    dets = detector.detect([frames[p] for p in positions], positions)
    boxes = [max(d.hands, key=lambda h: h.score).box if d.hands else None for d in dets]
    h, w = frames[0].shape[:2]
    return model.probabilities(ht.trajectory_features(boxes, w, h))[0]


def run_clip(path: Path, detector, namer, tsm, tsm_config, trajectory=None,
             weight: float = 0.25) -> dict:
    frames, indices, positions = clip_with_keyframes(path)
    dets = ioum.detect_interactions(detector, frames, indices, positions)
    hands = getattr(detector, "last_hands", None)
    key_frames = [frames[p] for p in positions]
    selected = select_objects(key_frames, dets)
    names = ioum.name_selected(namer, selected, 3)
    probs = tsm_probs = action_probabilities(tsm, tsm_config, frames)
    if trajectory is not None:
        from h2r_pipeline.video_understanding.actions.hand_trajectory import fuse

        probs = fuse(probs[None], trajectory_probabilities(trajectory, detector, frames)[None],
                     weight)[0]
    result = fuse_steps(probs, names, any(d.hands for d in dets))
    return {"probs": probs, "tsm_probs": tsm_probs, "dets": dets, "hands": hands,
            "frames": key_frames, "selected": selected, "names": names,
            "command": result.command, "keyframes": len(positions)}


class CachedTracker:
    """``landmarker.track`` with its hands kept per clip in ``folder`` (pickles), so reruns
    that change only what follows the hands skip the hand models.

    A cached file is found only under the fingerprint of what the hands depend on: the frames'
    bytes, the landmarker's config, the schedule and the source of the hand modules. A cache
    keyed by clip alone served hands tracked by older code after the tracking changed, so a
    figure measured on it was not the code's own.
    """

    #: the modules whose source decides the tracked hands
    SOURCES = ("hoi/hands.py", "hoi/landmarks.py", "hoi/handtrack.py")

    def __init__(self, landmarker, folder: Path | None) -> None:
        self.landmarker, self.folder, self.key = landmarker, folder, ""

    def fingerprint(self, frames, schedule=None) -> str:
        """A hex digest of the frames, the landmarker's config, the schedule and the hand
        modules' source: equal digests give equal hands."""
        import hashlib

        import h2r_pipeline.video_understanding as vu

        h = hashlib.sha256()
        for f in frames:
            h.update(np.ascontiguousarray(f).tobytes())
        h.update(repr(getattr(self.landmarker, "config", None)).encode())
        h.update(repr(schedule).encode())
        root = Path(vu.__file__).parent
        for rel in self.SOURCES:
            src = root / rel
            h.update(src.read_bytes() if src.is_file() else rel.encode())
        return h.hexdigest()[:16]

    def track(self, frames, schedule=None):
        import pickle

        from h2r_pipeline.storage.atomic import atomic_write_bytes

        path = None
        if self.folder:
            path = self.folder / f"{self.key}.{self.fingerprint(frames, schedule)}.hands.pkl"
        if path is not None and path.is_file():
            return pickle.loads(path.read_bytes())
        hands = self.landmarker.track(frames, schedule)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, pickle.dumps(hands))
        return hands


def shifted(frame: np.ndarray, dx: int) -> np.ndarray:
    """The frame moved ``dx`` pixels to the right (left for negative), the edge column
    repeated: a perturbation no viewer would notice, for the stability check (``--shift``)."""
    if dx == 0:
        return frame
    m = np.float32([[1, 0, dx], [0, 1, 0]])
    return cv2.warpAffine(frame, m, (frame.shape[1], frame.shape[0]),
                          borderMode=cv2.BORDER_REPLICATE)


def run_clip_physical(path: Path, landmarker, namer, config=None, shift: int = 0) -> dict:
    """The recorded-footage path: hands tracked over F~, what moved with them, the action
    from those facts, names from the open vocabulary on the unoccluded crops. ``shift``
    moves every frame that many pixels sideways first (:func:`shifted`)."""
    from h2r_pipeline.video_understanding.actions.physical_interaction import physical_command

    frames, _indices, _positions = clip_with_keyframes(path)
    frames = [shifted(f, shift) for f in frames]
    if isinstance(landmarker, CachedTracker):
        landmarker.key = path.stem
    r = physical_command(frames, landmarker, namer, config)
    facts = r.decision.facts
    return {"command": r.command, "decision": r.decision, "hands": r.hands, "frames": frames,
            "crops": r.crops, "names": r.names, "hand_frames": facts.hand_frames,
            "n_frames": len(frames)}


def physical_sheet(r: dict, title: str) -> np.ndarray:
    """Frames (at most 8) with the tracked hands, the object's crop box (green) and the
    placeable's (yellow), the object's track (thin: magenta where it stays put, orange where it
    goes with the hand), and the per-frame states (c carry, f free, s still, n no hand)."""
    frames = r["frames"]
    boxes = {role: (fi, box) for role, (fi, box) in r["crops"].items()}
    keep = set(np.unique(np.linspace(0, len(frames) - 1, min(6, len(frames))).round().astype(int)))
    keep |= {fi for fi, _ in boxes.values()}
    tiles = []
    for i in sorted(keep)[:8]:
        im = draw_hands(frames[i], r["hands"][i])
        facts = r["decision"].facts
        if i < len(facts.object_boxes) and facts.object_boxes[i] is not None:
            # the object's track: magenta where it stays put, orange where it goes with the hand
            held = facts.object_held[i]
            ob = facts.object_boxes[i]
            cv2.rectangle(im, _pt(ob[:2]), _pt(ob[2:]), (0, 140, 255) if held else (255, 0, 255), 1)
        for role, (fi, box) in boxes.items():
            if fi == i:
                colour = (0, 255, 0) if role == "pickable" else (0, 255, 255)
                cv2.rectangle(im, _pt(box[:2]), _pt(box[2:]), colour, 2)
        im = cv2.resize(im, TILE)
        state = r["decision"].facts.states[i] if i < len(r["decision"].facts.states) else ""
        cv2.putText(im, f"{i} {state}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    return _sheet(tiles, title)


def load_boxes(path: Path | None) -> dict[str, tuple[float, float, float, float]]:
    """Hand-drawn object boxes ``file,x1,y1,x2,y2`` (frame pixels), kept outside the repo."""
    return {f: box for f, (box, _) in load_drawn_boxes(path).items()}


def load_drawn_boxes(path: Path | None
                     ) -> dict[str, tuple[tuple[float, float, float, float], int]]:
    """The drawn boxes with the frame each was drawn on (column ``frame``, the clip's own
    frame index; 0 where the column is absent)."""
    if path is None:
        return {}
    df = pd.read_csv(path)
    missing = {"file", "x1", "y1", "x2", "y2"} - set(df.columns)
    if missing:
        raise SystemExit(f"{path}: lacks columns {sorted(missing)}")
    frames = df["frame"] if "frame" in df else pd.Series(0, index=df.index)
    return {str(r.file): ((float(r.x1), float(r.y1), float(r.x2), float(r.y2)), int(fi))
            for r, fi in zip(df.itertuples(), frames, strict=True)}


def name_on_drawn_box(video: Path, box: tuple[float, float, float, float], frame_index: int,
                      namer, pad: float) -> str:
    """The namer's phrase for the drawn box's crop of the frame it was drawn on: naming
    alone, with the object found right (the ``noun right on drawn box`` stage)."""
    from h2r_pipeline.video_understanding.hoi.detection import crop as cut

    cap = cv2.VideoCapture(str(video))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, frame_index)
        ok, frame = cap.read()
    finally:
        cap.release()
    if not ok:
        raise SystemExit(f"{video}: no frame {frame_index} for its drawn box")
    return namer.name([cut(frame, box, pad=pad)])[0][0]


def object_right(pred, truth) -> bool | None:
    """The named object's box against the drawn one: its centre inside, or IoU >= 0.3."""
    if truth is None:
        return None
    if pred is None:
        return False
    from h2r_pipeline.video_understanding.hoi.detection import box_iou

    cx, cy = (pred[0] + pred[2]) / 2, (pred[1] + pred[3]) / 2
    inside = truth[0] <= cx <= truth[2] and truth[1] <= cy <= truth[3]
    return bool(inside or box_iou(pred, truth) >= 0.3)


def noun_right(phrase: str | None, truth_object) -> bool | None:
    """The named pickable's noun (a phrase's last word) is a word of the annotated object
    (``charger`` for ``mobile charger``); None for a clip without an annotated object."""
    if not isinstance(truth_object, str) or not truth_object.strip():
        return None
    if not phrase:
        return False
    return phrase.split()[-1].lower() in truth_object.lower().split()


def stage_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per-stage figures of the positives (clips with a real command), the look-alikes and
    negatives, and all clips: hand found, object right (when boxes were drawn), action type,
    noun right (clips whose object is annotated), noun right on the drawn box (naming alone,
    when boxes were drawn), BLEU-1..4."""
    groups = {"positives": df[df["reference"] != NONE_COMMAND],
              "look-alikes/negatives": df[df["reference"] == NONE_COMMAND], "all": df}
    rows = []
    for name, g in groups.items():
        if not len(g):
            continue
        row = {"clips": name, "n": len(g), "hand found": g["with_hand"].mean()}
        if "object_ok" in g and g["object_ok"].notna().any():
            row["object right"] = g["object_ok"].dropna().astype(float).mean()
        row["action type"] = g["type_ok"].mean()
        if "noun_ok" in g and g["noun_ok"].notna().any():
            row["noun right"] = g["noun_ok"].dropna().astype(float).mean()
        if "box_noun_ok" in g and g["box_noun_ok"].notna().any():
            row["noun right on drawn box"] = g["box_noun_ok"].dropna().astype(float).mean()
        row.update({f"BLEU-{n}": g[f"bleu{n}"].mean() for n in range(1, 5)})
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--detector", default=HOIParams().backend,
                    help="HOI backend: landmarks (default), classical")
    ap.add_argument("--namer", default=NamerParams().namer, help="pretrained (default) or embedded")
    ap.add_argument("--head", type=Path, default=None,
                    help="catalogue head of the pretrained namer (default: the committed one)")
    ap.add_argument("--tsm", type=Path, default=TSM,
                    help="TSM checkpoint (default: the committed quick model)")
    ap.add_argument("--trajectory", type=Path, default=None,
                    help="fuse the TSM with this hand-trajectory model")
    ap.add_argument("--trajectory-weight", type=float, default=0.25)
    ap.add_argument("--out", type=Path, default=Path("/tmp/real_clips"),
                    help="folder for the contact sheets")
    ap.add_argument("--action", default="physical", choices=("physical", "tsm"),
                    help="physical (default for recorded footage: the action from what the "
                         "hand and the object did, names from the open vocabulary) or tsm "
                         "(the paper's chain: keyframe detections, selection, TSM)")
    ap.add_argument("--boxes", type=Path, default=None,
                    help="CSV file,x1,y1,x2,y2 of the manipulated object drawn on one frame "
                         "per clip (kept outside the repository) for the 'object right' stage")
    ap.add_argument("--hands-cache", type=Path, default=None,
                    help="keep each clip's tracked hands here and reuse them on reruns")
    ap.add_argument("--half-tiles", action="store_true",
                    help="scheduled tracking also searches squares of half the short side when "
                         "the whole frame and its tiles gave no hand (HandLandmarkerConfig.half_tiles)")
    ap.add_argument("--handtrack", default="off", choices=("off", "frames", "clips"),
                    help="scheduled tracking also takes the handtrack detector's boxes where the "
                         "palm model finds no hand: on every such search frame (frames) or only "
                         "in clips without any palm hand (clips) (HandLandmarkerConfig.handtrack)")
    ap.add_argument("--handtrack-min-score", type=float,
                    default=None, help="lowest handtrack score kept (default: the config's)")
    ap.add_argument("--tracking", default="scheduled", choices=("scheduled", "exhaustive"),
                    help="hand tracking of the physical path: scheduled (default: "
                         "TrackingSchedule, far fewer model runs) or exhaustive (palms and "
                         "tiles in every frame)")
    ap.add_argument("--shift", type=int, default=0, metavar="PIXELS",
                    help="move every frame this many pixels sideways before the chain (the "
                         "stability check: a figure that moves with a 1-pixel shift is noise)")
    ap.add_argument("--physical-config", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="PhysicalConfig fields to override (e.g. body_control=False)")
    args = ap.parse_args(argv)
    if args.action == "physical":
        return main_physical(args)
    clips = clip_list(args.folder)
    if clips.empty:
        raise SystemExit(f"{args.folder}: no videos")
    args.out.mkdir(parents=True, exist_ok=True)
    boxes = load_boxes(args.boxes)
    tsm, tsm_config, namer = load_models(args.namer, args.head, args.tsm)
    detector = make_detector(HOIParams(backend=args.detector))
    trajectory = None
    if args.trajectory:
        from h2r_pipeline.video_understanding.actions.hand_trajectory import TrajectoryClassifier

        trajectory = TrajectoryClassifier.load(args.trajectory)
    rows = []
    t0 = time.perf_counter()
    for c in clips.itertuples():
        path = args.folder / c.file
        r = run_clip(path, detector, namer, tsm, tsm_config, trajectory, args.trajectory_weight)
        # the action of the command (what the robot is told); "" when the command is none
        pred = command_action(r["command"])
        tsm_top1 = ACTION_NAMES[int(np.argmax(r["tsm_probs"]))]
        ref = c.command or NONE_COMMAND
        bleu = sentence_bleu_scores([ref], [r["command"]]) if c.truth else {}
        with_hand = sum(bool(d.hands) for d in r["dets"])
        sel = "; ".join(f"{s.role}={names[0][0] if names else '?'}"
                        for s in r["selected"]
                        for names in [r["names"].get(s.role, [])])
        title = f"{Path(c.file).stem}  truth: {ref}\npred: {r['command']}  (TSM {tsm_top1})  {sel}"
        sheet = contact_sheet(r["frames"], r["dets"], r["hands"], r["selected"], title)
        cv2.imwrite(str(args.out / f"{Path(c.file).stem}.png"), sheet)
        pickable = next((s.box for s in r["selected"] if s.role == "pickable"), None)
        pick_names = r["names"].get("pickable") or []
        rows.append({"object_ok": object_right(pickable, boxes.get(c.file)),
                     "noun_ok": noun_right(pick_names[0][0] if pick_names else None,
                                           getattr(c, "object", None))
                     if c.command else None,
                     "clip": Path(c.file).stem[:34], "truth_action": c.action or "none",
                     "pred_action": pred or "none", "tsm_top1": tsm_top1, "type_ok": action_type(c.action) == action_type(pred),
                     "hands": f"{with_hand}/{r['keyframes']}", "with_hand": with_hand > 0, "selected": sel or "-",
                     "command": r["command"], "reference": ref, **bleu})
        print(f"{rows[-1]['clip']}: {pred or 'none'} (TSM {tsm_top1}) | hands {rows[-1]['hands']} | {sel or '-'} | "
              f"{r['command']!r} vs {ref!r}", flush=True)
    df = pd.DataFrame(rows)
    if clips["truth"].all():
        print(stage_table(df).to_string(index=False, float_format="%.3f"))
    pd.set_option("display.width", 250)
    pd.set_option("display.max_colwidth", 40)
    print()
    print(df.drop(columns=["reference", "with_hand"]).to_string(index=False, float_format="%.3f"))
    if clips["truth"].all():
        print(f"\noverall ({len(df)} clips, detector {args.detector}, namer {args.namer}, "
              f"{time.perf_counter() - t0:.0f} s): action-type top-1 {df['type_ok'].mean():.3f}, "
              f"action-class top-1 {(df['truth_action'] == df['pred_action']).mean():.3f}, "
              f"clips with a hand in a keyframe {df['with_hand'].mean():.3f}, "
              + ", ".join(f"BLEU-{n} {df[f'bleu{n}'].mean():.3f}" for n in range(1, 5)))
        # a bare "none" matches a "none" reference; the clips with a real command show the rest
        real = df[df["reference"] != NONE_COMMAND]
        if len(real):
            print(f"clips with a command ({len(real)}): action-type top-1 "
                  f"{real['type_ok'].mean():.3f}, "
                  + ", ".join(f"BLEU-{n} {real[f'bleu{n}'].mean():.3f}" for n in range(1, 5)))
    print(f"contact sheets: {args.out}")
    return 0


def main_physical(args) -> int:
    """The benchmark of the recorded-footage path (``--action physical``)."""
    import torch

    from h2r_pipeline.video_understanding.hoi.hands import HandLandmarker, HandLandmarkerConfig
    from h2r_pipeline.video_understanding.objects.pretrained_namer import PretrainedNamer

    torch.set_num_threads(1)
    clips = clip_list(args.folder)
    if clips.empty:
        raise SystemExit(f"{args.folder}: no videos")
    args.out.mkdir(parents=True, exist_ok=True)
    boxes = load_boxes(args.boxes)
    drawn = load_drawn_boxes(args.boxes)
    from h2r_pipeline.video_understanding.actions.physical_interaction import PhysicalConfig

    hand_options = {"tiles": True, "half_tiles": args.half_tiles, "handtrack": args.handtrack}
    if args.handtrack_min_score is not None:
        hand_options["handtrack_min_score"] = args.handtrack_min_score
    landmarker = CachedTracker(HandLandmarker(HandLandmarkerConfig(**hand_options)),
                               args.hands_cache)
    overrides = {}
    for item in args.physical_config:
        key, _, value = item.partition("=")
        if key == "object_track" and value.lower() in ("off", "none"):
            overrides[key] = None  # the facts without the object's track (before #27 item 3)
            continue
        if key not in PhysicalConfig.__dataclass_fields__ or not value:
            raise SystemExit(f"--physical-config {item!r}: expected FIELD=VALUE with a "
                             f"PhysicalConfig field")
        kind = type(getattr(PhysicalConfig(), key))
        if kind not in (bool, int, float, str):
            raise SystemExit(f"--physical-config {item!r}: {key} is not a number or a flag")
        overrides[key] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
    if args.tracking == "exhaustive":
        overrides["tracking"] = None
    config = PhysicalConfig(**overrides)
    namer = (PretrainedNamer.load(args.head, open_weight=1.0) if args.head
             else PretrainedNamer.load_default(open_weight=1.0))
    rows = []
    t0 = time.perf_counter()
    for c in clips.itertuples():
        r = run_clip_physical(args.folder / c.file, landmarker, namer, config, args.shift)
        pred = command_action(r["command"])
        ref = c.command or NONE_COMMAND
        bleu = sentence_bleu_scores([ref], [r["command"]]) if c.truth else {}
        facts = r["decision"].facts
        crop = r["crops"].get("pickable")
        names = "; ".join(f"{k}={v[0][0]}" for k, v in r["names"].items() if v)
        title = (f"{Path(c.file).stem}  truth: {ref}\npred: {r['command']}  "
                 f"({r['decision'].reason})")
        cv2.imwrite(str(args.out / f"{Path(c.file).stem}.png"), physical_sheet(r, title))
        rows.append({"clip": Path(c.file).stem[:30], "truth_action": c.action or "none",
                     "pred_action": pred or "none",
                     "type_ok": action_type(c.action) == action_type(pred),
                     "hands": f"{r['hand_frames']}/{r['n_frames']}",
                     "with_hand": r["hand_frames"] > 0,
                     "object_ok": object_right(crop[1] if crop else None, boxes.get(c.file)),
                     "noun_ok": noun_right(next(iter(r["names"].get("pickable") or []),
                                                ("",))[0], getattr(c, "object", None))
                     if c.command else None,
                     "box_noun_ok": noun_right(name_on_drawn_box(
                         args.folder / c.file, *drawn[c.file], namer, config.name_pad),
                         getattr(c, "object", None))
                     if c.command and c.file in drawn else None,
                     "facts": (f"in{facts.share_in:.2f}/{facts.moving_in} "
                               f"out{facts.share_out:.2f}/{facts.moving_out} "
                               f"chg{facts.place_change:.0f} {facts.relation}"),
                     "names": names or "-", "command": r["command"], "reference": ref, **bleu})
        print(f"{rows[-1]['clip']}: {pred or 'none'} | hands {rows[-1]['hands']} | "
              f"{rows[-1]['facts']} | {names or '-'} | {r['command']!r} vs {ref!r} | "
              f"{''.join(x[0] for x in facts.states)}", flush=True)
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_colwidth", 40)
    print()
    print(df.drop(columns=["reference", "with_hand"]).to_string(index=False,
                                                                 float_format="%.3f"))
    if clips["truth"].all():
        print(f"\nper stage (action physical, tracking {args.tracking}, "
              f"{dict(overrides) or 'default config'}, frames shifted {args.shift} px, "
              f"{time.perf_counter() - t0:.0f} s):")
        print(stage_table(df).to_string(index=False, float_format="%.3f"))
    print(f"contact sheets: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
