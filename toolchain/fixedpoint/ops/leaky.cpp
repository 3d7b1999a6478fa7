/* leaky (toolchain/fixedpoint/ops/leaky.py): the slope m / 2^s in integers, then the layer's
 * requantize into its stored format: t = x << s where x >= 0, x * m where x < 0. */

static word64_t leaky_word(word64_t x, const layer_t &L) {
    const word64_t t = x >= 0 ? x * ((word64_t)1 << L.leaky_shift) : x * L.leaky_multiplier;
    return requantize_word(t, L.out_shift, L.out_rounding, L.out_bits, L.out_signed, L.out_overflow);
}

/* A conv layer's output stage on its (fitted) accumulator word: leaky, or a linear head's requantize. */
static word64_t activation_word(word64_t acc, const layer_t &L) {
    if (L.activation == ACTIVATION_LEAKY)
        return leaky_word(acc, L);
    return requantize_word(acc, L.out_shift, L.out_rounding, L.out_bits, L.out_signed, L.out_overflow);
}
