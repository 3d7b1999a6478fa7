"""The YOLOv3 loss against hand-computed Darknet behaviour: assignment, ignore mask, box terms."""

import math

import pytest
import torch

from toolchain.models.darknet import DarknetModel
from toolchain.models.darknet_cfg import YoloHead, read_cfg, scale_width, set_classes, set_input_size
from toolchain.train.yolo_loss import YoloLoss, assign, giou
from conftest import STOCK_CFG as STOCK

TINY_ANCHORS = ((10, 14), (23, 27), (37, 58), (81, 82), (135, 169), (344, 319))


def head(mask, anchors=TINY_ANCHORS, classes=2, ignore=0.7) -> YoloHead:
    return YoloHead(layer=0, mask=tuple(mask), anchors=tuple(anchors[m] for m in mask), all_anchors=tuple(anchors),
                    classes=classes, num=len(anchors), ignore_thresh=ignore, scale_x_y=1.0)


def test_truth_goes_to_best_shape_anchor_over_all_anchors_and_its_cell():
    big, small = head((3, 4, 5)), head((0, 1, 2))
    # 80x80 px at 416 is nearest anchor 3 (81x82); 20x30 px is nearest anchor 1 (23x27: IoU 540/681).
    targets = torch.tensor([[0, 1, 0.5, 0.25, 80 / 416, 80 / 416],
                            [1, 0, 0.1, 0.9, 20 / 416, 30 / 416]])
    on_big = assign(big, targets, 13, 13, 416, 416)
    assert on_big.image.tolist() == [0] and on_big.anchor.tolist() == [0]
    assert (on_big.row.tolist(), on_big.col.tolist()) == ([3], [6])          # floor(0.25*13), floor(0.5*13)
    on_small = assign(small, targets, 26, 26, 416, 416)
    assert on_small.image.tolist() == [1] and on_small.anchor.tolist() == [1]
    assert (on_small.row.tolist(), on_small.col.tolist()) == ([23], [2])     # floor(0.9*26), floor(0.1*26)


def test_a_head_whose_mask_misses_the_best_anchor_ignores_the_truth():
    # With only the 13x13 head left (layer degradation), a small truth trains nothing: Darknet's rule.
    found = assign(head((3, 4, 5)), torch.tensor([[0, 0, 0.5, 0.5, 12 / 416, 12 / 416]]), 13, 13, 416, 416)
    assert len(found.image) == 0


def test_same_cell_and_anchor_later_truth_wins_box_and_both_classes_train():
    h = head((0,), anchors=((32, 32),), classes=3)
    targets = torch.tensor([[0, 0, 0.30, 0.30, 0.5, 0.5], [0, 2, 0.40, 0.35, 0.5, 0.5]])
    found = assign(h, targets, 2, 2, 64, 64)
    assert torch.allclose(found.boxes, targets[1:, 2:])
    raw = torch.zeros(1, 8, 2, 2)
    loss = YoloLoss([h], 64, 64)
    _, parts = loss([raw], targets)
    # one assigned cell, classes 0 and 2 pulled to 1, class 1 to 0: three BCE(0 logit) = 3 log 2
    assert parts["cls"] == pytest.approx(3 * math.log(2), rel=1e-6)


def two_anchor_case(ignore):
    """2x2 grid at 64 px, anchors 32 and 16 px; raw zeros put every box on its cell centre."""
    h = head((0, 1), anchors=((32, 32), (16, 16)), classes=1, ignore=ignore)
    # A 16 px truth on cell (0, 0)'s centre: assigned to anchor 1; anchor 0's 32 px box there
    # overlaps it by IoU 16^2 / 32^2 = 0.25.
    targets = torch.tensor([[0, 0, 0.25, 0.25, 0.25, 0.25]])
    return h, targets, torch.zeros(1, 2 * 6, 2, 2)


def test_ignore_thresh_removes_the_no_object_loss_of_overlapping_predictions():
    h, targets, raw = two_anchor_case(ignore=0.2)
    _, parts = YoloLoss([h], 64, 64)([raw], targets)
    assert parts["obj"] == pytest.approx(7 * math.log(2), rel=1e-6)       # 8 predictions, one ignored
    h, targets, raw = two_anchor_case(ignore=0.3)
    _, parts = YoloLoss([h], 64, 64)([raw], targets)
    assert parts["obj"] == pytest.approx(8 * math.log(2), rel=1e-6)


def test_mse_box_term_is_darknet_delta_with_2_minus_wh_scale():
    h, targets, raw = two_anchor_case(ignore=0.2)
    _, parts = YoloLoss([h], 64, 64)([raw], targets)
    assert parts["box"] == pytest.approx(0.0, abs=1e-6)                  # tx = ty = 0.5 = sigmoid(0), tw = log(16/16)
    targets[0, 2] = 0.3                                                  # tx = 0.6
    targets[0, 4] = 20 / 64                                              # 20 px wide: still anchor 1, tw = log(20/16)
    raw.requires_grad_(True)
    total, parts = YoloLoss([h], 64, 64)([raw], targets)
    scale, tw = 2 - 20 / 64 * 0.25, math.log(20 / 16)
    entropy = -(0.6 * math.log(0.6) + 0.4 * math.log(0.4))
    assert parts["box"] == pytest.approx(scale * (math.log(2) - entropy + 0.5 * tw ** 2), rel=1e-5)
    total.backward()
    # Darknet's delta on the raw x of the assigned entry (anchor 1 = channels 6..11): scale * (tx - sigmoid(x)).
    assert float(raw.grad[0, 6, 0, 0]) == pytest.approx(-scale * (0.6 - 0.5), rel=1e-5)
    assert float(raw.grad[0, 8, 0, 0]) == pytest.approx(-scale * tw, rel=1e-5)


def test_giou_hand_case_and_giou_box_loss():
    a = torch.tensor([[1.0, 1.0, 2.0, 2.0]])     # (0,0)-(2,2) as cx, cy, w, h
    b = torch.tensor([[2.0, 2.0, 2.0, 2.0]])     # (1,1)-(3,3): inter 1, union 7, hull 9
    assert float(giou(a, b)) == pytest.approx(1 / 7 - 2 / 9)
    assert float(giou(a, a)) == pytest.approx(1.0)
    h, targets, raw = two_anchor_case(ignore=0.2)
    _, parts = YoloLoss([h], 64, 64, box_loss="giou", iou_normalizer=0.5)([raw], targets)
    assert parts["box"] == pytest.approx(0.0, abs=1e-6)                  # the decoded box is the truth
    # The truth 0.05 to the right (same cell and anchor); the prediction stays at x 0.125..0.375:
    # inter 0.2 * 0.25, union 2 * 0.25^2 - inter, and the hull is the union, so GIoU = IoU = 2/3.
    targets[0, 2] = 0.3
    raw.requires_grad_(True)
    total, parts = YoloLoss([h], 64, 64, box_loss="giou", iou_normalizer=0.5)([raw], targets)
    assert parts["box"] == pytest.approx(0.5 * (1 - 2 / 3), rel=1e-5)
    total.backward()
    # Moving the prediction d to the right: IoU = (0.2 + d) / (0.3 - d), dIoU/dd = 0.5 / 0.3^2;
    # d cx / d x = sigmoid'(0) / 2 cells. Anchor 1's x is channel 6.
    assert float(raw.grad[0, 6, 0, 0]) == pytest.approx(-0.5 * (0.5 / 0.09) * 0.25 / 2, rel=1e-4)


def test_non_square_network_assigns_and_decodes_by_width_and_height():
    """A 96 x 64 network with a 3-column, 2-row map: no width/height swap in assignment, decode or box terms."""
    h = head((0, 1), anchors=((48, 16), (16, 48)), classes=1, ignore=0.7)
    # A 40 x 24 px truth centred at (0.75, 0.75): IoU with 48 x 16 is 640 / 1088, with 16 x 48 it is
    # 384 / 1344, so anchor 0 (read as 26.7 x 36 px, swapped, it would go to anchor 1).
    # Its cell: column floor(0.75 * 3) = 2, row floor(0.75 * 2) = 1; inside it x 0.25, y 0.5.
    targets = torch.tensor([[0, 0, 0.75, 0.75, 40 / 96, 24 / 64]])
    found = assign(h, targets, 2, 3, 96, 64)
    assert (found.anchor.tolist(), found.row.tolist(), found.col.tolist()) == ([0], [1], [2])
    # Raw entries that decode to the truth: tx = logit(0.25) = log(1/3), ty = 0,
    # tw = log(40 / 48), th = log(24 / 16): cx = 2.25 / 3, cy = 1.5 / 2, w = 40 / 96, h = 24 / 64.
    raw = torch.zeros(1, 2 * 6, 2, 3)
    raw[0, 0, 1, 2], raw[0, 2, 1, 2], raw[0, 3, 1, 2] = math.log(1 / 3), math.log(40 / 48), math.log(24 / 16)
    for box_loss in ("mse", "giou"):
        _, parts = YoloLoss([h], 96, 64, box_loss=box_loss, iou_normalizer=0.5)([raw], targets)
        assert parts["box"] == pytest.approx(0.0, abs=1e-5), box_loss
    # tw = 0 instead: the box is the anchor's 48 px wide. MSE: (2 - w h) * 0.5 * log(40/48)^2 with
    # w h = 40/96 * 24/64 = 0.15625; GIoU: same centre and height, IoU = hull ratio = 40 / 48.
    raw[0, 2, 1, 2] = 0.0
    _, parts = YoloLoss([h], 96, 64)([raw], targets)
    assert parts["box"] == pytest.approx(1.84375 * 0.5 * math.log(40 / 48) ** 2, rel=1e-5)
    _, parts = YoloLoss([h], 96, 64, box_loss="giou", iou_normalizer=0.5)([raw], targets)
    assert parts["box"] == pytest.approx(0.5 * (1 - 40 / 48), rel=1e-5)


def test_loss_falls_when_overfitting_one_batch():
    torch.manual_seed(0)
    sections = scale_width(set_input_size(set_classes(read_cfg(STOCK), 2), 64, 64), 0.125)
    model = DarknetModel(sections)
    images = torch.rand(2, 3, 64, 64)
    targets = torch.tensor([[0, 0, 0.3, 0.3, 0.2, 0.3], [0, 1, 0.7, 0.6, 0.4, 0.3], [1, 1, 0.5, 0.5, 0.6, 0.6]])
    loss_fn = YoloLoss(model.yolo_heads, 64, 64)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss, _ = loss_fn(model(images), targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.3 * losses[0]
