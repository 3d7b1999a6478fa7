"""The integer ops, one module per op kind, and the registry that finds them by name.

Everything about an op lives in its module (`conv2d.py`, `dense.py`, ...): its attributes and
their checks, its shape and format rules, the engine's kernel, the slow literal reference,
its contract text and header constants, its cost in the accelerator and a random example;
`spec.py` says what each provides. `IntegerGraph.check`, the engine, the contract writer and
the cost table look an op up here (`spec(kind)`) and never branch on its kind. A fused op
(`conv_pool`) is composed from its parts' specs. Adding an op is adding a module and a line
below; `tests/test_op_registry.py` then runs its kernel against its reference.

    offset, requantize, dense, lut, argmax, argmin      the MLP core (seed 000)
    conv2d, leaky, maxpool, upsample, concat, conv_pool  the detector's accelerator (seed 001)
    interval_votes, interval_distance                    the threshold classifier (seed 002)
"""

from __future__ import annotations

from toolchain.fixedpoint.ops import (argmax, argmin, concat, conv2d, conv_pool, dense, interval_distance,
                                      interval_votes, leaky, lut, maxpool, offset, requantize, upsample)
from toolchain.fixedpoint.ops.spec import OpSpec

REGISTRY: dict[str, OpSpec] = {module.SPEC.kind: module.SPEC for module in (
    offset, dense, requantize, lut, argmax, argmin, conv2d, leaky, maxpool, upsample, concat, conv_pool,
    interval_votes, interval_distance)}


def spec(kind: str) -> OpSpec:
    """The op kind's spec; a KeyError naming the kind and the known ones."""
    try:
        return REGISTRY[kind]
    except KeyError:
        raise KeyError(f"unknown op {kind!r}; the integer ops are {', '.join(REGISTRY)}") from None
