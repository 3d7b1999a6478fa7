"""The objectness-scaled distillation term: a hand-computed value, zero at a match, the gate on background."""

import math

import pytest
import torch

from toolchain.models.darknet_cfg import YoloHead
from toolchain.train.distillation import distillation_loss

ONE_CLASS = YoloHead(layer=0, mask=(0,), anchors=((10.0, 10.0),), all_anchors=((10.0, 10.0),), classes=1, num=1,
                     ignore_thresh=0.7, scale_x_y=1.0)
TWO_ANCHORS = YoloHead(layer=0, mask=(0, 1), anchors=((10.0, 10.0), (20.0, 5.0)),
                       all_anchors=((10.0, 10.0), (20.0, 5.0)), classes=3, num=2, ignore_thresh=0.7, scale_x_y=1.0)


def cell(*values) -> torch.Tensor:
    """One image, one anchor, a 1 x 1 grid: the raw planes x, y, w, h, objectness, class."""
    return torch.tensor(values).view(1, len(values), 1, 1)


def entropy(q: float) -> float:
    return -(q * math.log(q) + (1 - q) * math.log(1 - q))


def test_a_hand_computed_cell():
    student = cell(0.0, 0.0, 0.5, -0.5, 0.0, 0.0)
    teacher = cell(math.log(3), 0.0, 0.0, 0.0, math.log(3), -math.log(3))   # sigmoids 0.75, 0.5, obj 0.75, cls 0.25
    kl = math.log(2) - entropy(0.75)              # the student's 0.5 against 0.75 (or 0.25: the same)
    # objectness everywhere; x (0.75), y (0.5: no loss), class and w, h weighted by the teacher's 0.75
    expected = kl + 0.75 * (kl + 0.0 + kl + 0.5 * (0.5 ** 2 + 0.5 ** 2))
    assert distillation_loss([student], [teacher], [ONE_CLASS]).item() == pytest.approx(expected, rel=1e-6)      # fp32, as the loss
    assert expected == pytest.approx(0.5145301, abs=1e-7)
    # a second image where the student already matches adds nothing, and the sum is per image
    pair_s, pair_t = torch.cat([student, teacher]), torch.cat([teacher, teacher])
    assert distillation_loss([pair_s], [pair_t], [ONE_CLASS]).item() == pytest.approx(expected / 2, rel=1e-6)


def test_zero_at_a_match_and_positive_elsewhere():
    torch.manual_seed(0)
    teacher = [torch.randn(2, TWO_ANCHORS.channels, 4, 4, ) * 3 for _ in range(2)]
    assert distillation_loss(teacher, teacher, [TWO_ANCHORS] * 2).item() == pytest.approx(0.0, abs=1e-5)
    student = [raw + 0.1 * torch.randn_like(raw) for raw in teacher]
    assert distillation_loss(student, teacher, [TWO_ANCHORS] * 2).item() > 1e-4


def test_where_the_teacher_sees_no_object_only_objectness_is_taught():
    teacher = cell(0.0, 0.0, 0.0, 0.0, -40.0, 0.0)          # objectness 4e-18
    near = distillation_loss([cell(0.0, 0.0, 0.0, 0.0, -40.0, 0.0)], [teacher], [ONE_CLASS]).item()
    box_and_class_off = distillation_loss([cell(3.0, -2.0, 4.0, -4.0, -40.0, 5.0)], [teacher], [ONE_CLASS]).item()
    assert box_and_class_off == pytest.approx(near, abs=1e-7)
    objectness_off = distillation_loss([cell(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)], [teacher], [ONE_CLASS]).item()
    assert objectness_off == pytest.approx(math.log(2), rel=1e-6)   # KL of 0.5 against ~0: ln 2


def test_descending_it_moves_the_student_to_the_teacher():
    torch.manual_seed(1)
    teacher = torch.randn(1, TWO_ANCHORS.channels, 3, 3)
    teacher.view(1, 2, 8, 3, 3)[:, :, 4] = 2.0               # objects everywhere, so every plane is taught
    student = torch.zeros_like(teacher, requires_grad=True)
    optimizer = torch.optim.SGD([student], lr=0.5)
    for _ in range(1000):
        optimizer.zero_grad()
        distillation_loss([student], [teacher], [TWO_ANCHORS]).backward()
        optimizer.step()
    assert torch.allclose(student.detach(), teacher, atol=2e-3)


def test_the_teacher_gets_no_gradient_and_mismatched_heads_are_refused():
    teacher = cell(1.0, 1.0, 1.0, 1.0, 1.0, 1.0).requires_grad_(True)
    student = cell(0.0, 0.0, 0.0, 0.0, 0.0, 0.0).requires_grad_(True)
    distillation_loss([student], [teacher], [ONE_CLASS]).backward()
    assert teacher.grad is None and student.grad is not None
    with pytest.raises(ValueError, match="teacher and student heads differ"):
        distillation_loss([student], [torch.zeros(1, 6, 2, 2)], [ONE_CLASS])
    with pytest.raises(ValueError, match="one output per head"):
        distillation_loss([student], [], [ONE_CLASS])


def test_a_saturated_teacher_or_student_stays_finite():
    """Logits past +-17 give sigmoid 1.0 or 0.0 in fp32: an entropy taken from the probabilities is 0 x log 0."""
    teacher = cell(30.0, -30.0, 2.0, -2.0, 40.0, -90.0)
    student = cell(-50.0, 60.0, 0.0, 0.0, -30.0, 80.0).requires_grad_(True)
    loss = distillation_loss([student], [teacher], [ONE_CLASS])
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(student.grad).all()
    assert distillation_loss([teacher], [teacher], [ONE_CLASS]).item() == pytest.approx(0.0, abs=1e-5)
    # a saturated term is softplus of the student's logit on the wrong side: objectness 30, x 50, y 60,
    # class 80; w, h 0.5 x (2^2 + 2^2); the teacher is sure (sigmoid(40) = 1), so all count
    assert loss.item() == pytest.approx(30 + 50 + 60 + 80 + 4, rel=1e-6)
