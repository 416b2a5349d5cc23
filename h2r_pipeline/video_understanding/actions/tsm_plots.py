"""Pictures of the Action Understanding Module: Table 3's confusion matrix and the training curve.

Each PNG is written atomically (``storage.atomic``), so an asset page never shows half a plot.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from h2r_pipeline.storage.atomic import atomic_write_with


def plot_confusion_matrix(cm: np.ndarray, class_names: Sequence[str], path: str | Path) -> Path:
    """Save the confusion matrix as a PNG (rows true, columns predicted, row-normalised colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cm = np.asarray(cm)
    rates = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    # 3.6 x 3.6 inches at 100 dpi: the whole matrix fits the ~360 px an asset page shows
    fig, ax = plt.subplots(figsize=(3.6, 3.6))
    ax.imshow(rates, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(class_names)), class_names, rotation=45, ha="right", fontsize=6)
    ax.set_yticks(range(len(class_names)), class_names, fontsize=6)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            if cm[i, j]:
                ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=6,
                        color="white" if rates[i, j] > 0.5 else "black")
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title("Action confusion matrix")
    fig.tight_layout()
    return _save_figure(fig, Path(path))


def plot_training_curve(history: Sequence[dict], path: str | Path) -> Path:
    """Save training loss and train / validation top-1 per epoch as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(2, 1, figsize=(3.6, 4.4))  # stacked: fits the ~360 px shown
    a.plot(epochs, [h["train_loss"] for h in history], marker="o")
    a.set_xlabel("epoch")
    a.set_ylabel("training loss")
    b.plot(epochs, [h["train_acc"] for h in history], marker="o", label="train")
    b.plot(epochs, [h["val_top1"] for h in history], marker="o", label="validation")
    b.set_xlabel("epoch")
    b.set_ylabel("top-1")
    b.set_ylim(0, 1)
    b.legend()
    fig.tight_layout()
    return _save_figure(fig, Path(path))


def _save_figure(fig, path: Path) -> Path:
    """Save a figure as a PNG atomically and close it (also when saving fails)."""
    import matplotlib.pyplot as plt

    try:
        return atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    finally:
        plt.close(fig)
