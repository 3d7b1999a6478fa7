"""Distillation of a pruned detector from the model it was cut from (objectness-scaled, Mehta & Ozturk 2018).

A pruned network fine-tuned on the labels alone relearns what the cut removed from a few
thousand boxes; the unpruned teacher gives it a target at every prediction instead: how sure
it is that an object is there, what class, and where. Per [yolo] head, on the same input:

- objectness: every prediction pulled to the teacher's sigmoid(o_t),
- classes and box: only where the teacher sees an object, weighted by sigmoid(o_t), so the
  teacher's noise on background (where its box and class outputs mean nothing) is not taught;
  x, y and the classes to the teacher's sigmoids, w, h to its raw (log-space) values.

The logistic terms are BCE against the teacher's probability minus that probability's
entropy (a KL divergence: 0 when the student matches), w, h a half squared error on the raw
outputs, whichever `box_loss` the labels' term uses, and without its 2 - w x h weight (the
teacher's sureness weights the cell instead).
Like `YoloLoss`, each term is summed over cells, anchors and heads and divided by the images
in the batch; training minimises loss + `distill` x this. The teacher's heads must be the
student's (same masks and output channels), which pruning and head degradation keep: the
teacher is the model the pruned one was cut from, after its heads were dropped.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from toolchain.models.darknet import split_head
from toolchain.models.darknet_cfg import YoloHead


def distillation_loss(student: list[torch.Tensor], teacher: list[torch.Tensor], heads: list[YoloHead]) -> torch.Tensor:
    """The objectness-scaled distillation term of one batch, per image, from both networks' raw head outputs."""
    if len(student) != len(teacher) or len(student) != len(heads):
        raise ValueError(f"distillation needs one output per head: {len(student)} student, {len(teacher)} teacher, "
                         f"{len(heads)} heads")
    batch = student[0].shape[0]
    total = student[0].new_zeros(())
    for raw_s, raw_t, head in zip(student, teacher, heads):
        if raw_s.shape != raw_t.shape:
            raise ValueError(f"teacher and student heads differ: {tuple(raw_t.shape)} and {tuple(raw_s.shape)}")
        s, t = split_head(raw_s.float(), head), split_head(raw_t.float().detach(), head)
        sure = torch.sigmoid(t[..., 4])
        objectness = _kl_logistic(s[..., 4], t[..., 4])
        classes = _kl_logistic(s[..., 5:], t[..., 5:]).sum(-1)
        xy = _kl_logistic(s[..., 0:2], t[..., 0:2]).sum(-1)
        wh = 0.5 * ((s[..., 2:4] - t[..., 2:4]) ** 2).sum(-1)
        total = total + objectness.sum() + (sure * (classes + xy + wh)).sum()
    return total / batch


def _kl_logistic(student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """KL(sigmoid(teacher) || sigmoid(student)) of logits, elementwise: BCE against the teacher's
    probability minus its entropy, both from logits, so a saturated teacher (sigmoid 1.0 in fp32)
    stays finite."""
    q = torch.sigmoid(teacher)
    return (F.binary_cross_entropy_with_logits(student, q, reduction="none")
            - F.binary_cross_entropy_with_logits(teacher, q, reduction="none"))
