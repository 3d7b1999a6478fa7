"""Learning seed 002's threshold classifier: per class and feature an interval from examples.

Bounds (`fit_intervals`): for each class and integer feature, the interval [low, high] that
holds the class's training values between the `trim` and 1 - `trim` quantiles, widened by `margin` (a
fraction of the interval's width, at least one step) on each side (`bounds="quantile"`, the
paper's way). With `bounds="learned"` those are the start, and then each bound in turn moves
to the candidate value (the feature's training quantiles) that names the most training rows
right, for `passes` rounds; a move is kept only when it gains rows, so a few outlier rows (a
fragment of a fruit) cannot stretch an interval over other classes. Hue is an angle (degrees
0..359): its interval is taken on the circle, so red's runs through 0 as in the paper's
Table 2 ("0~15, 300~359"), written low > high.

The intervals and the rules that decide with them are `models/threshold_classifier.py`.
"""

from __future__ import annotations

import numpy as np

from toolchain.models.threshold_classifier import HUE, HUE_PERIOD, Intervals, predict

BOUNDS = ("quantile", "learned")
CANDIDATES = 48                # quantiles of a feature a learned bound may move to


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


def fit_intervals(values: np.ndarray, labels: np.ndarray, classes: list[str], features: list[str], trim: float = 0.02,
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
