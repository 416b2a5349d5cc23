"""Speed of the Action Understanding Module's network on the CPU.

1. TSM / TSN forward time with the same backbone (ResNet-50, 8 x 224 px, batch 1): the two models
   are timed alternately in one run, so machine load hits both alike; the ratio of medians is the
   cost of the temporal shift (goal <= 1.05: TSM's shift is "zero FLOPs", only memory moves).
2. Clips per second of inference for the ``quick`` (ResNet-18, 8 x 112 px) and ``paper``
   (ResNet-50, 8 x 224 px) models, and of training steps for ``quick``.

Run: ``.venv/bin/python benchmarks/tsm_speed.py [--rounds 10] [--threads 2]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from h2r_pipeline.video_understanding.actions.tsm import make_tsm


def _forward_seconds(model: torch.nn.Module, x: torch.Tensor) -> float:
    t = time.perf_counter()
    with torch.no_grad():
        model(x)
    return time.perf_counter() - t


def shift_overhead(rounds: int, channels_last: bool) -> dict[str, float]:
    """Median forward seconds of TSM and TSN (ResNet-50, 8 x 224, batch 1), timed alternately."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    torch.manual_seed(0)
    tsm = make_tsm("resnet50", 10, 8, shift=True).eval().to(memory_format=fmt)
    tsn = make_tsm("resnet50", 10, 8, shift=False).eval().to(memory_format=fmt)
    x = torch.randn(8, 3, 224, 224).contiguous(memory_format=fmt)
    for m in (tsm, tsn):  # warm-up
        _forward_seconds(m, x)
    times: dict[str, list[float]] = {"tsm": [], "tsn": []}
    for i in range(rounds):
        order = (("tsm", tsm), ("tsn", tsn)) if i % 2 == 0 else (("tsn", tsn), ("tsm", tsm))
        for name, model in order:
            times[name].append(_forward_seconds(model, x))
    tsm_s, tsn_s = statistics.median(times["tsm"]), statistics.median(times["tsn"])
    return {"tsm_s": tsm_s, "tsn_s": tsn_s, "ratio": tsm_s / tsn_s}


def clips_per_second(backbone: str, size: int, batch: int, rounds: int, train: bool) -> float:
    """Clips (8 frames each) per second, forward only or a full SGD step."""
    torch.manual_seed(0)
    fmt = torch.channels_last
    model = make_tsm(backbone, 10, 8).to(memory_format=fmt)
    x = torch.randn(batch * 8, 3, size, size).contiguous(memory_format=fmt)
    y = torch.zeros(batch, dtype=torch.long)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    model.train(train)

    def step() -> float:
        t = time.perf_counter()
        if train:
            loss = torch.nn.functional.cross_entropy(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
        else:
            with torch.no_grad():
                model(x)
        return time.perf_counter() - t

    step()
    return batch / statistics.median(step() for _ in range(rounds))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for cl in (True, False):
        r = shift_overhead(args.rounds, channels_last=cl)
        print(f"TSM / TSN forward, ResNet-50, 8 x 224 px, batch 1, "
              f"{'channels-last' if cl else 'contiguous'}: TSM {r['tsm_s'] * 1e3:.0f} ms, "
              f"TSN {r['tsn_s'] * 1e3:.0f} ms, ratio {r['ratio']:.3f} (goal <= 1.05)")
    rows = [("quick  ResNet-18 8 x 112 inference, batch 8", "resnet18", 112, 8, False),
            ("quick  ResNet-18 8 x 112 training,  batch 16", "resnet18", 112, 16, True),
            ("paper  ResNet-50 8 x 224 inference, batch 1", "resnet50", 224, 1, False)]
    for label, backbone, size, batch, train in rows:
        rate = clips_per_second(backbone, size, batch, max(3, args.rounds // 2), train)
        print(f"{label}: {rate:.2f} clips/s")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
