"""Detection metrics against pycocotools (COCO figures), a plain transliteration of
Darknet's validate_detector_map (Darknet figures), hand-worked cases, and a greedy NMS."""

import contextlib
import io
import json

import numpy as np
import pytest

from toolchain import artifacts
from toolchain.metrics.detection import darknet_average_precision, evaluate, without_curves
from toolchain.models.yolo_postprocess import nms
from toolchain.plots import pr_curves


def _case(seed, integer=False, tied_scores=False, num_images=14, num_classes=5):
    """Random but realistic: jittered copies of truths (duplicates, low IoU), clutter,
    every 4th image without truths, class K-2 never predicted, class K-1 never true,
    and for odd seeds one image with over 100 predictions of one class (COCO's maxDets)."""
    rng = np.random.default_rng(seed)
    predictions, truths = [], []
    for image in range(num_images):
        count = 0 if image % 4 == 0 else rng.integers(1, 7)
        xy = rng.uniform(0, 300, (count, 2))
        truth = np.column_stack([xy, xy + rng.uniform(8, 120, (count, 2)),
                                 rng.integers(0, num_classes - 1, count)])
        rows = [_jittered(rng, t, rng.integers(0, 4)) for t in truth]
        rows.append(_clutter(rng, rng.integers(0, 5), num_classes))
        if image == 1 and seed % 2:
            rows.append(_jittered(rng, np.r_[truth[0, :4], 0.0], 130, spread=0.6))
        pred = np.concatenate(rows)
        pred = pred[pred[:, 5] != num_classes - 2]
        if integer:
            truth[:, :4], pred[:, :4] = np.round(truth[:, :4]), np.round(pred[:, :4])
        if tied_scores:
            pred[:, 4] = np.round(pred[:, 4], 1)
        predictions.append(pred)
        truths.append(truth)
    return predictions, truths, num_classes


def _jittered(rng, truth, copies, spread=None):
    size = truth[2:4] - truth[:2]
    scale = rng.uniform(0.02, 0.4, (copies, 1)) if spread is None else spread * rng.random((copies, 1))
    corners = truth[:4] + rng.normal(0, 1, (copies, 4)) * scale * np.r_[size, size]
    corners = np.column_stack([np.minimum(corners[:, :2], corners[:, 2:]),
                               np.maximum(corners[:, :2], corners[:, 2:])])
    return np.column_stack([corners, rng.uniform(0.01, 1, copies), np.full(copies, truth[4])])


def _clutter(rng, count, num_classes):
    xy = rng.uniform(0, 350, (count, 2))
    return np.column_stack([xy, xy + rng.uniform(4, 80, (count, 2)), rng.uniform(0.01, 0.9, count),
                            rng.integers(0, num_classes, count)])


def _pycocotools(predictions, truths, num_classes):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    def bbox(row):
        x1, y1, x2, y2 = (float(v) for v in row[:4])
        return [x1, y1, x2 - x1, y2 - y1]

    annotations = [{"id": 0, "image_id": i + 1, "category_id": int(row[4]) + 1, "bbox": bbox(row),
                    "area": bbox(row)[2] * bbox(row)[3], "iscrowd": 0}
                   for i, truth in enumerate(truths) for row in truth]
    for number, annotation in enumerate(annotations, 1):
        annotation["id"] = number
    results = [{"image_id": i + 1, "category_id": int(row[5]) + 1, "bbox": bbox(row), "score": float(row[4])}
               for i, pred in enumerate(predictions) for row in pred]
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = {"images": [{"id": i + 1} for i in range(len(truths))], "annotations": annotations,
                        "categories": [{"id": k + 1, "name": str(k)} for k in range(num_classes)]}
        coco.createIndex()
        evaluator = COCOeval(coco, coco.loadRes(results), "bbox")
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return evaluator.stats, evaluator.eval["precision"][:, :, :, 0, 2]


CASES = [(0, False, False), (1, True, False), (2, False, True), (3, True, True), (4, False, False),
         (5, True, True)]


@pytest.mark.parametrize("seed,integer,tied_scores", CASES)
def test_coco_figures_equal_pycocotools(seed, integer, tied_scores):
    predictions, truths, k = _case(seed, integer, tied_scores)
    report = evaluate(predictions, truths, k)
    stats, precision = _pycocotools(predictions, truths, k)
    assert report["map50_95"] == stats[0]
    assert report["map50_coco"] == stats[1]
    for c in range(k):
        has_truths = (precision[:, :, c] > -1).all()
        expected = float(np.mean(precision[:, :, c])) if has_truths else None
        assert report["per_class"][str(c)]["ap50_95"] == expected
    assert report["per_class"][str(k - 1)]["ap50_95"] is None


def test_coco_figures_equal_pycocotools_on_many_images():
    predictions, truths, k = _case(11, num_images=150, num_classes=7)
    report = evaluate(predictions, truths, k)
    stats, _ = _pycocotools(predictions, truths, k)
    assert (report["map50_95"], report["map50_coco"]) == (stats[0], stats[1])


# ------------------------------------------------------------------ Darknet, literal reference

def _darknet_iou(a, b):
    """box_iou of src/box.c, on centre/size boxes (in float64 here)."""
    def centre(r):
        return (r[0] + r[2]) / 2, (r[1] + r[3]) / 2, r[2] - r[0], r[3] - r[1]

    def overlap(x1, w1, x2, w2):
        return min(x1 + w1 / 2, x2 + w2 / 2) - max(x1 - w1 / 2, x2 - w2 / 2)

    (ax, ay, aw, ah), (bx, by, bw, bh) = centre(a), centre(b)
    w, h = overlap(ax, aw, bx, bw), overlap(ay, ah, by, bh)
    inter = 0.0 if w < 0 or h < 0 else w * h
    union = aw * ah + bw * bh - inter
    return 0.0 if inter == 0 or union == 0 else inter / union


def _darknet_reference(predictions, truths, classes, thresh=0.25, iou_thresh=0.5):
    """validate_detector_map's loops, statement by statement (images' rows by score)."""
    detections, truth_classes_count, unique_truth_count = [], [0] * classes, 0
    tp_for_thresh = fp_for_thresh = 0
    avg_iou = 0.0
    for pred, truth in zip(predictions, truths):
        for row in truth:
            truth_classes_count[int(row[4])] += 1
        checkpoint = len(detections)
        for det in pred[np.argsort(-pred[:, 4], kind="stable")]:
            prob, class_id = det[4], int(det[5])
            if not prob > 0:
                continue
            truth_index, max_iou = -1, 0.0
            for j, row in enumerate(truth):
                current_iou = _darknet_iou(det, row)
                if current_iou > iou_thresh and class_id == int(row[4]) and current_iou > max_iou:
                    max_iou, truth_index = current_iou, unique_truth_count + j
            detections.append((prob, class_id, truth_index))
            if prob > thresh:
                found = any(detections[z][2] == truth_index for z in range(checkpoint, len(detections) - 1))
                if truth_index > -1 and not found:
                    avg_iou += max_iou
                    tp_for_thresh += 1
                else:
                    fp_for_thresh += 1
        unique_truth_count += len(truth)
    detections.sort(key=lambda d: -d[0])
    n = len(detections)
    tp, fp = np.zeros((classes, n), int), np.zeros((classes, n), int)
    precision, recall = np.zeros((classes, n)), np.zeros((classes, n))
    truth_flags = [0] * unique_truth_count
    for rank, (_, class_id, truth_index) in enumerate(detections):
        if rank > 0:
            tp[:, rank], fp[:, rank] = tp[:, rank - 1], fp[:, rank - 1]
        if truth_index > -1 and truth_flags[truth_index] == 0:
            truth_flags[truth_index] = 1
            tp[class_id, rank] += 1
        else:
            fp[class_id, rank] += 1
        for i in range(classes):
            t, f, fn = tp[i, rank], fp[i, rank], truth_classes_count[i] - tp[i, rank]
            precision[i, rank] = t / (t + f) if t + f > 0 else 0
            recall[i, rank] = t / (t + fn) if t + fn > 0 else 0
    mean_average_precision = 0.0
    for i in range(classes):
        avg_precision = 0.0
        if n:
            last_recall, last_precision = recall[i, n - 1], precision[i, n - 1]
            for rank in range(n - 2, -1, -1):
                delta_recall = last_recall - recall[i, rank]
                last_recall = recall[i, rank]
                if precision[i, rank] > last_precision:
                    last_precision = precision[i, rank]
                avg_precision += delta_recall * last_precision
            avg_precision += (last_recall - 0) * last_precision
        mean_average_precision += avg_precision
    counted = tp_for_thresh + fp_for_thresh
    return {"map50": mean_average_precision / classes, "tp": tp_for_thresh, "fp": fp_for_thresh,
            "avg_iou": avg_iou / counted if counted else None}


@pytest.mark.parametrize("seed,integer,tied_scores", CASES[:4])
def test_darknet_figures_equal_a_literal_transliteration(seed, integer, tied_scores):
    predictions, truths, k = _case(seed, integer, tied_scores)
    if tied_scores:   # Darknet's qsort order among ties is unspecified: break them here
        predictions = [np.column_stack([p[:, :4], p[:, 4] + 1e-9 * np.arange(len(p)), p[:, 5]])
                       for p in predictions]
    report = evaluate(predictions, truths, k)
    expected = _darknet_reference(predictions, truths, k)
    assert report["map50"] == pytest.approx(expected["map50"], abs=1e-12)
    assert (report["tp"], report["fp"]) == (expected["tp"], expected["fp"])
    assert report["avg_iou"] == pytest.approx(expected["avg_iou"], abs=1e-12)


# ------------------------------------------------------------------ Darknet, by hand

BOX_A, BOX_B, BOX_C = [0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 10, 10]


def _hand_case():
    """One class, 3 truths (A, B in image 0; C in image 1), 4 detections, by score:
    0.9 on A (IoU 1) TP; 0.8 on A again (IoU .95) FP, a duplicate; 0.7 on C (IoU .8) TP;
    0.6 on B (IoU .25) FP, too loose. B is never found."""
    truths = [np.array([BOX_A + [0], BOX_B + [0]], float), np.array([BOX_C + [0]], float)]
    predictions = [np.array([[0, 0, 10, 10, 0.9, 0], [0, 0, 10, 9.5, 0.8, 0], [20, 20, 25, 25, 0.6, 0]]),
                   np.array([[0, 0, 10, 8, 0.7, 0]])]
    return predictions, truths


def test_hand_computed_ap50():
    # rank:      1     2     3     4
    # TP/FP:     TP    FP    TP    FP
    # precision: 1     1/2   2/3   2/4
    # recall:    1/3   1/3   2/3   2/3
    # max precision from each rank on: 1, 2/3, 2/3, 1/2
    # AP = (1/3 - 0) * 1 + (2/3 - 1/3) * 2/3 = 1/3 + 2/9 = 5/9
    predictions, truths = _hand_case()
    report = evaluate(predictions, truths, 1)
    assert report["map50"] == pytest.approx(5 / 9, abs=1e-15)
    assert report["per_class"]["0"]["ap50"] == pytest.approx(5 / 9, abs=1e-15)
    assert darknet_average_precision([True, False, True, False], 3) == pytest.approx(5 / 9, abs=1e-15)
    # the PR curve is the table above, one point per ranked detection
    curve = report["curves"]["0"]
    assert np.asarray(curve["score"]).tolist() == [0.9, 0.8, 0.7, 0.6]
    assert np.allclose(curve["precision"], [1, 1 / 2, 2 / 3, 2 / 4], rtol=0, atol=1e-15)
    assert np.allclose(curve["recall"], [1 / 3, 1 / 3, 2 / 3, 2 / 3], rtol=0, atol=1e-15)


def test_hand_computed_figures_at_the_confidence_threshold():
    predictions, truths = _hand_case()
    report = evaluate(predictions, truths, 1)
    # all four above 0.25: TP 2, FP 2, FN 1; P = 1/2, R = 2/3, F1 = 2PR/(P+R) = 4/7;
    # average IoU over TP and FP alike = (1 + 0.8) / 4
    assert (report["tp"], report["fp"], report["fn"]) == (2, 2, 1)
    assert report["precision"] == 0.5 and report["recall"] == pytest.approx(2 / 3)
    assert report["f1"] == pytest.approx(4 / 7) and report["avg_iou"] == pytest.approx(0.45)
    strict = evaluate(predictions, truths, 1, conf_threshold=0.8)   # score > 0.8: only the 0.9
    assert (strict["tp"], strict["fp"], strict["precision"]) == (1, 0, 1.0)


def test_perfect_detector_scores_one_and_no_detections_zero():
    predictions, truths, k = _case(7)
    truths = [t for t in truths]
    perfect = [np.column_stack([t[:, :4], np.linspace(0.9, 0.5, len(t)), t[:, 4]]) for t in truths]
    present = sorted({int(c) for t in truths for c in t[:, 4]})
    relabel = {c: i for i, c in enumerate(present)}
    for rows in perfect + truths:
        rows[:, -1] = [relabel[int(c)] for c in rows[:, -1]]
    report = evaluate(perfect, truths, len(present))
    assert report["map50"] == 1.0 and report["map50_95"] == 1.0 and report["map50_coco"] == 1.0
    assert report["recall"] == 1.0 and report["precision"] == 1.0
    empty = evaluate([np.zeros((0, 6))] * len(truths), truths, len(present))
    assert empty["map50"] == 0.0 and empty["map50_95"] == 0.0 and empty["map50_coco"] == 0.0
    assert empty["precision"] is None and empty["recall"] == 0.0 and empty["f1"] is None


def test_duplicates_count_as_false_positives():
    # truths T1, T2; detections: T1 0.9 TP, T1 again 0.8 FP, T2 0.7 TP
    # precision 1, 1/2, 2/3; recall 1/2, 1/2, 1  ->  AP = 1/2 * 1 + 1/2 * 2/3 = 5/6
    truths = [np.array([[0, 0, 10, 10, 0], [50, 50, 60, 60, 0]], float)]
    predictions = [np.array([[0, 0, 10, 10, .9, 0], [0, 0, 10, 10, .8, 0], [50, 50, 60, 60, .7, 0]])]
    report = evaluate(predictions, truths, 1)
    assert report["map50"] == pytest.approx(5 / 6, abs=1e-15)
    assert (report["tp"], report["fp"]) == (2, 1)


def test_iou_of_exactly_one_half_misses_in_darknet_but_matches_in_coco():
    truths = [np.array([[0, 0, 20, 10, 0]], float)]
    predictions = [np.array([[0, 0, 10, 10, 0.9, 0]])]   # intersection 100 / union 200
    report = evaluate(predictions, truths, 1)
    assert report["map50"] == 0.0 and report["fp"] == 1
    # pycocotools' precision is TP/(TP+FP+eps): 1/(1+2**-52) here, one ulp under 1
    assert report["map50_coco"] == pytest.approx(1.0, abs=1e-15)
    assert report["map50_95"] == pytest.approx(0.1)   # matched at t = .5 only


def test_darknet_does_not_fall_back_to_a_second_truth():
    # det 2 overlaps A by .905 and B by .739; A is taken by det 1, so Darknet calls det 2
    # FP (AP = 1/2), while COCO's greedy matching gives it B (AP50 = 1).
    truths = [np.array([[0, 0, 10, 10, 0], [2, 0, 12, 10, 0]], float)]
    predictions = [np.array([[0, 0, 10, 10, 0.9, 0], [0.5, 0, 10.5, 10, 0.8, 0]])]
    report = evaluate(predictions, truths, 1)
    assert report["map50"] == pytest.approx(0.5, abs=1e-15)
    assert report["map50_coco"] == 1.0


def test_equal_iou_ties_go_to_the_first_truth_in_darknet_and_the_last_in_coco():
    # det 1 (0.9) overlaps A and B by exactly 90/110; det 2 (0.8) is A itself (B: 80/120).
    # Darknet: det 1 takes A (first), det 2's best is A, taken: FP, so AP50 = 1/2.
    # COCO: det 1 takes B (last, IoU .818), det 2 takes A (IoU 1): both TP up to t = .8.
    truths = [np.array([[0, 0, 10, 10, 0], [2, 0, 12, 10, 0]], float)]
    predictions = [np.array([[1, 0, 11, 10, 0.9, 0], [0, 0, 10, 10, 0.8, 0]])]
    report = evaluate(predictions, truths, 1)
    assert report["map50"] == pytest.approx(0.5, abs=1e-15)
    stats, _ = _pycocotools(predictions, truths, 1)
    assert (report["map50_95"], report["map50_coco"]) == (stats[0], stats[1])
    # t = .5 .. .8 (7 of 10): AP 1. t = .85 .. .95: det 1 FP, det 2 TP, precision 1/2 up to
    # recall 1/2, so 51 of the 101 recall points read 1/2.
    assert report["map50_95"] == pytest.approx(0.7 + 0.3 * 51 / 101 * 0.5, abs=1e-15)


def test_class_without_truths_counts_in_darknet_mean_only():
    truths = [np.array([[0, 0, 10, 10, 0]], float)]
    predictions = [np.array([[0, 0, 10, 10, 0.9, 0], [30, 30, 40, 40, 0.8, 1]])]
    report = evaluate(predictions, truths, 2, class_names=["piece", "crack"])
    assert report["map50"] == 0.5   # (1 + 0) / 2: Darknet averages over every class
    assert report["map50_coco"] == pytest.approx(1.0, abs=1e-15)
    assert report["map50_95"] == pytest.approx(1.0, abs=1e-15)
    assert report["classes_without_truths"] == ["crack"]
    crack = report["per_class"]["crack"]
    assert (crack["ap50"], crack["ap50_95"], crack["truths"]) == (0.0, None, 0)
    assert (crack["fp"], crack["recall"]) == (1, None)


def test_summary_is_json_ready_and_curves_are_per_class():
    predictions, truths, k = _case(3)
    report = evaluate(predictions, truths, k)
    json.dumps(without_curves(report), allow_nan=False)
    curve = report["curves"]["0"]
    assert len(curve["recall"]) == len(curve["precision"]) == len(curve["score"]) > 0
    assert np.all(np.diff(curve["score"]) <= 0) and np.all(np.diff(curve["recall"]) >= 0)


def test_bad_class_ids_are_refused():
    with pytest.raises(ValueError, match="class ids"):
        evaluate([np.array([[0, 0, 1, 1, 0.5, 3]])], [np.zeros((0, 5))], 2)


def test_pr_plot_is_a_png(tmp_path):
    predictions, truths, k = _case(2)
    path = tmp_path / "eval" / "pr.png"
    pr_curves(evaluate(predictions, truths, k), path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in path.parent.iterdir() if p.name != artifacts.RECORD] == ["pr.png"], "no temporary left"


# ------------------------------------------------------------------ NMS

def _iou(a, b):
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def _greedy_nms(boxes, scores, classes, score_threshold, iou_threshold):
    kept = []
    for i in sorted(range(len(boxes)), key=lambda i: -scores[i]):
        if scores[i] > score_threshold and all(
                classes[j] != classes[i] or _iou(boxes[i], boxes[j]) <= iou_threshold for j in kept):
            kept.append(i)
    return kept


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("iou_threshold", [0.3, 0.45, 0.7])
def test_nms_agrees_with_greedy_reference(seed, iou_threshold):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 200, (12, 2))[rng.integers(0, 12, 150)] + rng.normal(0, 6, (150, 2))
    half = rng.uniform(5, 30, (150, 2))
    boxes = np.column_stack([centres - half, centres + half])
    scores, classes = rng.random(150), rng.integers(0, 3, 150)
    kept = nms(boxes, scores, classes, 0.1, iou_threshold)
    assert kept.tolist() == _greedy_nms(boxes, scores, classes, 0.1, iou_threshold)
    assert 0 < len(kept) < 150


def test_nms_is_class_wise():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.05])
    assert nms(boxes, scores, [0, 1, 0, 0], 0.1, 0.5).tolist() == [0, 1]
    assert nms(boxes, scores, [0, 1, 2, 0], 0.1, 0.5).tolist() == [0, 1, 2]
    assert nms(boxes, scores, [0, 0, 0, 0], 0.0, 0.5, max_detections=1).tolist() == [0]
    assert nms(np.zeros((0, 4)), [], [], 0.1, 0.5).tolist() == []
