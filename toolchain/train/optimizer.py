"""The optimizer of every training loop: SGD with momentum, Adam or AdamW, from a recipe's settings.

The classifier (`train.classifier`) and the detector (`train.detector`) both build theirs
here. What differs between them is passed in: the detector hands over two parameter groups
(Darknet decays conv weights only) and Adam betas from its momentum; the classifier hands
over all parameters with one weight decay and keeps Adam's own betas.
"""

from __future__ import annotations

import torch

def make_optimizer(kind: str, params, lr: float, momentum: float, betas: tuple | None = None,
                   weight_decay: float | None = None) -> torch.optim.Optimizer:
    """A `kind` optimizer over `params` (parameters, or groups that may set their own weight_decay).

    SGD takes `momentum`; Adam and AdamW take `betas`, their own default where None.
    `weight_decay`, where given, is every group's unless the group sets its own.
    """
    options = {} if weight_decay is None else {"weight_decay": weight_decay}
    if kind == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=momentum, **options)
    if betas is not None:
        options["betas"] = betas
    if kind == "adam":
        return torch.optim.Adam(params, lr=lr, **options)
    if kind == "adamw":
        return torch.optim.AdamW(params, lr=lr, **options)
    raise ValueError(f"unknown optimizer {kind!r}")
