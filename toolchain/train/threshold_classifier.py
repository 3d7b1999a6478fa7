"""Seed 002's threshold classifier: per class and feature an interval, learned from examples.

Training (`fit`): for each class and integer feature, the interval [low, high] that holds
the class's training values between the `trim` and 1 - `trim` quantiles, widened by
`margin` (a fraction of the interval's width, at least one step) on each side. Hue is an
angle (degrees 0..359): its interval is taken on the circle, so red's runs through 0 as in
the paper's Table 2 ("0~15, 300~359"), written low > high.

Deciding (`predict`, what the hardware's comparators do): per class, the vote is the number
of features whose value lies in the class's interval; the class with the most votes wins,
and of equal votes the lowest class index (a priority encoder). So a sample inside no
class's intervals still gets the class it fits best, and one inside several the first of
them: the rule the paper leaves unsaid, written down. `table` prints the intervals in the
paper's form (Tables 2 and 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HUE = "hue"


@dataclass
class Intervals:
    classes: list[str]
    features: list[str]
    low: np.ndarray          # (classes, features) int64; for hue, low > high wraps through 0
    high: np.ndarray

    def to_dict(self) -> dict:
        return {"classes": self.classes, "features": self.features,
                "intervals": {c: {f: [int(self.low[i, j]), int(self.high[i, j])] for j, f in enumerate(self.features)}
                              for i, c in enumerate(self.classes)}}

    @classmethod
    def from_dict(cls, saved: dict) -> "Intervals":
        """The inverse of `to_dict` (KeyError, TypeError or ValueError when it is not one)."""
        classes, features = list(saved["classes"]), list(saved["features"])
        bounds = np.array([[saved["intervals"][c][f] for f in features] for c in classes], np.int64)
        if bounds.shape != (len(classes), len(features), 2):
            raise ValueError("each interval must be [low, high]")
        return cls(classes, features, bounds[..., 0], bounds[..., 1])


def _linear(values: np.ndarray, trim: float, margin: float) -> tuple[int, int]:
    low, high = np.quantile(values, [trim, 1 - trim], method="inverted_cdf")
    widen = max(1, int(round(margin * (high - low))))
    return int(low) - widen, int(high) + widen


def _circular(hues: np.ndarray, trim: float, margin: float) -> tuple[int, int]:
    """The interval on the 0..359 circle, cut at the largest gap between the class's hues."""
    ordered = np.sort(np.asarray(hues, np.int64) % 360)
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 360]))
    start = ordered[(int(np.argmax(gaps)) + 1) % len(ordered)]        # the first hue after the gap
    unrolled = (ordered - start) % 360
    low, high = _linear(unrolled, trim, margin)
    if high - low >= 359:
        return 0, 359
    return int((low + start) % 360), int((high + start) % 360)


def fit(values: np.ndarray, labels: np.ndarray, classes: list[str], features: list[str], trim: float = 0.02,
        margin: float = 0.1) -> Intervals:
    """Intervals from training values (N, features) of integer features and labels 0..C-1."""
    values, labels = np.asarray(values, np.int64), np.asarray(labels)
    low = np.zeros((len(classes), len(features)), np.int64)
    high = np.zeros_like(low)
    for i, name in enumerate(classes):
        mine = values[labels == i]
        if not len(mine):
            raise ValueError(f"class {name} has no training sample")
        for j, feature in enumerate(features):
            fit_one = _circular if feature == HUE else _linear
            low[i, j], high[i, j] = fit_one(mine[:, j], trim, margin)
    return Intervals(list(classes), list(features), low, high)


def inside(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes, features) bool: each value within each class's interval (hue on the circle)."""
    v = np.asarray(values, np.int64)[:, None, :]
    low, high = intervals.low[None], intervals.high[None]
    plain = (v >= low) & (v <= high)
    wrapped = (v >= low) | (v <= high)            # low > high: the interval runs through 0
    hue = np.array([f == HUE for f in intervals.features])[None, None, :]
    return np.where(hue & (low > high), wrapped, plain)


def votes(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes): how many features lie in each class's intervals."""
    return inside(values, intervals).sum(axis=2)


def predict(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """The class with the most votes; of equal votes the lowest index (argmax takes the first)."""
    return np.argmax(votes(values, intervals), axis=1)


def table(intervals: Intervals, scale: dict[str, float] | None = None) -> list[str]:
    """The intervals as the paper's tables print them: one line per class, `low~high` per
    feature (a wrapping hue as `0~high, low~359`), values divided by `scale[feature]` (then to
    3 decimals, as the paper prints them)."""
    scale = scale or {}
    header = f"{'class':<14}" + " ".join(f"{f:>16}" for f in intervals.features)
    lines = [header]
    for i, name in enumerate(intervals.classes):
        cells = []
        for j, feature in enumerate(intervals.features):
            lo, hi = intervals.low[i, j], intervals.high[i, j]
            s = scale.get(feature, 1)
            text = (f"0~{hi}, {lo}~359" if feature == HUE and lo > hi else
                    f"{lo / s:.3f}~{hi / s:.3f}" if s != 1 else f"{lo}~{hi}")
            cells.append(f"{text:>16}")
        lines.append(f"{name:<14}" + " ".join(cells))
    return lines
