"""The arithmetic of the literal references, in Python ints: written from `format.py`'s text alone.

No NumPy and no torch: a shift with each rounding by exact fractions, saturation and wrap
by comparison and modulo, and a map over nested lists. Each op's `reference` builds on these,
so a slip in the engine's fast rounding or fitting cannot hide in its own reference.
"""

from __future__ import annotations

from fractions import Fraction

from toolchain.fixedpoint.format import Fixed


def shift(value: int, amount: int, rounding: str) -> int:
    """value * 2^-amount rounded: floor, half_up (ties up), half_even, toward_zero."""
    if amount <= 0:
        return value * 2 ** -amount
    exact = Fraction(value, 2 ** amount)
    if rounding == "floor":
        return exact.numerator // exact.denominator
    if rounding == "half_up":
        return (exact + Fraction(1, 2)).numerator // (exact + Fraction(1, 2)).denominator
    if rounding == "half_even":
        return round(exact)
    if rounding == "toward_zero":
        return int(exact)
    raise ValueError(f"unknown rounding {rounding!r}")


def fit(value: int, fmt: Fixed) -> tuple[int, int]:
    """The word the format keeps and 1 if it had to saturate or wrap, else 0."""
    if fmt.min_int <= value <= fmt.max_int:
        return value, 0
    if fmt.overflow == "saturate":
        return (fmt.min_int if value < fmt.min_int else fmt.max_int), 1
    span = 1 << fmt.bits
    value %= span
    return (value - span if fmt.signed and value > fmt.max_int else value), 1


def requantize(value: int, from_exp: int, fmt: Fixed) -> tuple[int, int]:
    return fit(shift(value, from_exp - fmt.exp, fmt.rounding), fmt)


def each_word(x, one) -> tuple[list, int]:
    """`one(word) -> (word, events)` on every word of nested lists; the summed events."""
    events = 0

    def walk(item):
        nonlocal events
        if isinstance(item, list):
            return [walk(v) for v in item]
        word, count = one(item)
        events += count
        return word
    return walk(x), events
