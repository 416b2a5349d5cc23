"""Variable-frame-rate test videos: OpenCV writes constant-rate files, so their time stamps are
rewritten in place (Matroska block time codes, the MP4 ``stts`` table) to a chosen schedule.

``write_vfr_video`` writes frames whose grey level encodes the frame number, spaced 1/30 s in
the first half and 3/30 s in the second; it returns the intended time stamps in seconds.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.video_understanding.video.video_io import _read_ebml_vint

#: Matroska master elements walked into: Segment, Cluster, BlockGroup, Info
_MKV_MASTERS = {0x18538067, 0x1F43B675, 0xA0, 0x1549A966}
#: ISO-BMFF boxes walked into on the way to ``stts``
_MP4_CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts"}


def vfr_schedule(n_frames: int) -> list[int]:
    """Frame times in 1/30 s ticks: one tick apart in the first half, three in the second."""
    ticks, t = [], 0
    for i in range(n_frames):
        ticks.append(t)
        t += 1 if i < n_frames // 2 else 3
    return ticks


def write_vfr_video(path: Path, n_frames: int = 45, size: tuple[int, int] = (64, 48)) -> list[float]:
    """A .mkv or .mp4 with variable frame spacing; returns the frames' time stamps (s)."""
    w, h = size
    fourcc = "MJPG" if path.suffix == ".mkv" else "mp4v"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (w, h))
    for i in range(n_frames):
        writer.write(np.full((h, w, 3), 4 * i + 10, np.uint8))
    writer.release()
    ticks = vfr_schedule(n_frames)
    data = bytearray(path.read_bytes())
    if path.suffix == ".mkv":
        ms = [round(t * 1000 / 30) for t in ticks]
        _retime_mkv(data, ms, end_ms=ms[-1] + 100)
        path.write_bytes(bytes(data))
        return [m / 1000 for m in ms]
    path.write_bytes(_retime_mp4(bytes(data), ticks))
    return [t / 30 for t in ticks]


def _retime_mkv(buf: bytearray, times_ms: list[int], end_ms: int) -> None:
    blocks: list[int] = []  # byte offset of each block's relative time code
    clusters: list[tuple[int, int, int]] = []  # (time code offset, its size, first block index)
    duration: list[tuple[int, int]] = []

    def walk(start: int, end: int) -> None:
        pos = start
        while pos < end:
            eid, id_len = _read_ebml_vint(buf, pos, keep_marker=True)
            size, size_len = _read_ebml_vint(buf, pos + id_len, keep_marker=False)
            data = pos + id_len + size_len
            size = end - data if size < 0 else size
            if eid == 0xE7:
                clusters.append((data, size, len(blocks)))
            elif eid in (0xA3, 0xA1):
                track_len = _read_ebml_vint(buf, data, keep_marker=False)[1]
                blocks.append(data + track_len)
            elif eid == 0x4489:
                duration.append((data, size))
            if eid in _MKV_MASTERS:
                walk(data, data + size)
            pos = data + size

    walk(0, len(buf))
    assert len(blocks) == len(times_ms), f"{len(blocks)} blocks for {len(times_ms)} frames"
    starts = [c[2] for c in clusters] + [len(blocks)]
    for (tc_pos, tc_size, first), stop in zip(clusters, starts[1:], strict=True):
        base = times_ms[first]
        assert base < 256 ** tc_size, "cluster time code does not fit its field"
        buf[tc_pos:tc_pos + tc_size] = base.to_bytes(tc_size, "big")
        for k in range(first, stop):
            buf[blocks[k]:blocks[k] + 2] = struct.pack(">h", times_ms[k] - base)
    for pos, size in duration:  # Info/Duration, a float in time-code-scale units (ms)
        buf[pos:pos + size] = struct.pack(">f" if size == 4 else ">d", float(end_ms))


def _retime_mp4(data: bytes, ticks: list[int]) -> bytes:
    def rebuild(buf: bytes) -> bytes:
        out, pos = b"", 0
        while pos < len(buf):
            size, kind = struct.unpack(">I4s", buf[pos:pos + 8])
            body = buf[pos + 8:pos + size]
            if kind in _MP4_CONTAINERS:
                body = rebuild(body)
            elif kind == b"mvhd":  # movie duration, in the movie time scale
                movie_scale[0] = struct.unpack(">I", body[12:16])[0]
                body = body[:16] + struct.pack(">I", movie_end()) + body[20:]
            elif kind == b"tkhd":
                body = body[:20] + struct.pack(">I", movie_end()) + body[24:]
            elif kind == b"elst":  # the edit list would cut playback at the old duration
                body = body[:8] + struct.pack(">I", movie_end()) + body[12:]
            elif kind == b"mdhd":
                timescale = struct.unpack(">I", body[12:16])[0]
                assert timescale % 30 == 0, f"mdhd timescale {timescale}"
                scale[0] = timescale // 30
                end = (ticks[-1] + 3) * scale[0]
                body = body[:16] + struct.pack(">I", end) + body[20:]
            elif kind == b"stts":
                deltas = [b - a for a, b in zip(ticks, ticks[1:], strict=False)] + [3]
                entries = b"".join(struct.pack(">II", 1, d * scale[0]) for d in deltas)
                body = body[:4] + struct.pack(">I", len(deltas)) + entries
            out += struct.pack(">I4s", len(body) + 8, kind) + body
            pos += size
        return out

    scale, movie_scale = [1], [1000]

    def movie_end() -> int:
        return round((ticks[-1] + 3) / 30 * movie_scale[0])

    return rebuild(data)
