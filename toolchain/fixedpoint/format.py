"""The one fixed-point format type: a word of `bits` with a power-of-two exponent.

A word holding the integer B (two's complement when signed) stands for B * 2^-exp, which is
seed 001's x = sum_i B_i 2^-exp 2^i: `exp` is the number of fraction bits (negative for a
word whose step is larger than 1). The format also says how values are brought into it:

    rounding  floor        drop the bits below the step (an arithmetic shift right)
              half_up      add half a step, then floor (the hardware's add-half-then-shift)
              half_even    to nearest, ties to the even word (IEEE; ONNX Runtime's requantize)
              toward_zero  drop the bits below the step of |x| (truncation of sign-magnitude)
    overflow  saturate     clamp to the most negative / most positive word
              wrap         keep the low `bits` bits (two's complement wrap-around)

It prints and parses as `fixed<12,9>` (signed, 12 bits, step 2^-9; half_up, saturate) or in
full `ufixed<5,0,floor,wrap>`. Integers are NumPy int64 (exact below 2^63); every method
works elementwise on arrays and returns the count of words that overflowed, so every tensor
can report its saturation events.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

ROUNDINGS = ("floor", "half_up", "half_even", "toward_zero")
OVERFLOWS = ("saturate", "wrap")
_TEXT = re.compile(r"^(u?)fixed<\s*(\d+)\s*,\s*(-?\d+)\s*(?:,\s*(\w+)\s*,\s*(\w+)\s*)?>$")


@dataclass(frozen=True)
class Fixed:
    bits: int
    exp: int
    signed: bool = True
    rounding: str = "half_up"
    overflow: str = "saturate"

    def __post_init__(self):
        if not 1 <= self.bits <= 62:
            raise ValueError(f"word length {self.bits} is outside 1..62")
        if self.rounding not in ROUNDINGS:
            raise ValueError(f"unknown rounding {self.rounding!r}; expected one of {', '.join(ROUNDINGS)}")
        if self.overflow not in OVERFLOWS:
            raise ValueError(f"unknown overflow {self.overflow!r}; expected one of {', '.join(OVERFLOWS)}")

    # -- text form ---------------------------------------------------------------------
    def __str__(self) -> str:
        head = f"{'' if self.signed else 'u'}fixed<{self.bits},{self.exp}"
        return head + (">" if (self.rounding, self.overflow) == ("half_up", "saturate")
                       else f",{self.rounding},{self.overflow}>")

    @classmethod
    def parse(cls, text: str) -> "Fixed":
        match = _TEXT.match(text.strip())
        if not match:
            raise ValueError(f"not a fixed-point format: {text!r} (expected e.g. fixed<12,9> or ufixed<5,0,floor,wrap>)")
        unsigned, bits, exp, rounding, overflow = match.groups()
        return cls(int(bits), int(exp), not unsigned, rounding or "half_up", overflow or "saturate")

    def with_(self, **changes) -> "Fixed":
        return replace(self, **changes)

    # -- range -------------------------------------------------------------------------
    @property
    def min_int(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def max_int(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1

    @property
    def step(self) -> float:
        return 2.0 ** -self.exp

    def to_float(self, words) -> np.ndarray:
        return np.asarray(words, np.float64) * self.step

    # -- bringing values into the format -----------------------------------------------
    def quantize(self, values) -> tuple[np.ndarray, int]:
        """Real values -> words: scale by 2^exp, round, then saturate or wrap."""
        scaled = np.ldexp(np.asarray(values, np.float64), self.exp)
        if self.rounding == "floor":
            rounded = np.floor(scaled)
        elif self.rounding == "half_up":
            rounded = np.floor(scaled + 0.5)
        elif self.rounding == "half_even":
            rounded = np.rint(scaled)
        else:
            rounded = np.trunc(scaled)
        limit = float(1 << 62)
        return self.fit(np.clip(rounded, -limit, limit).astype(np.int64))

    def requantize(self, words, from_exp: int) -> tuple[np.ndarray, int]:
        """Integers at exponent `from_exp` -> words of this format (exact integer shifts)."""
        return self.fit(shift_round(np.asarray(words, np.int64), from_exp - self.exp, self.rounding))

    def fit(self, words) -> tuple[np.ndarray, int]:
        """Saturate or wrap integers to the word; also return how many did not fit."""
        words = np.asarray(words, np.int64)
        outside = (words < self.min_int) | (words > self.max_int)
        count = int(np.count_nonzero(outside))
        if not count:
            return words, 0
        if self.overflow == "saturate":
            return np.clip(words, self.min_int, self.max_int), count
        low = words & ((1 << self.bits) - 1)
        if self.signed:
            low = np.where(low >= (1 << (self.bits - 1)), low - (1 << self.bits), low)
        return low, count

    # -- words as bit patterns (memory files) ------------------------------------------
    def to_unsigned(self, words) -> np.ndarray:
        """Two's complement bit patterns: v & (2^bits - 1)."""
        return np.asarray(words, np.int64) & ((1 << self.bits) - 1)

    def from_unsigned(self, patterns) -> np.ndarray:
        patterns = np.asarray(patterns, np.int64)
        if self.signed:
            return np.where(patterns >= (1 << (self.bits - 1)), patterns - (1 << self.bits), patterns)
        return patterns


def shift_round(words, shift: int, rounding: str):
    """words * 2^-shift rounded by `rounding`; a left shift (shift < 0) is exact.

    The one rounding of the toolchain, for NumPy integers (made int64) and for the engine's
    torch tensors: int64 ones by the same integer shifts, float32/float64 ones (integers held
    exactly, `exact.exact_dtype`) by scaling with a power of two, which is exact, and rounding
    the scaled value, whose + 1/2 is exact below 2^23 (2^52), as the engine guarantees."""
    floating = getattr(words, "is_floating_point", None)
    if floating is None:
        words = np.asarray(words, np.int64)
    elif floating():
        if shift <= 0:
            return words * float(2 ** -shift)
        scaled = words * float(2.0 ** -shift)
        rounded = {"floor": lambda: scaled.floor(), "half_up": lambda: (scaled + 0.5).floor(),
                   "toward_zero": lambda: scaled.trunc(), "half_even": lambda: scaled.round()}.get(rounding)
        if rounded is None:
            raise ValueError(f"unknown rounding {rounding!r}")
        return rounded()
    # integers, NumPy's or torch's: operators both kinds of array share
    if shift <= 0:
        return words << (-shift)
    if rounding == "floor":
        return words >> shift
    if rounding == "half_up":
        return (words + (1 << (shift - 1))) >> shift
    if rounding == "toward_zero":
        magnitude = abs(words) >> shift
        return magnitude - 2 * magnitude * (words < 0)
    if rounding == "half_even":
        floor = words >> shift
        remainder = words - (floor << shift)
        half = 1 << (shift - 1)
        up = (remainder > half) | ((remainder == half) & ((floor & 1) == 1))
        return floor + up
    raise ValueError(f"unknown rounding {rounding!r}")
