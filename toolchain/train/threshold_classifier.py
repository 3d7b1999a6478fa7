"""Seed 002's threshold classifier: per class and feature an interval, learned from examples.

Bounds (`fit`): for each class and integer feature, the interval [low, high] that holds the
class's training values between the `trim` and 1 - `trim` quantiles, widened by `margin` (a
fraction of the interval's width, at least one step) on each side (`bounds="quantile"`, the
paper's way). With `bounds="learned"` those are the start, and then each bound in turn moves
to the candidate value (the feature's training quantiles) that names the most training rows
right, for `passes` rounds; a move is kept only when it gains rows, so a few outlier rows (a
fragment of a fruit) cannot stretch an interval over other classes. Hue is an angle (degrees
0..359): its interval is taken on the circle, so red's runs through 0 as in the paper's
Table 2 ("0~15, 300~359"), written low > high.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HUE = "hue"
HUE_PERIOD = 360
RULES = ("priority", "nearest")
BOUNDS = ("quantile", "learned")
WEIGHT_SHIFT = 10              # weight = 2^10 / width: an interval's width is 1024 distance units
CANDIDATES = 48                # quantiles of a feature a learned bound may move to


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


def _linear(values: np.ndarray, trim: float, margin: float) -> tuple[int, int]:
    low, high = np.quantile(values, [trim, 1 - trim], method="inverted_cdf")
    widen = max(1, int(round(margin * (high - low))))
    return int(low) - widen, int(high) + widen


def _circular(hues: np.ndarray, trim: float, margin: float) -> tuple[int, int]:
    """The interval on the 0..359 circle, cut at the largest gap between the class's hues."""
    ordered = np.sort(np.asarray(hues, np.int64) % HUE_PERIOD)
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + HUE_PERIOD]))
    start = ordered[(int(np.argmax(gaps)) + 1) % len(ordered)]        # the first hue after the gap
    unrolled = (ordered - start) % HUE_PERIOD
    low, high = _linear(unrolled, trim, margin)
    if high - low >= HUE_PERIOD - 1:
        return 0, HUE_PERIOD - 1
    return int((low + start) % HUE_PERIOD), int((high + start) % HUE_PERIOD)


def fit(values: np.ndarray, labels: np.ndarray, classes: list[str], features: list[str], trim: float = 0.02,
        margin: float = 0.1, rule: str = "priority", bounds: str = "quantile", passes: int = 3,
        top: int | None = None) -> Intervals:
    """Intervals from training values (N, features) of integer features and labels 0..C-1.
    With `top` (the largest word of the hardware's bus) every bound is clamped to 0..top, so
    the intervals are the ones the hardware holds (values must be bus words then too)."""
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
    if top is not None:
        low, high = np.clip(low, 0, top), np.clip(high, 0, top)
    fitted = Intervals(list(classes), list(features), low, high, rule)
    return _learned(values, labels, fitted, passes) if bounds == "learned" else fitted


def _learned(values: np.ndarray, labels: np.ndarray, start: Intervals, passes: int) -> Intervals:
    """Coordinate ascent on the training rows named right: each bound in turn moves to the
    candidate that gains the most rows (of equal gains, the nearest to where it was)."""
    best = Intervals(start.classes, start.features, start.low.copy(), start.high.copy(), start.rule)
    right = int((predict(values, best) == labels).sum())
    candidates = [np.unique(np.quantile(values[:, j], np.linspace(0, 1, CANDIDATES), method="inverted_cdf")
                            .astype(np.int64)) for j in range(values.shape[1])]
    angle = best.wraps()
    for _ in range(passes):
        moved = False
        for c in range(len(best.classes)):
            for j in range(len(best.features)):
                for side in (best.low, best.high):
                    was = int(side[c, j])
                    gains = []
                    for value in candidates[j]:
                        # a plain interval stays one (low <= high); an angle's may run through 0
                        if not angle[j] and (value > best.high[c, j] if side is best.low else value < best.low[c, j]):
                            continue
                        side[c, j] = value
                        gains.append((int((predict(values, best) == labels).sum()), -abs(int(value) - was), value))
                    score, _, value = max(gains, default=(right, 0, was))
                    if score > right:
                        side[c, j], right, moved = value, score, True
                    else:
                        side[c, j] = was
        if not moved:
            break
    return best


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
