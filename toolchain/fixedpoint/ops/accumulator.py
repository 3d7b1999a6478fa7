"""What dense and conv2d share: the bias pre-load into the accumulator, its contract text, the bound.

A bias word is brought to the accumulator's step before the first product is added (rounded
by the accumulator's rounding when it has more fraction bits, then saturated or wrapped);
the largest |partial sum| any input can give decides whether the accumulator can overflow
at all, which the contract states and the kernels use to pick an exact type.
"""

from __future__ import annotations

import numpy as np

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.format import Fixed


def bias_alignment(bias: Fixed, acc: Fixed) -> dict:
    """How a bias word is pre-loaded into its accumulator: shifted to the accumulator's step."""
    shift = bias.exp - acc.exp                     # > 0: the bias has more fraction bits, shift right
    if shift > 0:
        return {"direction": "right", "shift": shift, "rounding": acc.rounding, "overflow": acc.overflow,
                "rule": f"preload = {acc.overflow}(round_{acc.rounding}(bias >> {shift}))"}
    if shift < 0:
        return {"direction": "left", "shift": -shift, "rounding": "exact", "overflow": acc.overflow,
                "rule": f"preload = {acc.overflow}(bias << {-shift})"}
    return {"direction": "none", "shift": 0, "rounding": "exact", "overflow": acc.overflow,
            "rule": f"preload = {acc.overflow}(bias)"}


def conv_bound(x_fmt: Fixed, weight, bias, acc: Fixed) -> tuple[np.ndarray, int, int]:
    """A conv's pre-loaded biases (the accumulator's words), how many of them saturated, and
    the bound no sum passes: max over co of |preload[co]| + max|x| * sum |w[co]| (the kernel
    picks its exact type by it, the contract states it)."""
    preload, saturated = acc.requantize(bias.words, bias.format.exp)
    cout = weight.words.shape[0]
    bound = exact.partial_sum_bound(exact.largest_word(x_fmt), weight.words.reshape(cout, -1).T, preload)
    return preload, saturated, int(bound)


def can_overflow(bound: int, acc: Fixed) -> bool:
    return bound > min(-acc.min_int, acc.max_int)
