import cv2
import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.language.video2command import (
    Video2Command,
    Video2CommandConfig,
    build_vocab,
    sample_frames,
    train_video2command,
)

COMMANDS = ["pick red block up", "reach blue ball", "put green cup into yellow bowl",
            "push white egg left"]
CFG = Video2CommandConfig(frames=4, frame_size=32, feature_dim=32, hidden_dim=64, embed_dim=16,
                          learning_rate=1e-2, batch_size=4)


def _videos():
    """Four distinguishable clips: each a differently coloured square moving its own way."""
    out = []
    colours = [(0, 0, 255), (255, 0, 0), (0, 200, 0), (255, 255, 255)]
    for k, colour in enumerate(colours):
        frames = []
        for t in range(6):
            f = np.full((48, 64, 3), 90, np.uint8)
            x = 10 + (t * 6 if k % 2 == 0 else 30 - t * 4)
            cv2.rectangle(f, (x, 15), (x + 12, 27), colour, -1)
            frames.append(f)
        out.append(frames)
    return out


def test_sample_frames_is_uniform_and_resized():
    frames = [np.full((20, 30, 3), i, np.uint8) for i in range(10)]
    s = sample_frames(frames, 4, 16)
    assert s.shape == (4, 16, 16, 3)
    assert [int(x[0, 0, 0]) for x in s] == [0, 3, 6, 9]
    with pytest.raises(ValueError, match="no frames"):
        sample_frames([], 4, 16)


def test_vocab_has_specials_then_training_words():
    v = build_vocab(["pick red block up", "reach red ball"])
    assert v[:4] == ["<pad>", "<bos>", "<eos>", "<unk>"]
    assert set(v[4:]) == {"pick", "red", "block", "up", "reach", "ball"}


def test_baseline_overfits_four_videos_and_round_trips(tmp_path):
    torch.set_num_threads(1)
    losses = []
    model = train_video2command(_videos(), COMMANDS, steps=60, out_path=tmp_path / "v2c.pt",
                                seed=0, config=CFG, progress=lambda s, loss: losses.append(loss))
    assert losses[-1] < 0.1 * losses[0]
    assert model.generate(_videos()) == COMMANDS
    loaded = Video2Command.load(tmp_path / "v2c.pt")
    assert loaded.generate(_videos()) == COMMANDS


def test_a_few_steps_decode_valid_word_strings(tmp_path):
    model = train_video2command(_videos(), COMMANDS, steps=2, out_path=tmp_path / "v.pt",
                                seed=1, config=CFG)
    words = set(build_vocab(COMMANDS)[4:])
    for text in model.generate(_videos()[:2]):
        assert len(text.split()) <= 8
        assert set(text.split()) <= words


def test_training_rejects_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="matching"):
        train_video2command(_videos(), COMMANDS[:2], 1, tmp_path / "x.pt", config=CFG)
    with pytest.raises(ValueError, match="longer than"):
        train_video2command(_videos()[:1], ["a b c d e f g h i"], 1, tmp_path / "x.pt",
                            config=CFG)
    with pytest.raises(FileNotFoundError, match="none.pt"):
        Video2Command.load(tmp_path / "none.pt")
