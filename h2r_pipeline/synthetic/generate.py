"""Batches of labelled synthetic demonstrations: videos, annotations and per-frame truth.

The paper's data (Something-Something V2 and the authors' own clips) cannot be shipped, so this
renders stand-ins in PyBullet: a hand proxy performs one of the ten action classes on a
table with 3-7 catalogue objects, and the ground truth (command of Eq. (3), hand and object
boxes, contact) comes from the simulator. A video is a function of (seed, index, object set,
size, fps, renderer): the same config gives the same frames.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pybullet as p

from h2r_pipeline import shapes
from h2r_pipeline.storage.atomic import atomic_path, atomic_write_with
from h2r_pipeline.synthetic import motion
from h2r_pipeline.synthetic.hand import SKIN_TONES, SLEEVES, HandProxy
from h2r_pipeline.synthetic.render import boxes_from_mask, choose_renderer, load_egl, render
from h2r_pipeline.synthetic.scene import (
    TABLE_TONES,
    Camera,
    Layout,
    Light,
    build_table,
    footprint_radius,
    jitter_colour,
    object_colour,
    sample_camera,
    sample_light,
)
from h2r_pipeline.vocabulary import ACTION_NAMES, ACTIONS, Category, categories, render_command

ANNOTATION_COLUMNS = ("video_id", "file", "action", "object", "target", "command", "split", "seed")
TRUTH_COLUMNS = ("video_id", "frame_index", "kind", "label", "x1", "y1", "x2", "y2", "visible",
                 "contact", "role")
#: Video id prefix per object set (the id does not depend on the batch folder's name).
ID_PREFIX = {"standard": "demo", "novel": "novel"}
#: Targets each action with a target may take (by category name); put_onto falls back to
#: tray-shaped placeables where the set has no plate or tray (the novel set's basket).
TARGETS = {"put_into": ("bowl", "pot", "basket"), "put_onto": ("plate", "tray")}


@dataclass(frozen=True)
class SynthConfig:
    """What to render.

    n_videos: number of videos; seed: batch seed (with the index, it seeds each video);
    object_set: "standard" (train/test split) or "novel" (zero-shot categories, split "novel");
    size: (width, height) in pixels; fps: frame rate; duration_s: video length, randomised in
    [2.5, 4] s when None; actions: classes to render, balanced (all ten when None);
    test_fraction: share of each action's standard videos in the test split;
    renderer: "auto" (TinyRenderer for small images, EGL for large), "egl" or "tiny".
    """

    n_videos: int
    seed: int
    object_set: str = "standard"
    size: tuple[int, int] = (640, 480)
    fps: int = 30
    duration_s: float | None = None
    actions: tuple[str, ...] | None = None
    test_fraction: float = 0.2
    renderer: str = "auto"

    def validate(self) -> None:
        if self.n_videos < 1:
            raise ValueError(f"SynthConfig.n_videos={self.n_videos}: need at least 1")
        if self.object_set not in ID_PREFIX:
            raise ValueError(f"SynthConfig.object_set={self.object_set!r}: expected "
                             f"'standard' or 'novel'")
        w, h = self.size
        if w < 32 or h < 32:
            raise ValueError(f"SynthConfig.size={self.size}: at least 32x32 pixels")
        if self.fps < 1:
            raise ValueError(f"SynthConfig.fps={self.fps}: must be positive")
        if self.duration_s is not None and not 0.5 <= self.duration_s <= 30:
            raise ValueError(f"SynthConfig.duration_s={self.duration_s}: expected 0.5-30 s")
        bad = [a for a in (self.actions or ()) if a not in ACTIONS]
        if bad or (self.actions is not None and not self.actions):
            raise ValueError(f"SynthConfig.actions: unknown or empty {bad or self.actions}; "
                             f"expected names from {', '.join(ACTION_NAMES)}")
        if not 0.0 <= self.test_fraction <= 1.0:
            raise ValueError(f"SynthConfig.test_fraction={self.test_fraction}: expected [0, 1]")
        choose_renderer(self.renderer, self.size)


@dataclass(frozen=True)
class VideoSpec:
    video_id: str
    index: int
    action: str
    seed: int


def _video_rng(config: SynthConfig, index: int) -> np.random.Generator:
    set_code = list(ID_PREFIX).index(config.object_set)
    return np.random.default_rng([config.seed, index, set_code])


def scoped_id_prefix(batch: str) -> str:
    """The batch name as a video-id prefix (characters a video id may not hold become '-')."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", batch).lstrip(".")


def plan_batch(config: SynthConfig, batch: str = "") -> tuple[list[VideoSpec], list[str]]:
    """Video ids and actions (balanced, shuffled with the seed) and each video's split.

    Ids are scoped to the batch (``<batch>-demo_<seed>_<index>``): two batches never share an
    id, so an evaluated video is never mistaken for (or joined to) a training one.
    """
    config.validate()
    acts = config.actions or ACTION_NAMES
    rng = np.random.default_rng([config.seed, 7919])
    order = [acts[i % len(acts)] for i in range(config.n_videos)]
    order = [order[i] for i in rng.permutation(config.n_videos)]
    prefix = ID_PREFIX[config.object_set]
    if batch:
        prefix = f"{scoped_id_prefix(batch)}-{prefix}"
    specs = [VideoSpec(f"{prefix}_{config.seed:04d}_{i:04d}", i, a, config.seed)
             for i, a in enumerate(order)]
    if config.object_set == "novel":
        return specs, ["novel"] * len(specs)
    # stratified by action: floor of each action's share, the remainder to the largest
    # fractional parts (ties broken by the seeded permutation)
    splits = ["train"] * len(specs)
    by_action = {a: [i for i, s in enumerate(specs) if s.action == a] for a in acts}
    shares = {a: config.test_fraction * len(idx) for a, idx in by_action.items()}
    quota = {a: int(math.floor(x + 1e-9)) for a, x in shares.items()}
    extra = int(round(config.test_fraction * len(specs))) - sum(quota.values())
    tie = {a: k for k, a in enumerate(rng.permutation(list(by_action)))}
    for a in sorted(by_action, key=lambda a: (-(shares[a] - quota[a]), tie[a]))[:max(extra, 0)]:
        quota[a] += 1
    for a, idx in by_action.items():
        for i in rng.permutation(idx)[:quota[a]] if idx else []:
            splits[int(i)] = "test"
    return specs, splits


def _target_categories(action: str, object_set: str) -> list[Category]:
    placeables = categories(object_set, "placeable")
    names = TARGETS.get(action)
    if names is None:
        return placeables
    chosen = [c for c in placeables if c.name in names]
    if not chosen and action == "put_onto":
        chosen = [c for c in placeables if c.shape in ("plate", "tray")]
    if not chosen:
        raise ValueError(f"object set {object_set!r} has no target for action {action!r}")
    return chosen


class _Renderer:
    """One PyBullet client for a whole batch: table, floor and hand are built once."""

    def __init__(self, config: SynthConfig):
        self.client = p.connect(p.DIRECT)
        kind = choose_renderer(config.renderer, config.size)
        self.egl = False
        if kind == "egl":
            self.egl = load_egl(self.client) is not None
        self.kind = "egl" if self.egl else "tiny"
        self.table, self.floor = build_table(self.client)
        self.hand = HandProxy(self.client)

    def close(self) -> None:
        p.disconnect(self.client)

    def probe(self, pose: motion.HandPose, body: int, limit: float = 0.2) -> float | None:
        self.hand.set_pose(pose.pos, pose.orientation(), pose.closure, pose.roll)
        pts = p.getClosestPoints(self.hand.body, body, limit, physicsClientId=self.client)
        return min(pt[8] for pt in pts) if pts else None

    def touching(self, body: int) -> bool:
        return bool(p.getClosestPoints(self.hand.body, body, motion.CONTACT_M,
                                       physicsClientId=self.client))


def _choose_objects(rng: np.random.Generator, action: str, object_set: str
                    ) -> tuple[tuple[Category, str], tuple[Category, str] | None,
                               list[tuple[Category, str]]]:
    """The manipulated object, the target (if the action has one) and distractors."""
    pick = list(categories(object_set, "pickable"))
    obj_cat = pick[rng.integers(len(pick))]
    obj = (obj_cat, obj_cat.colours[rng.integers(len(obj_cat.colours))])
    target = None
    if ACTIONS[action].needs_target:
        cands = _target_categories(action, object_set)
        t_cat = cands[rng.integers(len(cands))]
        target = (t_cat, t_cat.colours[rng.integers(len(t_cat.colours))])
    n_total = int(rng.integers(3, 8))
    used = {(obj[0].name, obj[1])} | ({(target[0].name, target[1])} if target else set())
    pool = list(categories(object_set))
    distractors = []
    n_place = int(target is not None)
    while len(distractors) < n_total - 1 - int(target is not None):
        c = pool[rng.integers(len(pool))]
        col = c.colours[rng.integers(len(c.colours))]
        if (c.name, col) in used or (c.role == "placeable" and n_place >= 2):
            continue
        used.add((c.name, col))
        n_place += c.role == "placeable"
        distractors.append((c, col))
    return obj, target, distractors


def _yaw_quat(rng: np.random.Generator) -> tuple[float, ...]:
    return tuple(p.getQuaternionFromEuler((0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))))


def _layout(rng, action, obj, target, distractors):
    """Object positions (centres), destination and push geometry, or None when crowded."""
    lay = Layout(rng)
    o_cat = obj[0]
    r_o = footprint_radius(o_cat)
    out = {}
    if target is not None:
        t_cat = target[0]
        r_t = footprint_radius(t_cat)
        t_xy = lay.sample(r_t)
        if t_xy is None:
            return None
        out["target"] = np.r_[t_xy, shapes.object_half_height(t_cat)]
        t_floor = shapes.support_height(t_cat) + shapes.object_half_height(o_cat)
        if action == "take_out":
            out["obj"] = np.r_[t_xy, t_floor]
        elif action in ("put_into", "put_onto"):
            o_xy = lay.sample(r_o)
            if o_xy is None or np.linalg.norm(o_xy - t_xy) < r_t + r_o + 0.06:
                return None
            out["obj"] = np.r_[o_xy, shapes.object_half_height(o_cat)]
            inner = max(min(t_cat.size[:2]) / 2 - r_o - 0.01, 0.0)
            out["dest"] = np.r_[t_xy + rng.uniform(-inner, inner, 2) * 0.5, t_floor]
        else:  # move
            o_xy = lay.sample(r_o)
            if o_xy is None:
                return None
            out["obj"] = np.r_[o_xy, shapes.object_half_height(o_cat)]
        if action in ("move", "take_out"):
            for _ in range(40):  # a free spot beside the target
                base = math.atan2(*(out["obj"][:2] - t_xy)[::-1]) if action == "move" \
                    else rng.uniform(-math.pi, math.pi)
                ang = base + rng.uniform(-1.2, 1.2)
                d = r_t + r_o + rng.uniform(0.015, 0.04)
                xy = t_xy + d * np.array([math.cos(ang), math.sin(ang)])
                if lay.free(xy, r_o, 0.005) and (
                        action == "take_out" or np.linalg.norm(xy - out["obj"][:2]) > 0.06):
                    lay.reserve(xy, r_o)
                    out["dest"] = np.r_[xy, shapes.object_half_height(o_cat)]
                    break
            else:
                return None
    else:
        o_xy = lay.sample(r_o)
        if o_xy is None:
            return None
        out["obj"] = np.r_[o_xy, shapes.object_half_height(o_cat)]
    out["distractors"] = []
    for c, _ in distractors:
        xy = lay.sample(footprint_radius(c))
        if xy is None:
            return None
        out["distractors"].append(np.r_[xy, shapes.object_half_height(c)])
    out["layout"] = lay
    return out


def _border_point(rng: np.random.Generator, camera: Camera, side: str, z: float) -> np.ndarray:
    """A point at height ``z`` seen just outside the image border ``side``."""
    w, h = camera.width, camera.height
    if side == "bottom":
        u, v = rng.uniform(0.15, 0.85) * w, 1.45 * h
    elif side == "left":
        u, v = -0.45 * w, rng.uniform(0.55, 1.0) * h
    else:
        u, v = 1.45 * w, rng.uniform(0.55, 1.0) * h
    pt = camera.ray_to_plane(u, v, z)
    # a ray nearly parallel to the plane lands far away: pull it back towards the table
    horiz = pt[:2]
    n = np.linalg.norm(horiz)
    if n > 0.9:
        pt[:2] = horiz / n * 0.9
    return pt


@dataclass
class _Scene:
    task: motion.Task
    objects: list[motion.SceneObject]
    camera: Camera
    light: Light


def _draw_layout(rng: np.random.Generator, spec: VideoSpec, config: SynthConfig):
    """Objects for the action and a layout of them on the table: (manipulated, target,
    distractors, layout); crowded draws shed distractors, and a draw that never fits raises."""
    for attempt in range(60):
        obj, target, distractors = _choose_objects(rng, spec.action, config.object_set)
        if attempt >= 30:  # a crowded draw (large objects): shed distractors one by one
            distractors = distractors[:max(0, len(distractors) - (attempt - 29))]
        lay = _layout(rng, spec.action, obj, target, distractors)
        if lay is not None:
            return obj, target, distractors, lay
    raise RuntimeError(f"video {spec.video_id}: could not lay out the scene even without "
                       "distractors")


def _clear_push_path(client: int, objects: list[motion.SceneObject],
                     man: motion.SceneObject, push_dir: np.ndarray, push_len: float) -> None:
    """Remove the distractors the pushed object would sweep into."""
    a, b = man.pos[:2], man.pos[:2] + push_dir[:2] * push_len
    for o in [o for o in objects if o.role == "distractor"]:
        q = o.pos[:2]
        t = float(np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
        reach = footprint_radius(man.category) + footprint_radius(o.category) + 0.06
        if np.linalg.norm(q - (a + t * (b - a))) < reach:
            p.removeBody(o.body, physicsClientId=client)
            objects.remove(o)


def _build_scene(r: _Renderer, rng: np.random.Generator, spec: VideoSpec,
                 config: SynthConfig) -> _Scene:
    action = spec.action
    obj, target, distractors, lay = _draw_layout(rng, spec, config)
    push_dir, push_len = None, 0.0
    c = r.client
    objects: list[motion.SceneObject] = []

    def add(cat: Category, colour: str, role: str, pos) -> motion.SceneObject:
        orn = (0.0, 0.0, 0.0, 1.0) if role == "target" else _yaw_quat(rng)
        body = shapes.create_object_body(c, cat, object_colour(rng, colour), pos, orn, fixed=True)
        so = motion.SceneObject(body, cat, colour, role, np.asarray(pos, float), orn)
        objects.append(so)
        return so

    tgt = add(*target, "target", lay["target"]) if target else None
    man = add(*obj, "manipulated", lay["obj"])
    for (cat, col), pos in zip(distractors, lay["distractors"], strict=True):
        add(cat, col, "distractor", pos)

    lift = float(rng.uniform(0.12, 0.17)) if action == "pick" else float(rng.uniform(0.08, 0.14))
    tops = [o.top for o in objects if o is not man]
    clearance = max(tops + [0.0]) + 0.02
    keys = [man.pos, man.pos + np.array([0, 0, lift])]
    if "dest" in lay:
        keys.append(lay["dest"])
    if tgt is not None:
        keys.append(tgt.pos)
    centre = np.mean(keys, axis=0)
    centre[2] = 0.02
    boost = 0.0
    for attempt in range(30):
        camera = sample_camera(rng, centre + np.r_[rng.normal(0, 0.015, 2), 0.0], config.size,
                               boost)
        if action in ("push_left", "push_right"):
            push_dir = -camera.image_right() if action == "push_left" else camera.image_right()
            push_len = float(rng.uniform(0.10, 0.16))
            keys_all = keys + [man.pos + push_dir * push_len]
        else:
            keys_all = keys
        if camera.in_view(np.asarray(keys_all), 0.12):
            break
        boost += 0.01 if attempt % 3 == 2 else 0.0

    if push_dir is not None:
        _clear_push_path(c, objects, man, push_dir, push_len)
    hand_z = float(rng.uniform(0.10, 0.2))
    sides = ["bottom", "left", "right"]
    if action in ("push_left", "push_right"):
        s_side = e_side = "bottom"
    else:
        s_side = sides[int(rng.choice(3, p=[0.34, 0.33, 0.33]))]
        e_side = s_side if rng.random() < 0.7 else sides[int(rng.integers(3))]
    start = _border_point(rng, camera, s_side, hand_z)
    end = _border_point(rng, camera, e_side, hand_z + float(rng.uniform(0.0, 0.05)))
    task = motion.Task(action, man, tgt, lay.get("dest"), start, end, clearance, push_dir,
                       push_len, lift)
    return _Scene(task, objects, camera, sample_light(rng))


def render_video(r: _Renderer, spec: VideoSpec, config: SynthConfig, out_dir: Path,
                 duration_s: float) -> tuple[dict, list[dict]]:
    """Render one demonstration to ``out_dir/<video_id>.mp4``: its annotation and truth rows."""
    rng = _video_rng(config, spec.index)
    scene = _build_scene(r, rng, spec, config)
    task = scene.task
    c = r.client
    p.changeVisualShape(r.table, -1, rgbaColor=[*jitter_colour(
        rng, TABLE_TONES[rng.integers(len(TABLE_TONES))], 0.06), 1.0], physicsClientId=c)
    p.changeVisualShape(r.floor, -1, rgbaColor=[*jitter_colour(
        rng, TABLE_TONES[rng.integers(len(TABLE_TONES))], 0.1), 1.0], physicsClientId=c)
    r.hand.set_colours(jitter_colour(rng, SKIN_TONES[rng.integers(len(SKIN_TONES))], 0.03),
                       jitter_colour(rng, SLEEVES[rng.integers(len(SLEEVES))], 0.05))

    script = motion.plan(task, rng, r.probe)
    n_frames = max(int(round(duration_s * config.fps)), 2)
    total = n_frames / config.fps
    idle0, idle1 = rng.uniform(0.0, 0.12) * total, rng.uniform(0.0, 0.08) * total
    script = script.stretched((total - idle0 - idle1) / script.duration, idle0)
    times = np.arange(n_frames) / config.fps
    man = task.obj
    track = motion.object_track(script, times, tuple(man.pos), man.orn)

    path = out_dir / f"{spec.video_id}.mp4"
    w, h = config.size
    rows: list[dict] = []
    bodies = [r.hand.body] + [o.body for o in scene.objects]
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(config.fps),
                                 (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot open an mp4v writer")
        try:
            _render_frames(r, scene, script, track, times, writer, rows, spec.video_id, bodies)
        finally:
            writer.release()
            for o in scene.objects:
                p.removeBody(o.body, physicsClientId=c)
    tgt = task.target.phrase if task.target is not None else None
    ann = {"video_id": spec.video_id, "file": path.name, "action": spec.action,
           "object": man.phrase, "target": tgt or "",
           "command": render_command(spec.action, man.phrase, tgt), "seed": spec.seed}
    return ann, rows


def _render_frames(r: _Renderer, scene: _Scene, script, track, times: np.ndarray,
                   writer: cv2.VideoWriter, rows: list[dict], video_id: str,
                   bodies: list[int]) -> None:
    """Pose the hand and the manipulated object at each time, write the frame and append
    one truth row per body (its box, visibility and contact) to ``rows``."""
    c, man = r.client, scene.task.obj
    for k, t in enumerate(times):
        hp = script.sample(float(t))
        r.hand.set_pose(hp.pos, hp.orientation(), hp.closure, hp.roll)
        p.resetBasePositionAndOrientation(man.body, track[k][0], track[k][1],
                                          physicsClientId=c)
        rgb, seg = render(c, scene.camera, scene.light, r.egl)
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        boxes = boxes_from_mask(seg, bodies)
        contacts = {o.body: r.touching(o.body) for o in scene.objects}
        for body, kind, label, role in (
                [(r.hand.body, "hand", "hand", "hand")]
                + [(o.body, "object", o.phrase, o.role) for o in scene.objects]):
            box = boxes[body]
            contact = contacts[man.body] if kind == "hand" else contacts[body]
            x1, y1, x2, y2 = box if box is not None else (np.nan,) * 4
            rows.append({"video_id": video_id, "frame_index": k, "kind": kind,
                         "label": label, "x1": x1, "y1": y1, "x2": x2, "y2": y2,
                         "visible": box is not None, "contact": bool(contact),
                         "role": role})


def generate_batch(out_dir: Path, config: SynthConfig,
                   progress: Callable[[int, int], None] | None = None) -> pd.DataFrame:
    """Render a batch into ``out_dir`` and return its annotations.

    Writes ``<video_id>.mp4`` (OpenCV mp4v), ``frame_truth.parquet`` (one row per video,
    frame and hand/object: pixel box with x2/y2 exclusive and NaN when not visible, contact,
    role), ``batch.json`` (config and renderer used) and, last, ``annotations.csv``
    (columns ``ANNOTATION_COLUMNS``), each atomically.
    """
    config.validate()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    specs, splits = plan_batch(config, batch=out_dir.name)
    r = _Renderer(config)
    anns, truth = [], []
    try:
        for i, (spec, split) in enumerate(zip(specs, splits, strict=True)):
            dur_rng = np.random.default_rng([config.seed, spec.index, 104729])
            duration = config.duration_s or float(dur_rng.uniform(2.5, 4.0))
            ann, rows = render_video(r, spec, config, out_dir, duration)
            ann["split"] = split
            anns.append(ann)
            truth.extend(rows)
            if progress is not None:
                progress(i + 1, len(specs))
        renderer = r.kind
    finally:
        r.close()
    frame = pd.DataFrame(anns, columns=list(ANNOTATION_COLUMNS))
    tf = pd.DataFrame(truth, columns=list(TRUTH_COLUMNS))
    tf = tf.astype({"frame_index": "int32", "x1": "float32", "y1": "float32", "x2": "float32",
                    "y2": "float32", "visible": bool, "contact": bool})
    atomic_write_with(out_dir / "frame_truth.parquet", lambda t: tf.to_parquet(t, index=False))
    meta = {"config": asdict(config), "renderer": renderer, "n_videos": len(frame)}
    atomic_write_with(out_dir / "batch.json",
                  lambda t: t.write_text(json.dumps(meta, indent=2, sort_keys=True)))
    atomic_write_with(out_dir / "annotations.csv", lambda t: frame.to_csv(t, index=False))
    return frame
