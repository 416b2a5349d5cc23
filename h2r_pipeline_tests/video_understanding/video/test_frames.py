"""downsample (F -> F~): resampling counts, near-duplicate removal, streaming."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from h2r_pipeline.video_understanding.video.frames import (
    DownsampleConfig,
    SlotFilter,
    downsample,
    downsample_video,
    expected_resampled_count,
    frame_difference,
    grey_thumbnail,
)
from h2r_pipeline.video_understanding.video.video_io import iter_frames, write_video


def distinct_frames(n: int, fps: float, h: int = 48, w: int = 64):
    """(index, ts, frame) with a bar that moves every frame, so no frame is a duplicate."""
    for i in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[:, (i * 3) % w: (i * 3) % w + 6] = 255
        f[0, 0] = i % 256
        yield i, i / fps, f


NO_DEDUP = dict(dedup_threshold=0.0)


@pytest.mark.parametrize(("n", "src", "dst", "expected"), [
    (90, 30.0, 8.0, 24),    # 3 s at 8 fps
    (100, 25.0, 10.0, 40),  # 4 s at 10 fps, a non-integer ratio (2.5)
    (61, 30.0, 10.0, 21),
])
def test_resampling_keeps_target_rate_count(n, src, dst, expected):
    kept = list(downsample(distinct_frames(n, src), src, DownsampleConfig(dst, **NO_DEDUP)))
    assert len(kept) == expected == expected_resampled_count(n, src, dst)


def test_resampled_frames_are_evenly_spaced_in_time():
    kept = list(downsample(distinct_frames(100, 25.0), 25.0, DownsampleConfig(10.0, **NO_DEDUP)))
    gaps = np.diff([ts for _, ts, _ in kept])
    # 25 -> 10 fps alternates gaps of 2 and 3 source frames: 0.08 s and 0.12 s, mean 0.1 s
    assert set(np.round(gaps, 6)) == {0.08, 0.12}
    assert gaps.mean() == pytest.approx(0.1, abs=0.002)


def test_target_at_or_above_source_keeps_every_frame():
    for dst in (30.0, 60.0):
        kept = list(downsample(distinct_frames(20, 30.0), 30.0, DownsampleConfig(dst, **NO_DEDUP)))
        assert [i for i, _, _ in kept] == list(range(20))


def test_indices_strictly_increase_and_come_from_the_source():
    kept = list(downsample(distinct_frames(77, 29.97), 29.97, DownsampleConfig(7.0)))
    idx = [i for i, _, _ in kept]
    assert idx[0] == 0
    assert all(b > a for a, b in zip(idx, idx[1:], strict=False))


def test_static_frames_are_removed_as_near_duplicates():
    def frames():
        still = np.full((48, 64, 3), 90, np.uint8)
        for i in range(30):
            if 10 <= i < 25:
                f = still.copy()  # the scene stands still for 15 frames
            else:
                f = np.full((48, 64, 3), 90, np.uint8)
                f[10:30, i * 2: i * 2 + 8] = 250
            yield i, i / 30, f
    kept = [i for i, _, _ in downsample(frames(), 30.0, DownsampleConfig(target_fps=30.0))]
    assert 10 in kept and not any(11 <= i < 25 for i in kept)
    assert [i for i in kept if i >= 25] == list(range(25, 30))


def test_sensor_noise_below_threshold_counts_as_duplicate():
    rng = np.random.default_rng(3)
    base = rng.integers(60, 200, (48, 64, 3)).astype(np.int16)

    def frames():
        for i in range(10):
            noise = rng.integers(-1, 2, base.shape)
            yield i, i / 30, np.clip(base + noise, 0, 255).astype(np.uint8)
    assert [i for i, _, _ in downsample(frames(), 30.0, DownsampleConfig(30.0))] == [0]
    kept_all = downsample(frames(), 30.0, DownsampleConfig(30.0, dedup_threshold=0.0))
    assert len(list(kept_all)) == 10


def test_small_object_moving_in_a_still_scene_is_not_a_duplicate():
    def frames():
        for i in range(12):
            f = np.full((240, 320, 3), 120, np.uint8)
            f[100:125, 40 + 3 * i: 65 + 3 * i] = 20  # a 25-px block, 3 px per frame
            yield i, i / 30, f
    seq = list(frames())
    a, b = (grey_thumbnail(seq[k][2]) for k in (0, 1))
    assert float(np.mean(np.abs(a - b))) < 1.0  # a whole-frame mean would call it a duplicate
    assert frame_difference(a, b) >= 1.0
    kept = downsample(iter(seq), 30.0, DownsampleConfig(target_fps=30.0))
    assert [i for i, _, _ in kept] == list(range(12))


def test_max_side_shrinks_the_longer_side():
    kept = list(downsample(distinct_frames(3, 30.0, h=120, w=200), 30.0,
                           DownsampleConfig(30.0, max_side=100, **NO_DEDUP)))
    assert {f.shape for _, _, f in kept} == {(60, 100, 3)}


def test_real_video_30_to_8_fps(tmp_path):
    path = tmp_path / "v.mp4"
    write_video(path, (f for _, _, f in distinct_frames(45, 30.0, h=64, w=96)), fps=30)
    kept = list(downsample(iter_frames(path), 30.0, DownsampleConfig(8.0)))
    assert len(kept) == expected_resampled_count(45, 30.0, 8.0) == 12
    assert [i for i, _, _ in kept][:4] == [0, 4, 8, 12]  # first frame of each 0.125 s slot


@pytest.mark.parametrize(("src", "dst", "dedup"), [(30.0, 8.0, 1.0), (25.0, 10.0, 0.0),
                                               (30.0, 30.0, 1.0), (12.0, 8.0, 1.0)])
def test_downsample_video_gives_what_downsample_of_every_frame_gives(tmp_path, src, dst, dedup):
    """Skipping the conversion of the frames resampling drops changes nothing in F~: the same
    indices, times and pixels, duplicates (two repeated frames) dropped alike."""
    path = tmp_path / "v.mp4"
    frames = [f for _, _, f in distinct_frames(50, src, h=64, w=96)]
    frames[20] = frames[19].copy()
    frames[21] = frames[19].copy()
    write_video(path, frames, fps=src)
    config = DownsampleConfig(dst, dedup_threshold=dedup)
    full = list(downsample(iter_frames(path), src, config))
    fast = list(downsample_video(path, src, config))
    assert [(i, ts) for i, ts, _ in fast] == [(i, ts) for i, ts, _ in full]
    assert all(np.array_equal(a, b) for (_, _, a), (_, _, b) in zip(fast, full, strict=True))
    assert 0 < len(full) <= expected_resampled_count(50, src, dst)


def test_iter_frames_keep_yields_the_chosen_frames_with_their_stream_indices(tmp_path):
    path = tmp_path / "v.mp4"
    write_video(path, (f for _, _, f in distinct_frames(30, 30.0, h=64, w=96)), fps=30)
    every = {i: f for i, _, f in iter_frames(path)}
    chosen = list(iter_frames(path, keep=lambda i, ts: i % 7 == 3))
    assert [i for i, _, _ in chosen] == [3, 10, 17, 24]
    assert [ts for _, ts, _ in chosen] == pytest.approx([i / 30 for i in (3, 10, 17, 24)])
    assert all(np.array_equal(f, every[i]) for i, _, f in chosen)


def test_slot_filter_passes_a_stream_it_already_filtered():
    first = SlotFilter(30.0, 8.0)
    kept = [(i, i / 30) for i in range(90) if first(i, i / 30)]
    again = SlotFilter(30.0, 8.0)
    assert [k for k in kept if again(*k)] == kept
    assert len(kept) == expected_resampled_count(90, 30.0, 8.0)
    with pytest.raises(ValueError, match="src_fps"):
        SlotFilter(0.0, 8.0)


def test_ten_thousand_frames_stream_without_being_held():
    live: list[weakref.ref] = []
    pulled = 0

    def source():
        nonlocal pulled
        for i, ts, f in distinct_frames(10_000, 30.0, h=24, w=32):
            pulled += 1
            live.append(weakref.ref(f))
            yield i, ts, f

    stream = downsample(source(), 30.0, DownsampleConfig(8.0))
    first = next(stream)
    assert pulled == 1 and first[0] == 0  # lazy: nothing read ahead
    del first
    count, max_alive = 1, 0
    for k, (_, _, frame) in enumerate(stream):
        count += 1
        del frame
        if k % 500 == 0:
            gc.collect()
            max_alive = max(max_alive, sum(r() is not None for r in live))
    assert pulled == 10_000 and count == expected_resampled_count(10_000, 30.0, 8.0)
    assert max_alive <= 3


def test_invalid_config_is_refused():
    with pytest.raises(ValueError, match="target_fps"):
        DownsampleConfig(target_fps=0)
    with pytest.raises(ValueError, match="src_fps"):
        list(downsample(distinct_frames(2, 30.0), 0.0))
