"""Detection figures (mAP, P/R/F1, average IoU) that eval and the bit-true verify stage both report.

A float model and its fixed-point twin are compared through these numbers, so each one is
defined to match a reference tool exactly rather than "roughly like" it:

* ``map50`` and the at-threshold figures are AlexeyAB Darknet's ``detector map``
  (``validate_detector_map`` in src/detector.c, default ``-points 0``, ``-iou_thresh 0.5``,
  ``-thresh 0.25``).
* ``map50_95`` and ``map50_coco`` are pycocotools' ``COCOeval`` for ``iouType="bbox"``,
  area range "all", maxDets=100 (``stats[0]`` and ``stats[1]``).

Inputs, per image: predictions (N, 6) ``[x1, y1, x2, y2, score, class]`` and truths (M, 5)
``[x1, y1, x2, y2, class]``, pixels, classes 0..num_classes-1. Truths are never crowd.

IoU (both styles): intersection over union of the rectangles, no "+1 pixel" on widths.
It is computed as pycocotools' C ``bbIou`` does, from ``x, y, w=x2-x1, h=y2-y1`` with the
right edge re-formed as ``x + w``, in float64, so it is bit-identical to pycocotools.
Darknet computes the same quantity in float32 from centre and size.

Darknet rules (``map50``, per-class ``ap50``, TP/FP/P/R/F1/avg IoU):

1. Only predictions with score > 0 take part (Darknet lists a class only when prob > 0).
2. Each prediction is assigned the truth of its own class and image with the highest IoU
   among those with IoU **> 0.5** (strictly greater; ties go to the first truth in row
   order). The assignment ignores whether that truth is already taken: there is no
   falling back to a second-best truth.
3. All predictions are ranked by descending score. Walking the ranking, a prediction is a
   TP when its assigned truth has not been claimed yet (it then claims it), otherwise FP.
   Darknet uses qsort, whose order among equal scores is unspecified; here ties keep
   image order, then row order (a stable sort).
4. Per class, after each of its ranked predictions: precision = TP/(TP+FP),
   recall = TP/GT (0 when the class has no truths). AP is Darknet's "area under curve"
   (VOC2010-2012 all-point): walking from the last rank back, AP += (r[k+1] - r[k]) *
   max(p[k:]), then AP += r[0] * max(p[0:]), summed in that order. A class without
   predictions has AP 0.
5. ``map50`` averages AP over **all** num_classes classes, as Darknet does: a class with no
   truths has recall 0 and so AP 0 and still counts in the mean. We keep that so the number
   equals what ``darknet detector map`` prints; ``classes_without_truths`` names the classes
   that pull it down, and ``map50_coco`` is the same idea without that penalty.
6. At the confidence threshold (default 0.25, compared with score **> threshold**): TP are
   the predictions above it that rule 3 calls TP, FP the others above it;
   precision = TP/(TP+FP), recall = TP/GT, F1 = 2PR/(P+R), FN = GT - TP, and
   average IoU = sum of the TPs' IoU / (TP+FP) (an FP counts as IoU 0, as in Darknet).
   Darknet walks an image's predictions in network output order; here in descending score,
   which is Darknet's order for a one-class model and makes the figures independent of row
   order. Undefined ratios (0/0) are None, where Darknet prints nan (and 0 for the
   average IoU).
7. Darknet gathers predictions at score > 0.005 after NMS 0.45; producing them that way is
   the caller's job (``models.yolo_postprocess``: ``DARKNET_MAP_SCORE_FLOOR``, ``DARKNET_NMS_IOU``).

COCO rules (``map50_95``, ``map50_coco``, per-class ``ap50_95``, ``ap50_coco``):

1. Per image and class, predictions are sorted by descending score (stable) and only the
   first 100 are kept (maxDets is per image *and* class).
2. For each of the 10 IoU thresholds t = linspace(.5, .95, 10), greedy matching per image
   and class: predictions in score order each take, among truths not yet taken, the one with
   the highest IoU **>= t**; ties go to the *last* truth in row order (pycocotools' loop).
3. Per class, kept predictions of all images are ranked by descending score (stable: image
   order, then the per-image order). TP/FP are cumulated; recall = TP/GT,
   precision = TP/(TP+FP+eps) with eps = np.spacing(1), made monotone from the right, and
   read at the 101 recall points linspace(0, 1, 101) by searchsorted(side="left"), 0 past
   the last recall reached. An unmatched prediction whose area w*h lies outside [0, 1e10]
   is ignored (neither TP nor FP); truths must lie inside that range.
4. A class without truths has no precision (pycocotools' -1) and is left out of every mean:
   ``map50_95`` is the mean over all (threshold, recall point, class-with-truths) entries,
   ``map50_coco`` the same at t = .5 only; the per-class COCO figures of such a class are
   None, and so are the two means when no class has truths (pycocotools returns -1 there).
   Means are taken in pycocotools' array order, so the results are bit-identical.

``evaluate`` also returns per-class PR curves (Darknet-style points, one per ranked
prediction) under the key "curves"; ``without_curves`` drops them for metrics.json.
"""

from __future__ import annotations

import numpy as np

DARKNET_IOU_THRESHOLD = 0.5
DARKNET_CONF_THRESHOLD = 0.25

# Built exactly as pycocotools' Params.setDetParams does: the matching compares IoUs with
# these very floats (linspace, not arange, whose points drift).
COCO_IOU_THRESHOLDS = np.linspace(.5, 0.95, int(np.round((0.95 - .5) / .05)) + 1, endpoint=True)
COCO_RECALL_POINTS = np.linspace(.0, 1.00, int(np.round((1.00 - .0) / .01)) + 1, endpoint=True)
COCO_MAX_DETECTIONS = 100
COCO_AREA_ALL = (0 ** 2, 1e5 ** 2)


# ----------------------------------------------------------------------------- inputs

class _Flat:
    """All images' predictions and truths in flat arrays, image-major, rows in input order."""

    def __init__(self, predictions, truths, num_classes: int):
        if len(predictions) != len(truths):
            raise ValueError(f"{len(predictions)} images of predictions but {len(truths)} of truths")
        self.num_images = len(truths)
        self.num_classes = int(num_classes)
        pred = _stack(predictions, 6)
        true = _stack(truths, 5)
        self.pred_image = _image_index(predictions, 6)
        self.true_image = _image_index(truths, 5)
        self.pred_xywh = _xywh(pred[:, :4])
        self.true_xywh = _xywh(true[:, :4])
        self.score = pred[:, 4]
        self.pred_class = _class_column(pred[:, 5], num_classes, "predictions")
        self.true_class = _class_column(true[:, 4], num_classes, "truths")
        self.pred_area = self.pred_xywh[:, 2] * self.pred_xywh[:, 3]
        _check_truth_boxes(self.true_xywh)
        self.truths_per_class = np.bincount(self.true_class, minlength=num_classes)


def _stack(per_image, width: int) -> np.ndarray:
    rows = [np.asarray(a, np.float64).reshape(-1, width) for a in per_image]
    return np.concatenate(rows) if rows else np.zeros((0, width))


def _image_index(per_image, width: int) -> np.ndarray:
    counts = [np.asarray(a).size // width for a in per_image]
    return np.repeat(np.arange(len(counts)), counts)


def _xywh(corners: np.ndarray) -> np.ndarray:
    return np.column_stack([corners[:, :2], corners[:, 2:] - corners[:, :2]])


def _class_column(column: np.ndarray, num_classes: int, what: str) -> np.ndarray:
    classes = column.astype(np.int64)
    if np.any(classes != column) or np.any((classes < 0) | (classes >= num_classes)):
        raise ValueError(f"{what}: class ids must be integers in 0..{num_classes - 1}")
    return classes


def _check_truth_boxes(xywh: np.ndarray) -> None:
    # pycocotools would silently turn such truths into "ignore" regions; here they are a
    # data error, which keeps the matching free of ignore cases.
    area = xywh[:, 2] * xywh[:, 3]
    bad = (xywh[:, 2] < 0) | (xywh[:, 3] < 0) | (area > COCO_AREA_ALL[1])
    if bad.any():
        raise ValueError(f"truths: {int(bad.sum())} boxes with x2 < x1, y2 < y1 or area > 1e10")


# ----------------------------------------------------------------------------- pairs

class _Pairs:
    """Every (prediction, truth) pair of the same image and class, with its IoU."""

    def __init__(self, flat: _Flat):
        pred_group = flat.pred_image * flat.num_classes + flat.pred_class
        true_group = flat.true_image * flat.num_classes + flat.true_class
        true_order = np.argsort(true_group, kind="stable")   # keeps row order in a group
        sorted_groups = true_group[true_order]
        first = np.searchsorted(sorted_groups, pred_group, "left")
        count = np.searchsorted(sorted_groups, pred_group, "right") - first
        self.pred = np.repeat(np.arange(len(pred_group)), count)
        offset = np.arange(len(self.pred)) - np.repeat(np.cumsum(count) - count, count)
        self.true = true_order[np.repeat(first, count) + offset]
        self.iou = _bbox_iou(flat.pred_xywh[self.pred], flat.true_xywh[self.true])

    def where(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.pred[keep], self.true[keep], self.iou[keep]


def _bbox_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise IoU of xywh boxes, operation for operation as pycocotools' C bbIou."""
    w = np.minimum(a[:, 2] + a[:, 0], b[:, 2] + b[:, 0]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3] + a[:, 1], b[:, 3] + b[:, 1]) - np.maximum(a[:, 1], b[:, 1])
    overlapping = (w > 0) & (h > 0)
    inter = w * h
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    iou = np.zeros(len(a))
    np.divide(inter, union, out=iou, where=overlapping)
    return iou


# ----------------------------------------------------------------------------- Darknet

def _darknet_assignment(flat: _Flat, pairs: _Pairs) -> tuple[np.ndarray, np.ndarray]:
    """Per prediction: its best truth with IoU > 0.5 (first on ties) or -1, and that IoU."""
    pred, true, iou = pairs.where(pairs.iou > DARKNET_IOU_THRESHOLD)
    order = np.lexsort((true, -iou, pred))
    pred, true, iou = pred[order], true[order], iou[order]
    first = np.r_[True, pred[1:] != pred[:-1]] if len(pred) else np.zeros(0, bool)
    truth_of = np.full(len(flat.score), -1, np.int64)
    truth_of[pred[first]] = true[first]
    iou_of = np.zeros(len(flat.score))
    iou_of[pred[first]] = iou[first]
    return truth_of, iou_of


def _darknet_ranking(flat: _Flat, truth_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predictions with score > 0 by descending score, and whether each is a TP."""
    listed = np.flatnonzero(flat.score > 0)
    ranked = listed[np.argsort(-flat.score[listed], kind="stable")]
    claims = truth_of[ranked]
    claiming = np.flatnonzero(claims >= 0)
    _, first_claim = np.unique(claims[claiming], return_index=True)
    is_tp = np.zeros(len(ranked), bool)
    is_tp[claiming[first_claim]] = True
    return ranked, is_tp


def darknet_average_precision(is_tp, num_truths: int) -> float:
    """AP of one class from its ranked TP flags, Darknet's `-points 0` (all-point) rule."""
    is_tp = np.asarray(is_tp, bool)
    if len(is_tp) == 0:
        return 0.0
    precision, recall = _darknet_pr(is_tp, num_truths)
    best_from_here = np.maximum.accumulate(precision[::-1])[::-1]
    backward_terms = ((recall[1:] - recall[:-1]) * best_from_here[:-1])[::-1]
    terms = np.append(backward_terms, recall[0] * best_from_here[0])
    # cumsum adds strictly left to right: Darknet's loop order, to the last bit.
    return float(np.cumsum(terms)[-1])


def _darknet_pr(is_tp: np.ndarray, num_truths: int) -> tuple[np.ndarray, np.ndarray]:
    tp = np.cumsum(is_tp)
    fp = np.cumsum(~is_tp)
    precision = tp / (tp + fp)
    recall = tp / num_truths if num_truths > 0 else np.zeros(len(tp))
    return precision, recall


def _ratio(numerator, denominator):
    return float(numerator / denominator) if denominator > 0 else None


def _f1(precision, recall):
    if precision is None or recall is None:
        return None
    return 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0


def _threshold_counts(tp, fp, iou_sum, truths) -> dict:
    precision, recall = _ratio(tp, tp + fp), _ratio(tp, truths)
    return {"tp": int(tp), "fp": int(fp), "fn": int(truths - tp), "precision": precision,
            "recall": recall, "f1": _f1(precision, recall), "avg_iou": _ratio(iou_sum, tp + fp)}


# ----------------------------------------------------------------------------- COCO

def _coco_kept(flat: _Flat) -> tuple[np.ndarray, np.ndarray]:
    """Predictions within the first 100 of their image and class by score, and their rank."""
    n = len(flat.score)
    group = flat.pred_image * flat.num_classes + flat.pred_class
    order = np.lexsort((np.arange(n), -flat.score, group))
    sorted_group = group[order]
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - np.searchsorted(sorted_group, sorted_group, "left")
    return rank < COCO_MAX_DETECTIONS, rank


def _coco_matches(flat: _Flat, pairs: _Pairs, kept: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """(thresholds, predictions) bool: matched by pycocotools' greedy rule at each threshold.

    Step k handles the k-th prediction of every image and class at once; those never share
    a truth, so each step is one vectorised pass.
    """
    thresholds = COCO_IOU_THRESHOLDS[:, None]
    taken = np.zeros((len(thresholds), len(flat.true_class)), bool)
    matched = np.zeros((len(thresholds), len(flat.score)), bool)
    pred, true, iou = pairs.where(kept[pairs.pred] & (pairs.iou >= COCO_IOU_THRESHOLDS[0]))
    # Within a prediction: ascending IoU then truth row, so the last eligible pair is the
    # highest IoU with ties to the last truth, as pycocotools' `>=` update loop picks.
    order = np.lexsort((true, iou, pred, rank[pred]))
    pred, true, iou = pred[order], true[order], iou[order]
    if not len(pred):
        return matched
    steps = np.flatnonzero(np.diff(rank[pred])) + 1
    for step in np.split(np.arange(len(pred)), steps):
        p, g, v = pred[step], true[step], iou[step]
        eligible = ~taken[:, g] & (v >= thresholds)
        starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]])
        last = np.maximum.reduceat(np.where(eligible, np.arange(1, len(p) + 1), 0), starts, axis=1)
        t, s = np.nonzero(last)
        chosen = last[t, s] - 1
        taken[t, g[chosen]] = True
        matched[t, p[chosen]] = True
    return matched


def _coco_precision(flat: _Flat, kept: np.ndarray, matched: np.ndarray) -> np.ndarray:
    """pycocotools' eval["precision"][:, :, :, area all, maxDets 100]: (T, R, K), -1 = no GT."""
    precision = -np.ones((len(COCO_IOU_THRESHOLDS), len(COCO_RECALL_POINTS), flat.num_classes))
    ranked = np.flatnonzero(kept)
    ranked = ranked[np.argsort(-flat.score[ranked], kind="stable")]
    ranked = ranked[np.argsort(flat.pred_class[ranked], kind="stable")]
    bounds = np.searchsorted(flat.pred_class[ranked], np.arange(flat.num_classes + 1))
    area = flat.pred_area
    out_of_range = (area < COCO_AREA_ALL[0]) | (area > COCO_AREA_ALL[1])
    for k in np.flatnonzero(flat.truths_per_class):
        preds = ranked[bounds[k]:bounds[k + 1]]
        tps = matched[:, preds]
        fps = ~tps & ~out_of_range[preds]
        precision[:, :, k] = _coco_precision_at_recall_points(tps, fps, flat.truths_per_class[k])
    return precision


def _coco_precision_at_recall_points(tps, fps, num_truths: int) -> np.ndarray:
    tp = np.cumsum(tps, axis=1).astype(float)
    fp = np.cumsum(fps, axis=1).astype(float)
    recall = tp / num_truths
    precision = tp / (fp + tp + np.spacing(1))
    envelope = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    out = np.zeros((len(tp), len(COCO_RECALL_POINTS)))
    for t in range(len(tp)):
        at = np.searchsorted(recall[t], COCO_RECALL_POINTS, side="left")
        reached = at < tp.shape[1]
        out[t, reached] = envelope[t, at[reached]]
    return out


def _coco_mean(precision: np.ndarray):
    present = precision[precision > -1]
    return float(np.mean(present)) if len(present) else None


# ----------------------------------------------------------------------------- report

def evaluate(predictions, truths, num_classes: int, class_names: list[str] | None = None,
             conf_threshold: float = DARKNET_CONF_THRESHOLD) -> dict:
    """Darknet- and COCO-style detection figures; see the module docstring for the rules.

    predictions: per image (N, 6) [x1, y1, x2, y2, score, class]; truths: per image
    (M, 5) [x1, y1, x2, y2, class]; pixels. Returns a dict whose "curves" entry holds
    NumPy arrays; everything else is JSON-ready (``without_curves`` drops the curves).
    """
    names = list(class_names) if class_names is not None else [str(k) for k in range(num_classes)]
    if len(names) != num_classes or len(set(names)) != len(names):
        raise ValueError(f"need {num_classes} distinct class names, got {names}")
    flat = _Flat(predictions, truths, num_classes)
    pairs = _Pairs(flat)
    truth_of, iou_of = _darknet_assignment(flat, pairs)
    ranked, is_tp = _darknet_ranking(flat, truth_of)
    kept, rank = _coco_kept(flat)
    precision = _coco_precision(flat, kept, _coco_matches(flat, pairs, kept, rank))

    above = flat.score[ranked] > conf_threshold
    ranked_class = flat.pred_class[ranked]
    per_class, curves, ap50 = {}, {}, []
    for k, name in enumerate(names):
        mine = ranked_class == k
        truths_k = int(flat.truths_per_class[k])
        ap50.append(darknet_average_precision(is_tp[mine], truths_k))
        curves[name] = _darknet_curve(flat.score[ranked[mine]], is_tp[mine], truths_k)
        counts = _counts_above(is_tp[mine], above[mine], iou_of[ranked[mine]], truths_k)
        has_truths = truths_k > 0
        per_class[name] = {
            "index": k, "truths": truths_k, "ap50": ap50[-1],
            "ap50_95": _coco_mean(precision[:, :, k]) if has_truths else None,
            "ap50_coco": _coco_mean(precision[:1, :, k]) if has_truths else None,
            **counts,
        }
    overall = _counts_above(is_tp, above, iou_of[ranked], len(flat.true_class))
    return {
        "map50": float(np.mean(ap50)) if ap50 else 0.0,
        "map50_95": _coco_mean(precision),
        "map50_coco": _coco_mean(precision[:1]),
        "conf_threshold": float(conf_threshold),
        **overall,
        "images": flat.num_images,
        "truths": int(len(flat.true_class)),
        "predictions": int(len(flat.score)),
        "classes_without_truths": [n for n, c in zip(names, flat.truths_per_class) if c == 0],
        "per_class": per_class,
        "curves": curves,
    }


def _counts_above(is_tp, above, iou, truths) -> dict:
    tp_above = is_tp & above
    return _threshold_counts(tp_above.sum(), (~is_tp & above).sum(), iou[tp_above].sum(), truths)


def _darknet_curve(scores, is_tp, num_truths) -> dict:
    precision, recall = _darknet_pr(is_tp, num_truths)
    return {"score": scores, "precision": precision, "recall": recall}


def without_curves(report: dict) -> dict:
    """The report minus its PR-curve arrays: what goes into metrics.json."""
    return {key: value for key, value in report.items() if key != "curves"}

