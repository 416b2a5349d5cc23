"""Pictures of what the pipeline saw and did: keyframe contact sheets with the hand and object
boxes, crop grids of the selected objects, and filmstrips of robot rollouts.

Plain numpy/OpenCV (no Dagster, no matplotlib): the assets call these and attach the PNGs, so
a researcher sees the data on the asset page instead of reading box coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

#: BGR colours of the drawn boxes
HAND_COLOUR = (255, 140, 0)       # blue-ish: every detected hand
OBJECT_COLOUR = (80, 200, 80)     # green: every detected object
SELECTED_COLOUR = (0, 0, 255)     # red: the selected pickable / placeable instance
CAPTION_BG = (40, 40, 40)
CAPTION_FG = (255, 255, 255)
SUCCESS_FG = (120, 230, 120)
FAILURE_FG = (110, 110, 255)


@dataclass(frozen=True)
class Box:
    """One box to draw on a frame, in that frame's pixel coordinates."""

    x1: float
    y1: float
    x2: float
    y2: float
    colour: tuple[int, int, int]
    label: str = ""
    thickness: int = 1


def _fit(image: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    """``image`` scaled to ``width`` pixels wide (3 channels), and the scale factor."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    scale = width / image.shape[1]
    size = (width, max(1, round(image.shape[0] * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def _text(img: np.ndarray, text: str, org: tuple[int, int], colour=CAPTION_FG,
          scale: float = 0.45) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _caption_bar(width: int, lines: Sequence[str | tuple[str, tuple[int, int, int]]],
                 line_height: int = 18) -> np.ndarray:
    """A dark bar with the text of each entry (a string, or (text, BGR colour)), wrapped at
    word boundaries to the bar's width rather than cut."""
    import textwrap

    max_chars = max(8, width // 8)
    rows: list[tuple[str, tuple[int, int, int]]] = []
    for line in lines:
        text, colour = (line, CAPTION_FG) if isinstance(line, str) else line
        rows += [(t, colour) for t in textwrap.wrap(text, max_chars) or [""]]
    bar = np.full((line_height * len(rows) + 6, width, 3), CAPTION_BG, np.uint8)
    for i, (text, colour) in enumerate(rows):
        _text(bar, text, (4, line_height * (i + 1)), colour)
    return bar


def draw_boxes(frame: np.ndarray, boxes: Iterable[Box], width: int = 240) -> np.ndarray:
    """A thumbnail of ``frame`` ``width`` pixels wide with ``boxes`` drawn on it."""
    thumb, s = _fit(frame, width)
    for b in boxes:
        p1 = (round(b.x1 * s), round(b.y1 * s))
        p2 = (round(b.x2 * s), round(b.y2 * s))
        cv2.rectangle(thumb, p1, p2, b.colour, b.thickness)
        if b.label:
            _text(thumb, b.label, (p1[0] + 2, max(12, p1[1] - 3)), b.colour, 0.4)
    return thumb


def grid(tiles: Sequence[np.ndarray], columns: int, pad: int = 4) -> np.ndarray:
    """Tiles (same width, any heights) laid out row by row on a white sheet."""
    if not tiles:
        raise ValueError("grid: no tiles to lay out")
    columns = max(1, min(columns, len(tiles)))
    w = max(t.shape[1] for t in tiles)
    rows = [tiles[i:i + columns] for i in range(0, len(tiles), columns)]
    heights = [max(t.shape[0] for t in r) for r in rows]
    sheet = np.full((sum(heights) + pad * (len(rows) + 1), columns * w + pad * (columns + 1), 3),
                    255, np.uint8)
    y = pad
    for r, h in zip(rows, heights, strict=True):
        for c, t in enumerate(r):
            x = pad + c * (w + pad)
            sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
        y += h + pad
    return sheet


def with_title(image: np.ndarray, lines: Sequence[str | tuple[str, tuple[int, int, int]]]
               ) -> np.ndarray:
    """``image`` under a caption bar of ``lines``."""
    return np.vstack([_caption_bar(image.shape[1], lines), image])


def _row_box(r, colour, label: str, thickness: int) -> Box:
    return Box(float(r.x1), float(r.y1), float(r.x2), float(r.y2), colour, label, thickness)


def keyframe_contact_sheet(
    keyframes: pd.DataFrame,
    detections: pd.DataFrame,
    selected: pd.DataFrame,
    names: dict[str, str] | None = None,
    title: Sequence[str] = (),
    read=None,
    width: int = 172,
    columns: int = 2,
) -> np.ndarray:
    """One video's keyframes side by side, each with its hand boxes (blue), object boxes (green,
    ``*`` when in contact) and, thick red, the selected pickable/placeable object with its name.

    ``keyframes`` needs ``frame_index`` and ``path``; ``detections`` ``frame_index``, ``kind``,
    box columns and optionally ``contact``; ``selected`` ``frame_index``, ``role`` and the box.
    ``names`` maps a role to the phrase the namer gave it.
    """
    read = read or _read_image
    names = names or {}
    tiles = []
    for kf in keyframes.sort_values("frame_index").itertuples():
        fi = int(kf.frame_index)
        boxes = []
        for d in detections[detections["frame_index"] == fi].itertuples():
            if d.kind == "hand":
                boxes.append(_row_box(d, HAND_COLOUR, "hand", 1))
            else:
                contact = bool(getattr(d, "contact", False))
                boxes.append(_row_box(d, OBJECT_COLOUR, "*" if contact else "", 1))
        for s in selected[selected["frame_index"] == fi].itertuples():
            boxes.append(_row_box(s, SELECTED_COLOUR, names.get(s.role, s.role), 2))
        tile = draw_boxes(read(kf.path), boxes, width)
        tiles.append(with_title(tile, [f"frame {fi}"]))
    if not tiles:
        raise ValueError("keyframe_contact_sheet: the video has no keyframes")
    sheet = grid(tiles, columns)
    return with_title(sheet, list(title)) if title else sheet


def crop_grid(crops: Sequence[tuple[np.ndarray, str]], width: int = 160, columns: int = 6
              ) -> np.ndarray:
    """Crops (image, caption) as equal-width tiles, each under its caption (a line per line
    of the caption)."""
    tiles = [with_title(_fit(img, width)[0], caption.split("\n")) for img, caption in crops]
    return grid(tiles, columns)


def video_frames(path: str | Path, count: int) -> list[np.ndarray]:
    """``count`` frames evenly spread over a video file (fewer when it is shorter)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: cannot open the video")
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        frames = []
        for i in np.linspace(0, max(n - 1, 0), min(count, max(n, 1))).round().astype(int):
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, frame = cap.read()
            if ok:
                frames.append(frame)
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"{path}: no frame could be read")
    return frames


#: what a rollout's outcome line says about its command, and its colour: green only where the
#: ground truth confirms the command (``ground_truth.verified_success``)
TONES = {"verified": SUCCESS_FG, "wrong": FAILURE_FG, "unverified": (90, 200, 240)}
#: widest picture an asset page shows whole at a 1280 px window: the metadata table's panel
#: is 672 px, its timestamp column 150 px and its key column as wide as the longest key
#: (keys on picture pages are kept to 15 characters, 150 px), so about 370 px are left
CELL_WIDTH = 360


def rollout_filmstrip(video: str | Path, command: str, outcome: str, tone: str,
                      frames: int = 6, width: int = 172, columns: int = 2) -> np.ndarray:
    """A robot rollout as evenly spaced frames, ``columns`` a row (so that it fits an asset
    page's cell), under its command and its outcome line coloured by ``tone`` (``TONES``)."""
    tiles = [with_title(_fit(f, width)[0], [f"{k + 1}/{frames}"])
             for k, f in enumerate(video_frames(video, frames))]
    strip = grid(tiles, columns)
    return with_title(strip, [command, (outcome, TONES[tone])])


def outcome_bars(labels: Sequence[str], successes: Sequence[int], totals: Sequence[int],
                 width: int = 360, bar_height: int = 22,
                 colours: Sequence[tuple[int, int, int]] | None = None) -> np.ndarray:
    """Horizontal bars, one per label, each annotated ``k/n``; ``colours`` (BGR) per bar,
    green by default."""
    if not labels:
        raise ValueError("outcome_bars: nothing to draw")
    colours = list(colours or [(90, 170, 60)] * len(labels))
    label_w = min(230, 8 * max(len(lab) for lab in labels) + 8)
    img = np.full((bar_height * len(labels) + 8, width, 3), 255, np.uint8)
    room = width - label_w - 70
    for i, (lab, k, n) in enumerate(zip(labels, successes, totals, strict=True)):
        y = 4 + i * bar_height
        _text(img, lab, (4, y + bar_height - 7), (0, 0, 0))
        cv2.rectangle(img, (label_w, y + 3), (label_w + room, y + bar_height - 3),
                      (225, 225, 225), -1)
        if n:
            cv2.rectangle(img, (label_w, y + 3), (label_w + round(room * k / n),
                                                  y + bar_height - 3), colours[i], -1)
        _text(img, f"{k}/{n}", (label_w + room + 6, y + bar_height - 7), (0, 0, 0))
    return img


def _read_image(path: str | Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: cannot read the image")
    return img


def write_png(image: np.ndarray, path: str | Path, max_side: int = 1600) -> Path:
    """Write ``image`` as a PNG (atomically), shrunk so that no side exceeds ``max_side``."""
    from h2r_pipeline.storage.atomic import atomic_write_bytes

    path = Path(path)
    side = max(image.shape[:2])
    if side > max_side:
        s = max_side / side
        image = cv2.resize(image, (max(1, math.floor(image.shape[1] * s)),
                                   max(1, math.floor(image.shape[0] * s))),
                           interpolation=cv2.INTER_AREA)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())


def rollout_outcome(execution: dict) -> tuple[str, str]:
    """(outcome line, tone) of a ``command_execution`` row: its ``verdict`` (the command
    against the ground truth, then the run), green only for a verified success."""
    from h2r_pipeline import ground_truth

    verdict = ground_truth.command_verdict(execution["command"], execution.get("ground_truth"))
    ran = execution.get("used") is not None and not pd.isna(execution.get("used"))
    ok = bool(execution.get("success"))
    line = execution.get("verdict") or ground_truth.verdict_label(verdict, ran, ok)
    if ran and execution.get("reason"):
        line += f" ({execution.get('used')}, {execution['reason']})"
    if verdict["command_matched"] is None:
        tone = "unverified"
    else:
        tone = "verified" if ground_truth.verified_success(verdict, ran, ok) else "wrong"
    return line, tone


def fit_width_png(data: bytes, width: int) -> bytes:
    """PNG bytes no wider than ``width`` pixels: ``data`` itself when it fits, else shrunk
    (aspect kept)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("fit_width_png: not a PNG")
    if img.shape[1] <= width:
        return data
    small = cv2.resize(img, (width, max(1, round(img.shape[0] * width / img.shape[1]))),
                       interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", small)
    if not ok:
        raise ValueError("fit_width_png: PNG encoding failed")
    return buf.tobytes()


@dataclass(frozen=True)
class VideoPictures:
    """The pictures of one video: what the chain saw, and what the robot did."""

    video_id: str
    contact_sheet: Path | None
    crops: Path | None
    rollout: Path | None


def video_pictures(video_id: str, keyframes: pd.DataFrame, detections: pd.DataFrame,
                   selected: pd.DataFrame, names: dict[str, str], command: str,
                   execution: dict | None, out_dir: Path) -> VideoPictures:
    """Draw one video's contact sheet, crop grid and rollout filmstrip into ``out_dir``.

    ``execution`` is the video's ``command_execution`` row (``success``, ``reason``,
    ``rollout_video``), or None when the command was not run. A picture whose inputs are
    missing (no keyframes, no selected object, no recorded rollout) is None.
    """
    out_dir = Path(out_dir)
    sheet = crops = rollout = None
    if len(keyframes):
        sheet = write_png(keyframe_contact_sheet(
            keyframes, detections, selected, names, title=[f"{video_id}: {command}"]),
            out_dir / f"{video_id}_keyframes.png")
    if len(selected):
        tiles = [(_read_image(r.crop_path), f"{r.role}\n{names.get(r.role, '?')}")
                 for r in selected.itertuples()]
        crops = write_png(crop_grid(tiles, width=112, columns=3),
                          out_dir / f"{video_id}_crops.png")
    video = (execution or {}).get("rollout_video")
    if isinstance(video, str) and video and Path(video).is_file():
        rollout = write_png(rollout_filmstrip(video, command, *rollout_outcome(execution)),
                            out_dir / f"{video_id}_rollout.png")
    return VideoPictures(video_id, sheet, crops, rollout)
