"""Keyframe extraction, Eq. (1): change scores, peak selection and the disabled ablation."""

from __future__ import annotations

import numpy as np
import pytest

from h2r_pipeline.video_understanding.video.keyframes import (
    Keyframe,
    KeyframeConfig,
    detrend,
    extract_keyframes,
    frame_change_scores,
    pick_frames,
    select_keyframes,
)
from h2r_pipeline.video_understanding.video.video_io import iter_frames, write_video

H, W = 120, 160


def scene(n: int, moves: dict[int, int], noise: int = 0, seed: int = 0) -> list[np.ndarray]:
    """A static textured scene where a dark square jumps to x = moves[i] at frame i."""
    rng = np.random.default_rng(seed)
    background = np.full((H, W, 3), 170, np.uint8)
    background[::8] = 150
    x = 10
    frames = []
    for i in range(n):
        x = moves.get(i, x)
        f = background.copy()
        f[40:70, x:x + 30] = 20
        if noise:
            f = np.clip(f.astype(np.int16) + rng.integers(-noise, noise + 1, f.shape),
                        0, 255).astype(np.uint8)
        frames.append(f)
    return frames


def test_first_frame_scores_zero_and_a_move_scores_its_changed_fraction():
    frames = scene(5, {3: 60})
    scores = frame_change_scores(frames, KeyframeConfig(blur_ksize=1))
    assert scores[0] == 0.0 and scores[1] == scores[2] == scores[4] == 0.0
    # the square leaves one 30x30 patch and covers another: 1800 of 19200 pixels change
    assert scores[3] == pytest.approx(1800 / (H * W))


def test_moving_square_gives_keyframes_at_the_motion():
    frames = scene(40, {8: 40, 25: 90})
    keys = select_keyframes(frame_change_scores(frames), KeyframeConfig(min_keyframes=0))
    assert keys == [8, 25]


def test_threshold_filter_ignores_small_noise():
    noisy = scene(30, {15: 70}, noise=6, seed=1)
    config = KeyframeConfig(min_keyframes=0)
    scores = frame_change_scores(noisy, config)
    assert np.count_nonzero(scores) == 1 and scores[15] > 0
    assert select_keyframes(scores, config) == [15]
    # without the f_t threshold every frame looks changed
    loose = frame_change_scores(noisy, KeyframeConfig(pixel_threshold=0, blur_ksize=1))
    assert np.all(loose[1:] > 0.5)


def test_disabled_returns_every_position():
    scores = frame_change_scores(scene(12, {5: 50}))
    assert select_keyframes(scores, KeyframeConfig(enabled=False)) == list(range(12))


def test_min_gap_is_respected():
    scores = np.zeros(30)
    scores[[10, 11, 12, 20]] = [0.30, 0.28, 0.31, 0.29]
    keys = select_keyframes(scores, KeyframeConfig(min_gap=3, peak_fraction=0.3))
    assert all(b - a >= 3 for a, b in zip(keys, keys[1:], strict=False))
    assert 12 in keys and 20 in keys and 11 not in keys


def test_max_keyframes_keeps_the_highest_peaks_in_order():
    scores = np.zeros(50)
    peaks = {5: 0.4, 15: 0.9, 25: 0.5, 35: 0.8, 45: 0.7}
    for p, s in peaks.items():
        scores[p] = s
    keys = select_keyframes(scores, KeyframeConfig(min_keyframes=0, max_keyframes=3, peak_fraction=0.1))
    assert keys == [15, 35, 45]


def test_falls_back_to_the_largest_change_when_no_peak_qualifies():
    # four frames: the degree-2 baseline fits the three measured scores exactly, so no residual
    # peak stands out; the fallback still returns the frame that changed
    assert select_keyframes(np.array([0.0, 0.0, 0.0, 0.4]), KeyframeConfig(min_keyframes=0)) == [3]
    assert select_keyframes(np.array([0.0, 0.0, 0.4, 0.0]), KeyframeConfig(min_keyframes=0)) == [2]
    assert select_keyframes(np.array([0.0, 0.2]), KeyframeConfig(min_keyframes=0)) == [1]


def test_static_sequence_yields_its_middle_frame():
    scores = frame_change_scores(scene(10, {}))
    assert not scores.any()
    assert select_keyframes(scores, KeyframeConfig(min_keyframes=0)) == [5]
    assert select_keyframes(scores, KeyframeConfig(min_keyframes=0, include_first_last=True)) == [0, 5, 9]
    assert select_keyframes(np.zeros(1), KeyframeConfig(min_keyframes=0)) == [0]
    assert select_keyframes(np.array([]), KeyframeConfig(min_keyframes=0)) == []


def test_include_first_last_adds_the_ends():
    scores = frame_change_scores(scene(20, {9: 60}))
    assert select_keyframes(scores, KeyframeConfig(min_keyframes=0, include_first_last=True)) == [0, 9, 19]


def test_detrend_removes_a_quadratic_trend():
    x = np.arange(20, dtype=float)
    trend = 0.01 + 0.002 * x + 0.0003 * x**2
    trend[0] = 0.0  # the first score is 0 by convention and is left out of the fit
    residual = detrend(trend)
    assert np.abs(residual[1:]).max() < 1e-9


def test_extract_keyframes_carries_source_indices_and_timestamps(tmp_path):
    frames = scene(30, {12: 80})
    path = tmp_path / "demo.mp4"
    write_video(path, frames, fps=30)
    # pretend F~ kept every third source frame
    reduced = [(i, ts, f) for i, ts, f in iter_frames(path) if i % 3 == 0]
    keys = extract_keyframes(iter(reduced), KeyframeConfig(min_keyframes=0))
    assert keys == [Keyframe(position=4, frame_index=12, timestamp=pytest.approx(0.4),
                             score=pytest.approx(keys[0].score))]
    assert keys[0].score > 0.05
    picked = list(pick_frames(iter(reduced), keys))
    assert [k for k, _ in picked] == keys and picked[0][1].shape == (H, W, 3)


def test_thumb_side_downscales_before_scoring():
    frames = scene(6, {3: 60})
    full = frame_change_scores(frames, KeyframeConfig(thumb_side=1000))
    small = frame_change_scores(frames, KeyframeConfig(thumb_side=80))
    assert np.argmax(full) == np.argmax(small) == 3
    # scores are fractions of pixels, so they stay comparable across sizes (blur spreads more)
    assert small[3] == pytest.approx(full[3], rel=0.3)


def test_min_keyframes_fills_in_evenly_spaced_frames_after_the_peaks():
    # one burst of change (a hand sweeping past): one peak, then evenly spaced frames
    scores = np.zeros(30)
    scores[12] = 0.5
    keys = select_keyframes(scores, KeyframeConfig(min_keyframes=4))
    assert len(keys) == 4 and 12 in keys
    assert min(np.diff(keys)) >= KeyframeConfig().min_gap
    assert keys == sorted(keys) and keys[0] < 12 < keys[-1]
    # the peaks count: a clip with enough peaks gets no extra frames
    many = np.zeros(30)
    many[[5, 10, 15, 20, 25]] = 0.5
    assert select_keyframes(many, KeyframeConfig(min_keyframes=4)) == [5, 10, 15, 20, 25]
    # a clip shorter than the floor keeps every frame once
    assert select_keyframes(np.array([0.0, 0.3, 0.0]), KeyframeConfig(min_keyframes=4)) == [0, 1, 2]
    # a static clip: its middle frame and evenly spaced others
    assert 5 in select_keyframes(np.zeros(11), KeyframeConfig(min_keyframes=3))


def test_invalid_config_is_refused():
    with pytest.raises(ValueError, match="blur_ksize"):
        KeyframeConfig(blur_ksize=4)
    with pytest.raises(ValueError, match="peak_fraction"):
        KeyframeConfig(peak_fraction=1.5)
    with pytest.raises(ValueError, match="min_keyframes"):
        KeyframeConfig(min_keyframes=-1)


def test_change_at_the_second_frame_can_be_a_keyframe():
    frames = scene(12, {1: 70})
    assert select_keyframes(frame_change_scores(frames), KeyframeConfig(min_keyframes=0)) == [1]


def test_clip_with_keyframes_holds_f_tilde_and_its_keyframe_positions(tmp_path):
    from h2r_pipeline.video_understanding.video.frames import DownsampleConfig
    from h2r_pipeline.video_understanding.video.keyframes import clip_with_keyframes

    path = tmp_path / "clip.mp4"
    write_video(path, scene(30, {12: 80}), fps=30)
    frames, indices, positions = clip_with_keyframes(
        path, DownsampleConfig(target_fps=10, dedup_threshold=0.0), KeyframeConfig(min_keyframes=0))
    assert indices == list(range(0, 30, 3)) and len(frames) == 10
    assert positions == [4] and indices[positions[0]] == 12
    # nothing moves: the middle frame stands in for the keyframes
    still = tmp_path / "still.mp4"
    write_video(still, scene(30, {}), fps=30)
    _, _, positions = clip_with_keyframes(still, DownsampleConfig(target_fps=10, dedup_threshold=0.0),
                                          KeyframeConfig(min_keyframes=0))
    assert len(positions) == 1
