"""A Video2Command-style baseline (Nguyen et al. 2018; Tables 5-6): a sequence-to-sequence
captioner that translates frames straight into a command.

Per-frame CNN features (a small CNN trained end to end on downsampled frames, since ImageNet
weights are not available offline) feed an LSTM encoder; an LSTM decoder emits the command word
by word, trained with teacher forcing and decoded greedily up to the paper's 8 words. It learns
the words of the training commands only, so it cannot name novel objects - which is the point
of the comparison.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.vocabulary import MAX_COMMAND_WORDS

PAD, BOS, EOS, UNK = "<pad>", "<bos>", "<eos>", "<unk>"


@dataclass(frozen=True)
class Video2CommandConfig:
    """Model and training settings of the baseline."""

    #: frames sampled uniformly from each video
    frames: int = 8
    #: side of the square frames fed to the CNN
    frame_size: int = 64
    #: CNN feature width and LSTM hidden size
    feature_dim: int = 128
    hidden_dim: int = 256
    embed_dim: int = 64
    learning_rate: float = 2e-3
    batch_size: int = 16
    max_words: int = MAX_COMMAND_WORDS


def sample_frames(frames: Sequence[np.ndarray], n: int, size: int) -> np.ndarray:
    """``n`` frames taken uniformly over the clip, resized to ``size`` x ``size`` RGB: (n, s, s, 3)."""
    if len(frames) == 0:
        raise ValueError("a video with no frames cannot be captioned")
    idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
    return np.stack([cv2.cvtColor(cv2.resize(frames[i], (size, size),
                                             interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
                     for i in idx])


def build_vocab(commands: Sequence[str]) -> list[str]:
    """Special tokens then the sorted words of the training commands."""
    words = sorted({w for c in commands for w in c.lower().split()})
    return [PAD, BOS, EOS, UNK] + words


def _build_model(vocab_size: int, cfg: Video2CommandConfig):
    import torch
    from torch import nn

    class Seq2Seq(nn.Module):
        """Frame CNN -> LSTM encoder -> LSTM decoder over words."""

        def __init__(self) -> None:
            super().__init__()
            layers: list[nn.Module] = []
            cin = 3
            for cout in (16, 32, 64, 128):
                layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False),
                           nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
                cin = cout
            self.cnn = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten(),
                                     nn.Linear(cin, cfg.feature_dim), nn.ReLU(inplace=True))
            self.encoder = nn.LSTM(cfg.feature_dim, cfg.hidden_dim, batch_first=True)
            self.embed = nn.Embedding(vocab_size, cfg.embed_dim, padding_idx=0)
            self.decoder = nn.LSTM(cfg.embed_dim, cfg.hidden_dim, batch_first=True)
            self.out = nn.Linear(cfg.hidden_dim, vocab_size)

        def encode(self, video):  # (B, T, 3, H, W) -> LSTM state
            b, t = video.shape[:2]
            f = self.cnn(video.flatten(0, 1)).view(b, t, -1)
            _, state = self.encoder(f)
            return state

        def forward(self, video, words_in):  # teacher forcing: (B, L) -> logits (B, L, V)
            y, _ = self.decoder(self.embed(words_in), self.encode(video))
            return self.out(y)

        @torch.no_grad()
        def greedy(self, video, max_words: int):
            state = self.encode(video)
            tok = torch.full((video.shape[0], 1), 1, dtype=torch.long)  # BOS
            out = []
            for _ in range(max_words + 1):
                y, state = self.decoder(self.embed(tok), state)
                tok = self.out(y[:, -1]).argmax(-1, keepdim=True)
                out.append(tok)
            return torch.cat(out, 1)

    return Seq2Seq()


def _video_tensor(clips: np.ndarray):
    import torch

    t = torch.from_numpy(clips).permute(0, 1, 4, 2, 3).float().div_(255.0)
    return (t - 0.5) / 0.25


class Video2Command:
    """The trained baseline: ``generate`` turns each video's frames into a command string."""

    def __init__(self, model, vocab: Sequence[str], config: Video2CommandConfig) -> None:
        self.model = model.eval()
        self.vocab = list(vocab)
        self.config = config

    def save(self, path: str | Path) -> Path:
        return atomic_torch_save({"state_dict": self.model.state_dict(), "vocab": self.vocab,
                                  "config": asdict(self.config)}, path)

    @classmethod
    def load(cls, path: str | Path) -> Video2Command:
        import torch

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Video2Command checkpoint {path} does not exist")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
            cfg = Video2CommandConfig(**ck["config"])
            model = _build_model(len(ck["vocab"]), cfg)
            model.load_state_dict(ck["state_dict"])
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"{path} is not a Video2Command checkpoint: {e}") from e
        return cls(model, ck["vocab"], cfg)

    def decode(self, ids: Sequence[int]) -> str:
        words = []
        for i in ids:
            w = self.vocab[int(i)]
            if w == EOS:
                break
            if w not in (PAD, BOS, UNK):
                words.append(w)
        return " ".join(words[: self.config.max_words])

    def generate(self, frames_list: Sequence[Sequence[np.ndarray]]) -> list[str]:
        """Greedy commands (at most ``max_words`` words) for each video's BGR frames."""
        cfg = self.config
        out: list[str] = []
        for s in range(0, len(frames_list), 16):
            clips = np.stack([sample_frames(f, cfg.frames, cfg.frame_size)
                              for f in frames_list[s:s + 16]])
            ids = self.model.greedy(_video_tensor(clips), cfg.max_words)
            out += [self.decode(row) for row in ids.tolist()]
        return out


def train_video2command(frames_list: Sequence[Sequence[np.ndarray]], commands: Sequence[str],
                        steps: int, out_path: str | Path, seed: int = 0,
                        config: Video2CommandConfig | None = None,
                        progress: Callable[[int, float], None] | None = None) -> Video2Command:
    """Train the baseline with teacher forcing on (video frames, command) pairs; save it.

    ``frames_list[i]`` are the BGR frames of video i (any number; ``config.frames`` are sampled
    uniformly). ``progress(step, loss)`` is called per optimisation step.
    """
    import torch
    from torch import nn

    cfg = config or Video2CommandConfig()
    if len(frames_list) != len(commands) or not commands:
        raise ValueError(f"need matching non-empty videos and commands, got {len(frames_list)} "
                         f"and {len(commands)}")
    too_long = [c for c in commands if len(c.split()) > cfg.max_words]
    if too_long:
        raise ValueError(f"commands longer than {cfg.max_words} words: {too_long[:3]}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    vocab = build_vocab(commands)
    index = {w: i for i, w in enumerate(vocab)}
    clips = np.stack([sample_frames(f, cfg.frames, cfg.frame_size) for f in frames_list])
    length = cfg.max_words + 1
    words_in = np.zeros((len(commands), length), np.int64)
    words_out = np.zeros((len(commands), length), np.int64)
    for i, c in enumerate(commands):
        ids = [index[w] for w in c.lower().split()]
        seq_in, seq_out = [index[BOS]] + ids, ids + [index[EOS]]
        words_in[i, :len(seq_in)] = seq_in
        words_out[i, :len(seq_out)] = seq_out
    model = _build_model(len(vocab), cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    ce = nn.CrossEntropyLoss(ignore_index=0)
    model.train()
    for step in range(steps):
        idx = rng.choice(len(commands), size=min(cfg.batch_size, len(commands)), replace=False)
        logits = model(_video_tensor(clips[idx]), torch.from_numpy(words_in[idx]))
        loss = ce(logits.flatten(0, 1), torch.from_numpy(words_out[idx]).flatten())
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        if progress is not None:
            progress(step, float(loss.detach()))
    trained = Video2Command(model.eval(), vocab, cfg)
    trained.save(out_path)
    return trained
