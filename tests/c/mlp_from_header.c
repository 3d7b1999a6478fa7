/* The MLP core computed from the exported C header alone (tests/test_hardware_contract.py).
 *
 * Built with: gcc -std=c99 -Wall -Wextra -pedantic -Werror -DCORE_HEADER='"<name>.h"'
 * Reads samples from stdin, BUS_WORDS_PER_SAMPLE codes per line, and prints for each the
 * class and the output accumulators: "class acc2_0 acc2_1 ...". Every number of the
 * arithmetic comes from the header's constants; nothing here knows the trained network. */
#include <stdio.h>
#include <stdint.h>
#include CORE_HEADER

static int64_t shift_round(int64_t x, int shift, int rounding)
{
    int64_t floor_part, rest, half;
    if (shift <= 0)
        return x * ((int64_t)1 << -shift);
    floor_part = x >= 0 ? x >> shift : -((-x + ((int64_t)1 << shift) - 1) >> shift);
    rest = x - floor_part * ((int64_t)1 << shift);
    half = (int64_t)1 << (shift - 1);
    switch (rounding) {
    case ROUNDING_FLOOR: return floor_part;
    case ROUNDING_HALF_UP: return floor_part + (rest >= half);
    case ROUNDING_HALF_EVEN: return floor_part + (rest > half || (rest == half && (floor_part & 1)));
    default: return x >= 0 ? floor_part : -((-x) >> shift);          /* ROUNDING_TOWARD_ZERO */
    }
}

static int64_t fit(int64_t x, int64_t lo, int64_t hi, int bits, int is_signed, int overflow)
{
    int64_t span = (int64_t)1 << bits;
    if (x >= lo && x <= hi)
        return x;
    if (overflow == OVERFLOW_SATURATE)
        return x < lo ? lo : hi;
    x = ((x % span) + span) % span;
    return is_signed && x > hi ? x - span : x;
}

#define FIT(x, T) fit((x), T##_MIN, T##_MAX, T##_BITS, T##_SIGNED, T##_OVERFLOW)

int main(void)
{
    int codes[OP_HIDDEN_INPUTS];
    int64_t x[OP_HIDDEN_INPUTS], acc1[OP_HIDDEN_OUTPUTS], address[OP_HIDDEN_OUTPUTS], h[OP_HIDDEN_OUTPUTS];
    int64_t acc2[OP_OUTPUT_OUTPUTS];
    int i, j, k, best;
    for (;;) {
        for (i = 0; i < OP_HIDDEN_INPUTS; i++)
            if (scanf("%d", &codes[i]) != 1)
                return 0;
        for (i = 0; i < OP_HIDDEN_INPUTS; i++)
            x[i] = FIT((int64_t)codes[i] - OP_CENTRE_OFFSET, X);
        for (j = 0; j < OP_HIDDEN_OUTPUTS; j++)
            acc1[j] = FIT(shift_round(BIAS1[j], OP_HIDDEN_BIAS_SHIFT, ACC1_ROUNDING), ACC1);
        for (i = 0; i < OP_HIDDEN_INPUTS; i++)           /* one input per clock, every MAC at once */
            for (j = 0; j < OP_HIDDEN_OUTPUTS; j++)
                acc1[j] = FIT(acc1[j] + x[i] * ROM1[i * OP_HIDDEN_OUTPUTS + j], ACC1);
        for (j = 0; j < OP_HIDDEN_OUTPUTS; j++) {
            address[j] = FIT(shift_round(acc1[j], OP_SHIFT_SHIFT, ADDRESS_ROUNDING), ADDRESS);
            h[j] = ROM3[address[j] < 0 ? address[j] + OP_SIGMOID_DEPTH : address[j]];
        }
        for (k = 0; k < OP_OUTPUT_OUTPUTS; k++)
            acc2[k] = FIT(shift_round(BIAS2[k], OP_OUTPUT_BIAS_SHIFT, ACC2_ROUNDING), ACC2);
        for (j = 0; j < OP_OUTPUT_INPUTS; j++)
            for (k = 0; k < OP_OUTPUT_OUTPUTS; k++)
                acc2[k] = FIT(acc2[k] + h[j] * ROM2[j * OP_OUTPUT_OUTPUTS + k], ACC2);
        best = 0;
        for (k = 1; k < OP_OUTPUT_OUTPUTS; k++)
            if (OP_MAX_TIES_FIRST ? acc2[k] > acc2[best] : acc2[k] >= acc2[best])
                best = k;
        printf("%d", best);
        for (k = 0; k < OP_OUTPUT_OUTPUTS; k++)
            printf(" %lld", (long long)acc2[k]);
        printf("\n");
    }
}
