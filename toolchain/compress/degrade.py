"""Layer degradation (seed 001, Table 1): the detector without the [yolo] heads that do not
contribute, and without the branches that only fed them; every kept layer keeps its weights.

Which heads contribute is measured by `evaluation.detector.head_contributions`; the cfg edit is
`darknet_cfg.drop_heads`.
"""

from __future__ import annotations

import torch

from toolchain.models.darknet import DarknetModel
from toolchain.models.darknet_cfg import head_branch, remove_layers


def degrade(model: DarknetModel, heads, **limits) -> DarknetModel:
    """A new model without the given heads and their branches (`darknet_cfg.drop_heads`; heads
    are positions 0..k-1 in cfg order), every layer it keeps holding `model`'s trained weights
    and batch-norm statistics, on the same device and dtype, in the same train/eval mode.

    `model` is not changed, and neither is torch's random state (the new layers' random
    initialisation, overwritten at once, is drawn from a forked generator).
    """
    removed = set(head_branch(model.sections, heads))
    with torch.random.fork_rng(devices=[]):
        degraded = DarknetModel(remove_layers(model.sections, removed), **limits)
    parameter = next(model.parameters(), None)
    if parameter is not None:
        degraded = degraded.to(parameter.device, parameter.dtype)
    kept = [layer for index, layer in enumerate(model.layers) if index not in removed]
    for old, new in zip(kept, degraded.layers, strict=True):
        new.load_state_dict(old.state_dict())
    return degraded.train(model.training)
