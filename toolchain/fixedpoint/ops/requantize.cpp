/* requantize (toolchain/fixedpoint/ops/requantize.py): a word brought to another exponent,
 * rounded, then saturated or wrapped. Every other op's rounding and overflow is this one. */

/* x * 2^-shift rounded by `rounding` (a ROUNDING_* code); shift <= 0 is an exact left shift.
 * Written with divisions by powers of two rather than `>>` on negative values and `<<` on
 * them, whose results C++14 leaves to the implementation or undefined. */
static word64_t shift_round(word64_t x, int shift, int rounding) {
    if (shift <= 0)
        return x * ((word64_t)1 << -shift);
    if (shift > 62)
        shift = 62;            /* every word is below 2^61: a longer shift gives the same word */
    const word64_t step = (word64_t)1 << shift;
    word64_t floor = x / step;
    word64_t rest = x % step;
    if (rest < 0) {            /* C++ divides toward zero: make it floor */
        floor -= 1;
        rest += step;
    }
    const word64_t half = step / 2;
    switch (rounding) {
    case ROUNDING_HALF_UP:
        return floor + (rest >= half ? 1 : 0);
    case ROUNDING_HALF_EVEN:
        return floor + ((rest > half || (rest == half && (floor & 1) != 0)) ? 1 : 0);
    case ROUNDING_TOWARD_ZERO:
        return floor + ((x < 0 && rest != 0) ? 1 : 0);
    default:                   /* ROUNDING_FLOOR */
        return floor;
    }
}

/* The word a format of `bits` keeps (signed: two's complement) by its overflow mode. */
static word64_t fit(word64_t x, int bits, int is_signed, int overflow) {
    const word64_t low = is_signed ? -((word64_t)1 << (bits - 1)) : 0;
    const word64_t high = is_signed ? ((word64_t)1 << (bits - 1)) - 1 : ((word64_t)1 << bits) - 1;
    if (x >= low && x <= high)
        return x;
    if (overflow == OVERFLOW_SATURATE)
        return x < low ? low : high;
    const word64_t span = (word64_t)1 << bits;
    word64_t kept = x % span;
    if (kept < 0)
        kept += span;
    return (is_signed && kept > high) ? kept - span : kept;
}

static word64_t requantize_word(word64_t x, int shift, int rounding, int bits, int is_signed, int overflow) {
    return fit(shift_round(x, shift, rounding), bits, is_signed, overflow);
}
