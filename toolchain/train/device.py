"""The recipe's `device`, checked before any work starts, so a wrong one is a one-line error."""

from __future__ import annotations

import torch

from toolchain.errors import UserError


def checked_device(name: str) -> str:
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"device: {name!r} is not a torch device (cpu, cuda, cuda:1, ...)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"device: {name} was asked for, but this machine or torch build has no CUDA GPU "
                            f"(torch {torch.__version__}); use --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"device: {name} does not exist; this machine has {torch.cuda.device_count()} GPUs")
    elif device.type != "cpu":
        raise UserError(f"device: {name} is not supported; use cpu or cuda[:N]")
    return name
