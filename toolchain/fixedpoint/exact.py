"""Exact integers in floating-point tensors: the primitives every kernel of the engine shares.

Words are carried in float32 or float64 tensors, which hold integers exactly below 2^24 and
2^53 (`exact_dtype` picks the narrowest type for a bound, int64 beyond); `fit` saturates or
wraps words into a format and counts the ones that did not fit; `requantize` moves words
between exponents with each rounding (`format.shift_round`, the one rounding), exactly in
every one of those types; `partial_sum_bound` bounds a multiply-accumulate so a kernel can pick its type.
Every op's kernel (`fixedpoint/ops/`) builds on these.
"""

from __future__ import annotations

import numpy as np
import torch

from toolchain.fixedpoint.format import Fixed, shift_round

EXACT_FLOAT32 = 2 ** 24
EXACT_FLOAT64 = 2 ** 53


def exact_dtype(bound: float) -> torch.dtype:
    """The narrowest tensor type that holds every integer up to `bound` exactly."""
    if bound < EXACT_FLOAT32:
        return torch.float32
    if bound < EXACT_FLOAT64:
        return torch.float64
    return torch.int64


def largest_word(fmt: Fixed) -> int:
    return max(-fmt.min_int, fmt.max_int)


def largest_word_of(words: torch.Tensor) -> int:
    """max |word| of a tensor (0 for an empty one)."""
    if not words.numel():
        return 0
    low, high = words.aminmax()
    return int(max(-float(low), float(high)))


def fit(words: torch.Tensor, fmt: Fixed, in_place: bool = False) -> tuple[torch.Tensor, int]:
    """Saturate or wrap words to the format; count the ones that did not fit. `in_place`
    saturates in the given tensor (the caller owns it)."""
    if not words.numel():
        return words, 0
    low, high = words.aminmax()
    if low >= fmt.min_int and high <= fmt.max_int:      # the common case: one pass, nothing to do
        return words, 0
    # only the side(s) that overflowed are counted: one comparison pass, not three
    count = (int(torch.count_nonzero(words < fmt.min_int)) if low < fmt.min_int else 0) + \
        (int(torch.count_nonzero(words > fmt.max_int)) if high > fmt.max_int else 0)
    if fmt.overflow == "saturate":
        return (words.clamp_ if in_place else words.clamp)(fmt.min_int, fmt.max_int), count
    return wrap(words, fmt), count


def wrap(words: torch.Tensor, fmt: Fixed) -> torch.Tensor:
    span = 1 << fmt.bits
    low = torch.remainder(words, span)
    if fmt.signed:
        low = torch.where(low >= span // 2, low - span, low)
    return low


def round_in_place(values: torch.Tensor, rounding: str) -> torch.Tensor:
    """Round floating values to integers in place, as `shift_round` rounds a scaled word (the
    caller has checked that value + 1/2 is exact in the type)."""
    if rounding == "floor":
        return values.floor_()
    if rounding == "half_up":
        return values.add_(0.5).floor_()
    if rounding == "toward_zero":
        return values.trunc_()
    if rounding == "half_even":
        return values.round_()
    raise ValueError(f"unknown rounding {rounding!r}")


def requantize(words: torch.Tensor, from_exp: int, fmt: Fixed) -> tuple[torch.Tensor, int]:
    return fit(shift_round(words, from_exp - fmt.exp, fmt.rounding), fmt)


def partial_sum_bound(input_bound: int, weights: np.ndarray, preload: np.ndarray) -> int:
    """max over a dense layer's MACs of |preload| + input_bound * sum_i |w_i|: no partial sum, in any
    order, of inputs with |x| <= input_bound passes it (the contract states it, coverage proofs use it)."""
    return int(np.max(np.abs(preload) + input_bound * np.abs(weights).sum(axis=0), initial=0))
