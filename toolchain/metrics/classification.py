"""Classification figures: accuracy, per-class success rate (seed 000's Table I), confusion.

Predictions are class indices, or -1 where the pre-processing found no object (a miss).
A miss counts against accuracy: the deployed system gave no answer for that image.
"""

from __future__ import annotations

import numpy as np

MISS = -1


def classification_report(labels, predictions, classes: list[str]) -> dict:
    labels = np.asarray(labels, np.int64)
    predictions = np.asarray(predictions, np.int64)
    n = len(classes)
    confusion = np.zeros((n, n), np.int64)
    hit = predictions != MISS
    np.add.at(confusion, (labels[hit], predictions[hit]), 1)
    misses = np.bincount(labels[~hit], minlength=n)
    totals = np.bincount(labels, minlength=n)
    correct = np.diag(confusion)
    return {
        "accuracy": float(correct.sum() / max(len(labels), 1)),
        "count": int(len(labels)),
        "correct": int(correct.sum()),
        "misses": int((~hit).sum()),
        "per_class": {name: {"accuracy": float(correct[i] / totals[i]) if totals[i] else None,
                             "count": int(totals[i]), "misses": int(misses[i])}
                      for i, name in enumerate(classes)},
        "classes": list(classes),
        "confusion": confusion.tolist(),   # rows: true class, columns: predicted class
    }
