"""probe_video, iter_frames, write_video and sha256_file on real files written here."""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path

import cv2
import numpy as np
import pytest

from h2r_pipeline.video_understanding.video.video_io import (
    VIDEO_REASONS,
    VideoError,
    VideoInfo,
    VideoLimits,
    iter_frames,
    probe_video,
    sha256_file,
    write_video,
)


def moving_square(n: int, w: int = 96, h: int = 64) -> list[np.ndarray]:
    """Frames with a white square sliding right by 2 px per frame on a dark background."""
    frames = []
    for i in range(n):
        f = np.full((h, w, 3), 30, np.uint8)
        x = 4 + 2 * i
        f[20:36, x:x + 16] = 255
        frames.append(f)
    return frames


def opencv_write(path: Path, frames: list[np.ndarray], fps: float, fourcc: str) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path


@pytest.fixture(scope="module")
def good_mp4(tmp_path_factory) -> Path:
    return opencv_write(tmp_path_factory.mktemp("v") / "good.mp4", moving_square(30), 30, "mp4v")


@pytest.fixture(scope="module")
def good_avi(tmp_path_factory) -> Path:
    return opencv_write(tmp_path_factory.mktemp("v") / "good.avi", moving_square(30), 25, "MJPG")


def reason_of(path: Path, limits: VideoLimits = VideoLimits()) -> str:
    with pytest.raises(VideoError) as info:
        probe_video(path, limits)
    return info.value.reason


def test_probe_reports_header_facts_of_a_good_video(good_mp4):
    info = probe_video(good_mp4)
    assert isinstance(info, VideoInfo)
    assert (info.width, info.height, info.frame_count) == (96, 64, 30)
    assert info.fps == pytest.approx(30.0)
    assert info.duration_s == pytest.approx(1.0)
    assert info.codec and info.path == str(good_mp4)


def test_probe_accepts_mjpg_avi(good_avi):
    info = probe_video(good_avi)
    assert (info.codec, info.frame_count, info.fps) == ("MJPG", 30, pytest.approx(25.0))


def test_zero_byte_file_is_empty_file(tmp_path):
    p = tmp_path / "empty.mp4"
    p.touch()
    assert reason_of(p) == "empty_file"


def test_missing_path_is_missing_file(tmp_path):
    assert reason_of(tmp_path / "nowhere.mp4") == "missing_file"


def test_random_bytes_are_not_a_video(tmp_path):
    p = tmp_path / "noise.mp4"
    p.write_bytes(np.random.default_rng(0).bytes(4096))
    assert reason_of(p) == "not_a_video"


def test_text_file_renamed_mp4_is_not_a_video(tmp_path):
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n" * 50)
    assert reason_of(p) == "not_a_video"


def test_container_with_unknown_codec_is_unreadable_codec(good_avi, tmp_path):
    data = good_avi.read_bytes()
    assert data.count(b"MJPG") >= 2  # stream header and format FourCCs
    p = tmp_path / "alien.avi"
    p.write_bytes(data.replace(b"MJPG", b"QQQQ"))
    assert reason_of(p) == "unreadable_codec"


def test_mp4_cut_in_half_is_truncated(good_mp4, tmp_path):
    data = good_mp4.read_bytes()
    p = tmp_path / "cut.mp4"
    p.write_bytes(data[: len(data) // 2])
    assert reason_of(p) == "truncated"


def test_avi_cut_in_half_is_truncated_with_decoded_count(good_avi, tmp_path):
    data = good_avi.read_bytes()
    p = tmp_path / "cut.avi"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(VideoError) as info:
        probe_video(p)
    assert info.value.reason == "truncated"
    assert "30 frames" in info.value.detail  # what the header promised


def test_one_frame_video_is_too_few_frames(tmp_path):
    p = opencv_write(tmp_path / "still.mp4", moving_square(1), 30, "mp4v")
    assert reason_of(p) == "too_few_frames"


def test_min_frames_limit_is_configurable(good_mp4):
    assert reason_of(good_mp4, VideoLimits(min_frames=31)) == "too_few_frames"


def test_tiny_resolution_is_bad_resolution(tmp_path):
    p = opencv_write(tmp_path / "tiny.mp4", [np.zeros((16, 16, 3), np.uint8)] * 5, 30, "mp4v")
    assert reason_of(p) == "bad_resolution"


def test_extreme_aspect_ratio_is_bad_resolution(tmp_path):
    p = opencv_write(tmp_path / "strip.mp4", [np.zeros((32, 400, 3), np.uint8)] * 5, 30, "mp4v")
    assert reason_of(p) == "bad_resolution"


def test_size_above_the_maximum_is_bad_resolution(good_mp4):
    assert reason_of(good_mp4, VideoLimits(max_long_side=80)) == "bad_resolution"


def test_implausible_frame_rate_is_bad_fps(tmp_path):
    p = opencv_write(tmp_path / "fast.mp4", moving_square(5), 300, "mp4v")
    assert reason_of(p) == "bad_fps"


def test_error_message_names_file_and_problem(tmp_path):
    p = tmp_path / "empty.mp4"
    p.touch()
    with pytest.raises(VideoError) as info:
        probe_video(p)
    assert str(p) in str(info.value) and "empty_file" in str(info.value)
    assert info.value.path == str(p)
    assert info.value.reason in VIDEO_REASONS


def test_iter_frames_streams_indices_timestamps_and_content(good_mp4):
    gen = iter_frames(good_mp4)
    assert inspect.isgenerator(gen)
    seen = list(gen)
    assert [i for i, _, _ in seen] == list(range(30))
    assert [t for _, t, _ in seen] == pytest.approx([i / 30 for i in range(30)])
    # the square's left edge moves 2 px per frame; lossy codec, so look at the column means
    for i, _, frame in (seen[0], seen[20]):
        bright = np.flatnonzero(frame[28, :, 1] > 150)
        assert abs(int(bright[0]) - (4 + 2 * i)) <= 1


def test_iter_frames_rejects_non_video(tmp_path):
    p = tmp_path / "x.mp4"
    p.write_text("hello")
    with pytest.raises(VideoError, match="not_a_video"):
        list(iter_frames(p))


def test_write_video_round_trips_and_leaves_no_temp_files(tmp_path):
    out = tmp_path / "clip.mp4"
    n = write_video(out, iter(moving_square(12)), fps=10)
    assert n == 12
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]
    info = probe_video(out)
    assert (info.frame_count, info.fps, info.width, info.height) == (12, 10.0, 96, 64)


def test_write_video_accepts_grey_frames(tmp_path):
    frames = [f[:, :, 0] for f in moving_square(4)]
    assert write_video(tmp_path / "grey.avi", frames, fps=5, fourcc="MJPG") == 4
    assert probe_video(tmp_path / "grey.avi").frame_count == 4


def test_failed_write_keeps_the_previous_file(tmp_path):
    out = tmp_path / "clip.mp4"
    write_video(out, moving_square(5), fps=10)
    before = out.read_bytes()
    frames = moving_square(3) + [np.zeros((10, 10, 3), np.uint8)]
    with pytest.raises(ValueError, match="frame 3"):
        write_video(out, frames, fps=10)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_write_video_without_frames_raises_and_creates_nothing(tmp_path):
    with pytest.raises(ValueError, match="no frames"):
        write_video(tmp_path / "none.mp4", [], fps=10)
    assert list(tmp_path.iterdir()) == []


def test_sha256_file_matches_hashlib(good_mp4):
    assert sha256_file(good_mp4, chunk_size=1000) == hashlib.sha256(good_mp4.read_bytes()).hexdigest()
