"""Tests of the AUM pictures (tsm_plots.py)."""

from __future__ import annotations

import numpy as np

from h2r_pipeline.video_understanding.actions.tsm_plots import (
    plot_confusion_matrix,
    plot_training_curve,
)


def test_plots_are_written_as_png(tmp_path):
    cm = np.array([[3, 1], [0, 4]])
    p1 = plot_confusion_matrix(cm, ["pick", "put_into"], tmp_path / "cm.png")
    hist = [{"epoch": 1, "train_loss": 2.0, "train_acc": 0.3, "val_top1": 0.2},
            {"epoch": 2, "train_loss": 1.0, "train_acc": 0.6, "val_top1": 0.5}]
    p2 = plot_training_curve(hist, tmp_path / "curve.png")
    for p in (p1, p2):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.png"))  # no temporary file left behind
