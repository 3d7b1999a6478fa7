/* The detector's first layer (conv, then leaky) computed from the exported C header alone.
 *
 * Reads "H W" and then the image's C x H x W words (C, H, W order) from stdin, and prints the
 * layer's output words in the same order. Every number comes from the header: the weight and
 * bias arrays (natural order [Cout][Cin][K][K]), the conv's geometry, the bias alignment, the
 * accumulator's range, leaky's multiplier and shifts, the output's range. The test compares
 * the words with the engine's. Built with gcc -std=c99 -Wall -Wextra -pedantic -Werror.
 */
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include "accelerator.h"

#if LAYER0_ACC_ROUNDING != ROUNDING_HALF_UP || LAYER0_ROUNDING != ROUNDING_HALF_UP
#error "this program implements the half_up rounding of the recipe's default"
#endif

static int64_t floor_shift(int64_t v, int s) {        /* v * 2^-s rounded down, for any sign of v */
    int64_t d = (int64_t)1 << s, q = v / d;
    return (v % d != 0 && v < 0) ? q - 1 : q;
}

static int64_t half_up(int64_t v, int s) {            /* add half a step, then shift */
    return s > 0 ? floor_shift(v + ((int64_t)1 << (s - 1)), s) : v * ((int64_t)1 << -s);
}

static int64_t clamp(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : v > hi ? hi : v; }

int main(void) {
    int h, w;
    if (scanf("%d %d", &h, &w) != 2) return 2;
    const int cin = OP_LAYER0_CONV_IN_CHANNELS, cout = OP_LAYER0_CONV_OUT_CHANNELS, k = OP_LAYER0_CONV_KERNEL;
    const int stride = OP_LAYER0_CONV_STRIDE, top = OP_LAYER0_CONV_PAD_TOP, left = OP_LAYER0_CONV_PAD_LEFT;
    const int hout = (h + top + OP_LAYER0_CONV_PAD_BOTTOM - k) / stride + 1;
    const int wout = (w + left + OP_LAYER0_CONV_PAD_RIGHT - k) / stride + 1;
    long *image = malloc(sizeof(long) * (size_t)cin * h * w);
    if (!image) return 2;
    for (long i = 0; i < (long)cin * h * w; i++)
        if (scanf("%ld", &image[i]) != 1) return 2;
    for (int co = 0; co < cout; co++) {
        int64_t preload = clamp(half_up(LAYER0_BIAS[co], OP_LAYER0_CONV_BIAS_SHIFT), LAYER0_ACC_MIN, LAYER0_ACC_MAX);
        for (int oy = 0; oy < hout; oy++)
            for (int ox = 0; ox < wout; ox++) {
                int64_t acc = preload;
                for (int ci = 0; ci < cin; ci++)
                    for (int ky = 0; ky < k; ky++)
                        for (int kx = 0; kx < k; kx++) {
                            int iy = oy * stride - top + ky, ix = ox * stride - left + kx;
                            if (iy >= 0 && iy < h && ix >= 0 && ix < w)
                                acc += image[((long)ci * h + iy) * w + ix] * LAYER0_WEIGHT[((co * cin + ci) * k + ky) * k + kx];
                        }
                acc = clamp(acc, LAYER0_ACC_MIN, LAYER0_ACC_MAX);
                int64_t t = acc >= 0 ? acc * ((int64_t)1 << OP_LAYER0_LEAKY_SLOPE_SHIFT) : acc * OP_LAYER0_LEAKY_MULTIPLIER;
                printf("%ld\n", (long)clamp(half_up(t, OP_LAYER0_LEAKY_SHIFT), LAYER0_MIN, LAYER0_MAX));
            }
    }
    free(image);
    return 0;
}
