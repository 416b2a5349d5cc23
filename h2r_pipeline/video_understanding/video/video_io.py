"""Decode, validate and encode demonstration videos (the input V of Sec. 3.1).

``probe_video`` decides cheaply whether a file is a usable video; ``iter_frames`` streams its
frames; ``write_video`` encodes frames atomically. Everything goes through OpenCV's FFmpeg
backend, which reads .mp4, .avi, .mov, .mkv and .webm.

How ``probe_video`` stays cheap (it never decodes the whole video of a healthy file):

1. ``stat`` the file (missing, zero bytes).
2. Read the container's own structure from a few bytes: the top-level boxes of an ISO-BMFF
   (.mp4/.mov) file, the RIFF size of an .avi, the Segment size of a Matroska/WebM file. A
   declared size that runs past the end of the file, or an .mp4 whose ``moov`` index is missing,
   means the file was cut short (OpenCV cannot even open such an .mp4).
3. Open it with OpenCV and read the header's codec, fps, frame count and size.
4. Decode the first frame, then seek to a frame near the end that the header promises (within
   ``truncation_tolerance``) and decode it. Only when that seek fails are frames counted by
   grabbing them one by one, so that a container whose seeking is unreliable is not rejected
   by mistake and a truly truncated one is reported with the number of frames that decode.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.storage.atomic import (
    atomic_path,
    sha256_file,  # noqa: F401  (re-exported)
)

#: Extensions the pipeline accepts as videos (all read by OpenCV's FFmpeg backend).
VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".webm")


class VideoError(Exception):
    """A video that cannot be used; ``reason`` is a short snake_case code (see ``VIDEO_REASONS``)."""

    def __init__(self, path: str | os.PathLike[str], reason: str, detail: str) -> None:
        self.path = str(path)
        self.reason = reason
        self.detail = detail
        super().__init__(f"{self.path}: {reason}: {detail}")


#: The codes ``probe_video`` raises, each with its one-line meaning.
VIDEO_REASONS: dict[str, str] = {
    "missing_file": "the file does not exist",
    "empty_file": "the file has zero bytes",
    "not_a_video": "not a video container that OpenCV can open (e.g. random bytes or text)",
    "unreadable_codec": "a video container, but OpenCV/FFmpeg has no decoder for its video stream",
    "truncated": "cut short: the header promises more frames than the file holds, "
    "or its first frame does not decode",
    "too_few_frames": "fewer frames than the minimum (a one-frame video is a still image)",
    "bad_resolution": "width or height outside the accepted range, or an extreme aspect ratio",
    "bad_fps": "frame rate missing, zero, negative or implausibly high",
}


#: a stream time stamp this close to the constant-rate grid ``index / fps`` is taken as on it
GRID_SNAP_S = 0.0015


@dataclass(frozen=True)
class VideoLimits:
    """What ``probe_video`` accepts. Sizes are in pixels, orientation-free (portrait is fine)."""

    #: fewest frames a usable demonstration has; 2 rejects one-frame "videos"
    min_frames: int = 2
    #: shortest accepted side
    min_side: int = 32
    #: longest accepted long side and short side (8K UHD, 7680 x 4320)
    max_long_side: int = 7680
    max_short_side: int = 4320
    #: largest accepted ratio of long side to short side
    max_aspect: float = 10.0
    #: highest accepted frame rate (high-speed phone video reaches 240 fps)
    max_fps: float = 240.0
    #: fraction of the header's frame count that may be missing at the end before the file
    #: counts as truncated (headers estimated from the duration are off by a frame or two)
    truncation_tolerance: float = 0.05


@dataclass(frozen=True)
class VideoInfo:
    """What the header says about a video that passed ``probe_video``.

    ``codec`` is the FourCC OpenCV reports (``FMP4`` for files written as mp4v);
    ``duration_s`` is ``frame_count / fps``.
    """

    path: str
    codec: str
    fps: float
    frame_count: int
    width: int
    height: int
    duration_s: float


# --------------------------------------------------------------------------------------------
# container structure (step 2)


def _read_ebml_vint(buf: bytes, pos: int, keep_marker: bool) -> tuple[int, int] | None:
    """An EBML variable-length integer at ``pos``: (value, length), or None if malformed.

    For sizes (``keep_marker=False``) an all-ones value means "unknown size" and is returned
    as -1.
    """
    if pos >= len(buf):
        return None
    first = buf[pos]
    length = 1
    while length <= 8 and not first & (0x80 >> (length - 1)):
        length += 1
    if length > 8 or pos + length > len(buf):
        return None
    value = first if keep_marker else first & (0xFF >> length)
    for b in buf[pos + 1 : pos + length]:
        value = (value << 8) | b
    if not keep_marker and value == (1 << (7 * length)) - 1:
        return -1, length
    return value, length


def container_kind(path: str | os.PathLike[str]) -> str | None:
    """The container family from the file's signature: ``iso_bmff``, ``riff_avi``, ``ebml`` or None."""
    with open(path, "rb") as fh:
        head = fh.read(12)
    if len(head) >= 8 and head[4:8] in (b"ftyp", b"moov", b"mdat", b"free", b"wide", b"skip"):
        return "iso_bmff"
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "riff_avi"
    if head[:4] == b"\x1a\x45\xdf\xa3":
        return "ebml"
    return None


#: file signatures of still-image formats; such a file renamed to .mp4 is no video
IMAGE_SIGNATURES: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"GIF87a", "GIF"),
    (b"GIF89a", "GIF"), (b"BM", "BMP"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"),
)


def image_kind(path: str | os.PathLike[str]) -> str | None:
    """The still-image format the file's signature names (``PNG``, ``JPEG``, ...), or None."""
    with open(path, "rb") as fh:
        head = fh.read(12)
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "WebP"
    return next((name for sig, name in IMAGE_SIGNATURES if head.startswith(sig)), None)


def mp4_zero_timescale(path: str | os.PathLike[str]) -> str | None:
    """Where an ISO-BMFF file's track header (``mdhd``) declares a time scale of 0, or None.

    A time scale is the number of ticks per second every frame time is counted in; 0 times no
    frame (FFmpeg substitutes 1, giving a frame rate near zero and frames that do not decode).
    """
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        def boxes(start: int, end: int):
            offset = start
            while offset + 8 <= end:
                fh.seek(offset)
                header = fh.read(16)
                box_size, box_type = struct.unpack(">I4s", header[:8])
                body = offset + 8
                if box_size == 1 and len(header) >= 16:
                    box_size, body = struct.unpack(">Q", header[8:16])[0], offset + 16
                elif box_size == 0:
                    box_size = end - offset
                if box_size < 8 or offset + box_size > end:
                    return
                yield box_type, body, offset + box_size
                offset += box_size

        for kind, body, end in boxes(0, size):
            if kind != b"moov":
                continue
            for n, (_trak, tbody, tend) in enumerate(
                    (b for b in boxes(body, end) if b[0] == b"trak"), start=1):
                for mkind, mbody, mend in boxes(tbody, tend):
                    if mkind != b"mdia":
                        continue
                    for hkind, hbody, _ in boxes(mbody, mend):
                        if hkind != b"mdhd":
                            continue
                        fh.seek(hbody)
                        version = fh.read(1)
                        fh.seek(hbody + 4 + (8 if version == b"\x00" else 16))
                        scale = fh.read(4)
                        if len(scale) == 4 and struct.unpack(">I", scale)[0] == 0:
                            return f"track {n}'s media header (mdhd) declares a time scale of 0"
    return None


def container_truncation(path: str | os.PathLike[str], kind: str | None) -> str | None:
    """Why the container's own structure says the file was cut short, or None if it looks whole."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        if kind == "iso_bmff":
            # walk the top-level boxes: each is (32-bit size, type[, 64-bit size])
            offset, seen = 0, set()
            while offset < size:
                fh.seek(offset)
                header = fh.read(16)
                if len(header) < 8:
                    return f"box header at byte {offset} is cut off"
                box_size, box_type = struct.unpack(">I4s", header[:8])
                if box_size == 1:
                    if len(header) < 16:
                        return f"box header at byte {offset} is cut off"
                    box_size = struct.unpack(">Q", header[8:16])[0]
                elif box_size == 0:
                    box_size = size - offset
                if box_size < 8:
                    return None  # not a box structure we understand; let OpenCV decide
                seen.add(box_type)
                if offset + box_size > size:
                    name = box_type.decode("latin1")
                    return (f"box '{name}' at byte {offset} declares {box_size} bytes, "
                            f"but only {size - offset} remain")
                offset += box_size
            if b"mdat" in seen and b"moov" not in seen:
                return "media data present but the 'moov' index is missing"
            return None
        if kind == "riff_avi":
            fh.seek(4)
            declared = struct.unpack("<I", fh.read(4))[0] + 8
            if declared > size:
                return f"RIFF header declares {declared} bytes, the file has {size}"
            return None
        if kind == "ebml":
            buf = fh.read(4096)
            # skip the EBML header element, then read the Segment element's size
            pos = 4
            hdr = _read_ebml_vint(buf, pos, keep_marker=False)
            if hdr is None or hdr[0] < 0:
                return None
            pos += hdr[1] + hdr[0]
            seg_id = _read_ebml_vint(buf, pos, keep_marker=True)
            if seg_id is None or seg_id[0] != 0x18538067:
                return None
            pos += seg_id[1]
            seg = _read_ebml_vint(buf, pos, keep_marker=False)
            if seg is None or seg[0] < 0:
                return None  # unknown size (live-streamed files): nothing to compare
            declared = pos + seg[1] + seg[0]
            if declared > size:
                return f"Matroska segment declares {declared} bytes, the file has {size}"
            return None
    return None


# --------------------------------------------------------------------------------------------
# probing


def _fourcc(cap: cv2.VideoCapture) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    if code <= 0:
        return ""
    return code.to_bytes(4, "little").decode("latin1").strip("\x00 ")


def _check_resolution(path: str, width: int, height: int, limits: VideoLimits) -> None:
    long_side, short_side = max(width, height), min(width, height)
    if short_side < limits.min_side:
        raise VideoError(path, "bad_resolution",
                         f"{width}x{height} has a side below {limits.min_side} px")
    if long_side > limits.max_long_side or short_side > limits.max_short_side:
        raise VideoError(path, "bad_resolution",
                         f"{width}x{height} exceeds {limits.max_long_side}x{limits.max_short_side}")
    if long_side / short_side > limits.max_aspect:
        raise VideoError(path, "bad_resolution",
                         f"{width}x{height} has an aspect ratio beyond {limits.max_aspect:g}:1")


def _count_decodable(path: str) -> int:
    """Frames that decode from the start, on a fresh capture (grab only: no colour conversion)."""
    return _decodable_extent(path)[0]


def _decodable_extent(path: str) -> tuple[int, float]:
    """(frames that decode from the start, the stream time stamp of the last one in seconds)."""
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    try:
        n, first, last = 0, None, 0.0
        while cap.grab():
            n += 1
            last = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            first = last if first is None else first
        return n, last - (first or 0.0)
    finally:
        cap.release()


def probe_video(path: str | os.PathLike[str], limits: VideoLimits = VideoLimits()) -> VideoInfo:
    """Check that ``path`` is a usable video and return its header facts.

    Raises ``VideoError`` with a reason from ``VIDEO_REASONS``. Decodes the first frame and one
    frame near the end (see the module docstring), not the whole video.
    """
    path = str(path)
    if not os.path.isfile(path):
        raise VideoError(path, "missing_file", "no such file")
    if os.path.getsize(path) == 0:
        raise VideoError(path, "empty_file", "the file has zero bytes")
    kind = container_kind(path)
    image = None if kind else image_kind(path)
    if image:
        raise VideoError(path, "not_a_video", f"a {image} image (a still picture), not a video")
    cut = container_truncation(path, kind)
    zero_scale = mp4_zero_timescale(path) if kind == "iso_bmff" and not cut else None
    if zero_scale:
        raise VideoError(path, "bad_fps", f"{zero_scale}: no frame can be timed")
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            if cut:
                raise VideoError(path, "truncated", cut)
            if kind is not None:
                raise VideoError(path, "unreadable_codec",
                                 f"{kind} container, but no decodable video stream "
                                 "(unsupported codec or no video track)")
            raise VideoError(path, "not_a_video", "OpenCV cannot open it as a video container")
        codec = _fourcc(cap)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        frame_count = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if not math.isfinite(fps) or fps <= 0 or fps > limits.max_fps:
            raise VideoError(path, "bad_fps", f"frame rate {fps:g} is outside (0, {limits.max_fps:g}]")
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VideoError(path, "truncated",
                             cut or f"header promises {frame_count} frames but the first "
                             "frame does not decode")
        if width <= 0 or height <= 0:
            height, width = frame.shape[:2]
        _check_resolution(path, width, height, limits)
        fps, frame_count = _decodable_length(path, cap, fps, frame_count, limits)
        if frame_count < limits.min_frames:
            raise VideoError(path, "too_few_frames",
                             f"{frame_count} frame(s), at least {limits.min_frames} needed")
        if cut:
            # OpenCV opened it and the frames are there, yet the container says bytes are missing
            raise VideoError(path, "truncated", cut)
        return VideoInfo(path=path, codec=codec, fps=fps, frame_count=frame_count,
                         width=width, height=height, duration_s=frame_count / fps)
    finally:
        cap.release()


def _decodable_length(path: str, cap: cv2.VideoCapture, fps: float, frame_count: int,
                      limits: VideoLimits) -> tuple[float, int]:
    """The (fps, frame count) that actually decode: the header's, unless a frame near the end
    it promises does not decode; then the decodable extent, a truncation raising VideoError."""
    if frame_count <= 0:
        # header without a frame count: count by grabbing (rare; costs a full decode)
        return fps, _count_decodable(path)
    if frame_count < limits.min_frames:
        return fps, frame_count
    # seek close to the end the header promises and decode one frame there
    probe_at = max(1, math.floor(frame_count * (1.0 - limits.truncation_tolerance)) - 1)
    cap.set(cv2.CAP_PROP_POS_FRAMES, probe_at)
    ok, _ = cap.read()
    if ok:
        return fps, frame_count
    decodable, last_s = _decodable_extent(path)
    # a variable-frame-rate file: the header's count is its duration times the highest rate,
    # so fewer frames decode, but they reach the end of the duration
    header_s = frame_count / fps
    reaches_end = last_s + 1.0 / fps >= header_s * (1.0 - limits.truncation_tolerance)
    if decodable < frame_count * (1.0 - limits.truncation_tolerance) and not reaches_end:
        raise VideoError(path, "truncated",
                         f"header promises {frame_count} frames but decoding stops after "
                         f"{decodable} (at {last_s:.2f} s of {header_s:.2f} s)")
    if decodable < frame_count:
        fps = decodable / max(last_s + 1.0 / fps, 1e-9)  # the mean rate
    return fps, decodable


# --------------------------------------------------------------------------------------------
# streaming decode and atomic encode


def iter_frames(path: str | os.PathLike[str],
                keep: Callable[[int, float], bool] | None = None
                ) -> Iterator[tuple[int, float, np.ndarray]]:
    """Stream ``(index, timestamp_s, BGR frame)``; holds one frame at a time.

    ``keep(index, timestamp_s)``, when given, chooses the frames to yield: the others are
    grabbed but not converted to BGR (``frames.SlotFilter`` for F~), and indices and times
    stay those of the full stream.

    Timestamps come from the stream (each frame's presentation time, from the first frame's),
    so a variable-frame-rate phone video is timed as recorded. A time stamp within
    ``GRID_SNAP_S`` of ``index / fps`` is snapped to it: constant-rate files keep exact times
    instead of the container's rounded ones (Matroska stores milliseconds).
    """
    path = str(path)
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise VideoError(path, "not_a_video", "OpenCV cannot open it as a video container")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if not math.isfinite(fps) or fps <= 0:
            raise VideoError(path, "bad_fps", f"frame rate {fps:g} cannot time the frames")
        index, first = 0, None
        while cap.grab():
            stamp = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            first = stamp if first is None else first
            ts = stamp - first
            if not math.isfinite(ts) or abs(ts - index / fps) <= GRID_SNAP_S:
                ts = index / fps
            if keep is None or keep(index, ts):
                ok, frame = cap.retrieve()
                if not ok:
                    return
                yield index, ts, frame
            index += 1
    finally:
        cap.release()


def write_video(path: str | os.PathLike[str], frames: Iterable[np.ndarray], fps: float,
                fourcc: str = "mp4v") -> int:
    """Encode BGR (or grey) uint8 frames to ``path`` atomically; return the number written.

    The frames go to a temporary file in the same folder with the target's suffix (so OpenCV
    picks the container), which replaces ``path`` only once complete. All frames must share the
    first frame's size. Raises ValueError for no frames, a size change or a non-positive fps.
    """
    path = Path(path)
    if not fps > 0:
        raise ValueError(f"{path}: fps must be positive, got {fps}")
    suffix = path.suffix or ".mp4"
    with atomic_path(path, suffix=suffix) as tmp:
        writer: cv2.VideoWriter | None = None
        count = 0
        try:
            size: tuple[int, int] | None = None
            for frame in frames:
                frame = _bgr_frame(frame, count, path)
                h, w = frame.shape[:2]
                if writer is None:
                    size = (w, h)
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc),
                                             float(fps), size)
                    if not writer.isOpened():
                        raise ValueError(f"{path}: OpenCV cannot encode {fourcc!r} into {suffix}")
                elif (w, h) != size:
                    raise ValueError(f"{path}: frame {count} is {w}x{h}, the video is "
                                     f"{size[0]}x{size[1]}")
                writer.write(np.ascontiguousarray(frame))
                count += 1
            if writer is None:
                raise ValueError(f"{path}: no frames to write")
        finally:
            if writer is not None:
                writer.release()
    return count


def _bgr_frame(frame: np.ndarray, index: int, path: Path) -> np.ndarray:
    """``frame`` as an HxWx3 uint8 array (grey expanded to BGR); ValueError naming the file
    and the frame otherwise."""
    frame = np.asarray(frame)
    if frame.dtype != np.uint8:
        raise ValueError(f"{path}: frame {index} has dtype {frame.dtype}, expected uint8")
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{path}: frame {index} has shape {frame.shape}, expected HxWx3")
    return frame
