"""Plots a user reads beside metrics.json: training curves, confusion matrices, detections.

The MLP's training plot follows MATLAB's performance plot: train, validation and test loss
per epoch on a log scale, with the best validation epoch marked. The detector's shows its
loss terms per epoch and the validation mAP where it was measured; `qat_curves` the
fine-tuning in the deployed arithmetic (loss, and the deployed validation figure);
`word_lengths` the bits the word-length search chose per layer; `pr_curves` its
precision-recall curves per class; `detection_examples` draws test images with their
labelled and predicted boxes; `fixed_point_profile` a quantized detector's values per layer
against the ranges of their formats.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain.artifacts import write_with
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, read_image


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


def qat_curves(history: dict, best_epoch: int, figure: str, path: Path) -> None:
    """Quantization-aware fine-tuning per epoch: the training loss on the deployed words, and the
    deployed graph's validation figure, epoch 0 being the quantize stage's graph, the kept one marked."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    trained = [(e, v) for e, v in zip(history["epoch"], history["loss"]) if v is not None]
    if trained:
        ax.plot(*zip(*trained), color="tab:blue", label="training loss")
        ax.set_yscale("log")
    ax.set_xlabel("epoch (0: post-training quantization)")
    ax.set_ylabel("training loss")
    ax.grid(True, which="both", alpha=0.3)
    twin = ax.twinx()
    twin.plot(history["epoch"], history["val"], "o-", color="tab:green", label=f"validation {figure}")
    twin.plot([best_epoch], [history["val"][best_epoch]], "o", mfc="none", color="black", ms=10)
    twin.set_ylabel(f"validation {figure} (deployed)")
    twin.set_title(f"kept: epoch {best_epoch}, validation {figure} {history['val'][best_epoch]:.4f}")
    for axis, where in ((ax, "upper left"), (twin, "lower right")):
        if axis.get_legend_handles_labels()[0]:
            axis.legend(loc=where)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def word_lengths(rows: list[dict], budget: float, path: Path) -> None:
    """The word-length search's choice per conv layer: weight and feature-map bits before (the
    recipe's cascade, pale) and after."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.4, 0.55 * len(rows) + 2), 4.2), dpi=100)
    x = np.arange(len(rows))
    for offset, key, colour, label in ((-0.2, "weight_bits", "tab:blue", "weights"),
                                       (0.2, "activation_bits", "tab:orange", "feature map")):
        ax.bar(x + offset, [r["before"][key] for r in rows], 0.38, color=colour, alpha=0.25,
               label=f"{label}, before")
        ax.bar(x + offset, [r["after"][key] for r in rows], 0.38, color=colour, label=f"{label}, chosen")
    ax.set_xticks(x, [r["layer"] for r in rows], rotation=45, ha="right")
    ax.set_ylabel("word length, bits")
    ax.set_title(f"word-length search, budget {budget:g} of val mAP@0.5")
    ax.legend(fontsize=8, loc="upper left", ncol=2)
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


def detector_losses(history: dict, path: Path) -> None:
    """Loss terms per epoch (box, objectness, class, total), with validation mAP when measured."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    epochs = history["epoch"]
    for name in ("loss", "box", "obj", "cls"):
        values = np.asarray(history.get(name, []), float)
        if len(values):
            ax.plot(epochs[:len(values)], values, label={"loss": "total"}.get(name, name))
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss per image")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left")
    measured = [(e, m) for e, m in zip(epochs, history.get("val_map50", [])) if m is not None]
    if measured:
        twin = ax.twinx()
        twin.plot(*zip(*measured), "o-", color="black", label="val mAP@0.5")
        twin.set_ylim(0, 1)
        twin.set_ylabel("val mAP@0.5")
        twin.legend(loc="upper right")
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def detection_examples(samples, predictions, truths, names: list[str], path: Path, threshold: float = 0.25,
                       max_pixels: int = DEFAULT_MAX_PIXELS) -> None:
    """A JPEG grid of images with their labelled boxes (green) and predictions above `threshold`
    (red, with class and score); an image that does not decode or has more than `max_pixels`
    pixels is left out."""
    import cv2

    tiles = []
    for sample, found, truth in zip(samples, predictions, truths):
        image, _ = read_image(sample.image, max_pixels)
        if image is None:
            continue
        for x1, y1, x2, y2, _ in truth:
            cv2.rectangle(image, (int(x1), int(y1)), (int(x2), int(y2)), (0, 200, 0), 1)
        for x1, y1, x2, y2, score, cls in found[found[:, 4] >= threshold]:
            cv2.rectangle(image, (int(x1), int(y1)), (int(x2), int(y2)), (0, 0, 255), 1)
            cv2.putText(image, f"{names[int(cls)]} {score:.2f}", (int(x1), max(int(y1) - 3, 8)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 255), 1, cv2.LINE_AA)
        tiles.append(cv2.resize(image, (320, int(320 * image.shape[0] / image.shape[1]))))
    _write_grid(tiles, path)


def _write_grid(tiles: list, path: Path) -> None:
    """BGR tiles as one JPEG, 4 a row (shorter tiles padded below, the last row with black);
    nothing written for no tile."""
    import cv2

    if not tiles:
        return
    height = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, height - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in tiles]
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)])
    ok, data = cv2.imencode(".jpg", grid, [cv2.IMWRITE_JPEG_QUALITY, 90])
    write_with(path, lambda tmp: Path(tmp).write_bytes(data.tobytes()))


def augmented_batch(images, labels, path: Path) -> None:
    """A JPEG grid (4 a row) of augmented training images (RGB uint8, network size) with their
    boxes (YOLO labels [class, cx, cy, w, h] normalised), as the network sees them."""
    import cv2

    tiles = []
    for image, boxes in zip(images, labels):
        tile = np.ascontiguousarray(image[:, :, ::-1])
        height, width = tile.shape[:2]
        for _, cx, cy, w, h in boxes:
            x1, y1 = int((cx - w / 2) * width), int((cy - h / 2) * height)
            x2, y2 = int((cx + w / 2) * width), int((cy + h / 2) * height)
            cv2.rectangle(tile, (x1, y1), (x2, y2), (0, 200, 0), 1)
        tiles.append(tile)
    _write_grid(tiles, path)


def pr_curves(report: dict, path: Path, title: str | None = None) -> None:
    """PNG of each class's precision-recall curve (Darknet points) from a `metrics.detection.evaluate`
    report, AP50 in the legend."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=100)
    for name, curve in report["curves"].items():
        if report["per_class"][name]["truths"] and len(curve["recall"]):
            ax.plot(curve["recall"], curve["precision"], lw=1.2,
                    label=f"{name} AP50 {report['per_class'][name]['ap50']:.3f}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"mAP@0.5 {report['map50']:.3f} (Darknet)")
    if ax.get_legend_handles_labels()[0] and len(report["curves"]) <= 20:
        ax.legend(loc="lower left", fontsize="small")
    fig.tight_layout()
    try:
        write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)


def prune_thresholds(layers: dict, rule: str, path: Path) -> None:
    """|a| of every channel per batch-normalized conv (log scale) against the rule's |a| threshold.

    `layers` is `compress.bn_prune.prune`'s report["layers"]; kept channels are dark, removed
    ones light; the gamma rule's threshold is on |gamma|, so no |a| line is drawn for it.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(layers) + 2), 4.0), dpi=100)
    for x, (index, layer) in enumerate(sorted(layers.items())):
        a = np.maximum(np.asarray(layer["abs_a"]), 1e-12)
        kept = np.zeros(a.size, bool)
        kept[layer["kept"]] = True
        jitter = np.linspace(-0.25, 0.25, a.size) if a.size > 1 else np.zeros(1)
        ax.scatter(x + jitter[kept], a[kept], s=4, color="tab:blue")
        ax.scatter(x + jitter[~kept], a[~kept], s=4, color="tab:orange")
        if "a" in layer["thresholds"]:
            ax.hlines(layer["thresholds"]["a"], x - 0.4, x + 0.4, color="black", linewidth=1)
    ax.set_yscale("log")
    ax.set_xticks(range(len(layers)), [str(i) for i in sorted(layers)])
    ax.set_xlabel("conv layer")
    ax.set_ylabel("|a| = |gamma| / sqrt(var + eps)")
    ax.set_title(f"{rule} rule: kept (blue), removed (orange); line: |a| threshold", fontsize=10)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def channels_per_layer(layers: dict, path: Path) -> None:
    """Channels of every batch-normalized conv before and after pruning (seed 001's Table 3)."""
    plt = _pyplot()
    order = sorted(layers)
    x = np.arange(len(order))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(order) + 2), 3.6), dpi=100)
    ax.bar(x - 0.2, [layers[i]["before"] for i in order], 0.4, label="before")
    ax.bar(x + 0.2, [layers[i]["after"] for i in order], 0.4, label="after")
    ax.set_xticks(x, [str(i) for i in order])
    ax.set_xlabel("conv layer")
    ax.set_ylabel("channels")
    ax.legend()
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def fixed_point_profile(rows: list[dict], path: Path) -> None:
    """Per layer, the histogram of the float model's |values| (log2) against the range of the
    format chosen for it: its step (2^-exp) and its largest value, so a user sees what is
    rounded away below and what saturates above.

    `rows`: {"layer", "format", "log2_abs" (the values' log2 |x|, zeros left out), "step", "largest"}.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(rows) + 2), 4.5), dpi=100)
    for x, row in enumerate(rows):
        values = np.asarray(row["log2_abs"], np.float64)
        if values.size:
            counts, edges = np.histogram(values, bins=48)
            widths = 0.8 * counts / max(counts.max(), 1)
            centres = (edges[:-1] + edges[1:]) / 2
            ax.barh(centres, widths, height=edges[1] - edges[0], left=x - 0.4, color="tab:blue", alpha=0.6)
        ax.hlines([np.log2(row["step"]), np.log2(row["largest"])], x - 0.45, x + 0.45, color=["tab:orange", "tab:red"],
                  linewidth=1.5)
    ax.set_xticks(range(len(rows)), [f"{row['layer']}\n{row['format']}" for row in rows], fontsize=7)
    ax.set_ylabel("log2 |value| of the float model")
    ax.set_title("values per layer (blue) against the format: step (orange), largest value (red)", fontsize=10)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
