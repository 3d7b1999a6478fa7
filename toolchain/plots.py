"""PNG plots a user reads beside metrics.json: training curves and confusion matrices.

The training plot follows MATLAB's performance plot: train, validation and test loss per
epoch on a log scale, with the best validation epoch marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain.artifacts import write_with


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def training_curves(history: dict, best_epoch: int, loss_name: str, path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    epochs = history["epoch"]
    for name, colour in (("train", "tab:blue"), ("val", "tab:green"), ("test", "tab:red")):
        values = np.asarray(history[name], float)
        if len(values) and np.isfinite(values).any():
            ax.plot(epochs, values, color=colour, label={"val": "validation"}.get(name, name))
    if best_epoch and history["val"]:
        best = history["val"][best_epoch - 1]
        ax.plot([best_epoch], [best], "o", mfc="none", color="tab:green", ms=9)
        ax.axvline(best_epoch, ls=":", color="grey")
        ax.set_title(f"Best validation {loss_name} {best:.4g} at epoch {best_epoch}")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel(loss_name)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def confusion_matrix(confusion, classes: list[str], title: str, path: Path) -> None:
    plt = _pyplot()
    matrix = np.asarray(confusion)
    fig, ax = plt.subplots(figsize=(1.2 * len(classes) + 2.4, 1.1 * len(classes) + 1.8), dpi=100)
    ax.imshow(matrix, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, rotation=30, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    limit = matrix.max() if matrix.size else 0
    for (i, j), value in np.ndenumerate(matrix):
        ax.text(j, i, str(value), ha="center", va="center", color="white" if value > limit / 2 else "black")
    ax.set_title(title)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
