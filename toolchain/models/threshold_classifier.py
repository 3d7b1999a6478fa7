"""Seed 002's threshold classifier: per class and feature an interval, and how it decides.

Deciding (`predict`, what the hardware's comparators do), by `rule`:
- "priority" (the paper's figure): per class, the vote is the number of features whose value
  lies in the class's interval; the most votes win, and of equal votes the lowest class index
  (a priority encoder), so the order the kinds are listed in decides ties.
- "nearest": per class, how far the value lies outside each interval, in units of that
  interval's width: distance = sum_f outside[c, f] * weight[c, f], weight = max(1,
  round(2^WEIGHT_SHIFT / width)) (the weight ROM), outside = 0 inside, else the steps to the
  nearer bound (hue around the circle). The smallest distance wins (inside every interval is
  0), and of equal distances the kind whose name sorts first: the answer does not depend on
  the order of `classes`. The hardware compares key = distance * C + rank (rank: the name's
  place in sorted order), all different, and takes the smallest.
`table` prints the intervals in the paper's form (Tables 2 and 3).

The intervals are learned by `train/threshold_classifier.py`; the FPGA's integer graph of
this decision is `hw/fruit_classifier.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HUE = "hue"
HUE_PERIOD = 360
RULES = ("priority", "nearest")
WEIGHT_SHIFT = 10              # weight = 2^10 / width: an interval's width is 1024 distance units


@dataclass
class Intervals:
    classes: list[str]
    features: list[str]
    low: np.ndarray          # (classes, features) int64; for hue, low > high wraps through 0
    high: np.ndarray
    rule: str = "priority"

    def to_dict(self) -> dict:
        return {"classes": self.classes, "features": self.features, "rule": self.rule,
                "intervals": {c: {f: [int(self.low[i, j]), int(self.high[i, j])] for j, f in enumerate(self.features)}
                              for i, c in enumerate(self.classes)}}

    @classmethod
    def from_dict(cls, saved: dict) -> "Intervals":
        """The inverse of `to_dict` (KeyError, TypeError or ValueError when it is not one)."""
        classes, features = list(saved["classes"]), list(saved["features"])
        bounds = np.array([[saved["intervals"][c][f] for f in features] for c in classes], np.int64)
        if bounds.shape != (len(classes), len(features), 2):
            raise ValueError("each interval must be [low, high]")
        rule = saved.get("rule", "priority")
        if rule not in RULES:
            raise ValueError(f"rule {rule!r} is not one of {RULES}")
        return cls(classes, features, bounds[..., 0], bounds[..., 1], rule)

    def wraps(self) -> np.ndarray:
        """(features,) bool: the features that are angles (hue)."""
        return np.array([f == HUE for f in self.features])


def inside(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes, features) bool: each value within each class's interval (hue on the circle)."""
    v = np.asarray(values, np.int64)[:, None, :]
    low, high = intervals.low[None], intervals.high[None]
    plain = (v >= low) & (v <= high)
    wrapped = (v >= low) | (v <= high)            # low > high: the interval runs through 0
    return np.where(intervals.wraps()[None, None, :] & (low > high), wrapped, plain)


def votes(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes): how many features lie in each class's intervals."""
    return inside(values, intervals).sum(axis=2)


def widths(intervals: Intervals) -> np.ndarray:
    """(classes, features): the number of values each interval holds (hue around the circle; at least 1)."""
    span = intervals.high - intervals.low
    around = np.where(span < 0, span + HUE_PERIOD, span)
    return np.maximum(np.where(intervals.wraps()[None, :], around, span) + 1, 1)


def weights(intervals: Intervals) -> np.ndarray:
    """(classes, features) int64: the weight ROM, max(1, round(2^WEIGHT_SHIFT / width)) (halves up)."""
    w = widths(intervals)
    return np.maximum(((1 << WEIGHT_SHIFT) * 2 + w) // (2 * w), 1)


def outside(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes, features) int64: the steps from each value to its interval (0 inside; hue on the circle)."""
    v = np.asarray(values, np.int64)[:, None, :]
    low, high = intervals.low[None], intervals.high[None]
    plain = np.maximum(np.maximum(low - v, v - high), 0)
    # on the circle: the shorter way to either bound; a wrapping interval (low > high) holds v >= low or v <= high
    to_low, from_high = (low - v) % HUE_PERIOD, (v - high) % HUE_PERIOD
    circle = np.where(inside(values, intervals), 0, np.minimum(to_low, from_high))
    return np.where(intervals.wraps()[None, None, :], circle, plain)


def distances(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """(N, classes) int64: sum over features of outside * weight."""
    return (outside(values, intervals) * weights(intervals)[None]).sum(axis=2)


def ranks(classes: list[str]) -> np.ndarray:
    """(classes,) each kind's place when the names are sorted: the tie rule of "nearest"."""
    order = sorted(range(len(classes)), key=lambda i: classes[i])
    rank = np.zeros(len(classes), np.int64)
    rank[order] = np.arange(len(classes))
    return rank


def predict(values: np.ndarray, intervals: Intervals) -> np.ndarray:
    """Each row's class by the intervals' rule (see the module text)."""
    if intervals.rule == "nearest":
        keys = distances(values, intervals) * len(intervals.classes) + ranks(intervals.classes)[None]
        return np.argmin(keys, axis=1)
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
