"""Dynamic fixed point: the per-tensor exponent that fits a word best (seed 001's argmin).

exp = argmin_e || X_float - X(bits, e) ||, the error measured in the recipe's norm (l1, l2
or linf) after rounding and saturating into the word. Weights and biases are searched on
their own values; inputs, activations and intermediate results on the values a calibration
set produces there. Ties go to the larger exponent (the finer step).
"""

from __future__ import annotations

import math

import numpy as np

from toolchain.fixedpoint.format import Fixed

NORMS = ("l1", "l2", "linf")


def quantization_error(values: np.ndarray, fmt: Fixed, norm: str) -> float:
    words, _ = fmt.with_(overflow="saturate").quantize(values)
    error = np.abs(np.asarray(values, np.float64) - fmt.to_float(words))
    if norm == "l1":
        return float(error.sum())
    if norm == "l2":
        return float(np.sqrt(np.square(error).sum()))
    if norm == "linf":
        return float(error.max(initial=0.0))
    raise ValueError(f"unknown norm {norm!r}; expected one of {', '.join(NORMS)}")


def best_exponent(values, fmt: Fixed, norm: str = "l2", span: int = 8) -> int:
    """The exponent for `fmt` (its bits, sign and rounding) with the least error.

    Candidates run `span` steps either side of the largest exponent that does not saturate
    the biggest value: beyond those, error only grows (more saturation above, coarser steps
    below). Saturating an outlier wins where it costs less than the coarser steps that keeping
    it needs; of exponents with equal error the largest (the finest step) wins.
    """
    values = np.asarray(values, np.float64).ravel()
    biggest = float(np.abs(values).max(initial=0.0))
    if biggest == 0.0:
        return fmt.bits - 1 if fmt.signed else fmt.bits
    no_saturation = math.floor(math.log2(fmt.max_int / biggest))
    best, best_error = None, math.inf
    for exp in range(no_saturation - span, no_saturation + span + 1):
        error = quantization_error(values, fmt.with_(exp=exp), norm)
        if error <= best_error:
            best, best_error = exp, error
    return best
