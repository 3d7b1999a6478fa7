/* The fruit sorter's threshold classifier computed from the exported C header alone
 * (tests/test_fruit_pipeline.py).
 *
 * Built with: gcc -std=c99 -Wall -Wextra -pedantic -Werror -DCLASSIFIER_HEADER='"<name>.h"'
 * Reads samples from stdin, one line of feature words each, and prints for each the class
 * word and the per-class figures: "class v_0 v_1 ...". With the rule "priority" (the header
 * defines OP_VOTE_*) those are the votes, and the priority encoder decides; with "nearest"
 * (OP_DISTANCE_*) they are the distance keys, and the smallest wins. The bounds, weights and
 * ranks, their order (kind-major), the wrap rule and the tie rule come from the header;
 * nothing here knows the trained intervals. */
#include <stdio.h>
#include <stdint.h>
#include CLASSIFIER_HEADER

#ifdef OP_DISTANCE_CLASSES
#define CLASSES OP_DISTANCE_CLASSES
#define FEATURES OP_DISTANCE_FEATURES
#else
#define CLASSES OP_VOTE_CLASSES
#define FEATURES OP_VOTE_FEATURES
#endif

#ifdef OP_DISTANCE_CLASSES
static long mod(long a, long m)
{
    long r = a % m;
    return r < 0 ? r + m : r;
}
#endif

int main(void)
{
    long x[FEATURES];
    long figure[CLASSES];
    int c, f, best;
    for (;;) {
        for (f = 0; f < FEATURES; f++)
            if (scanf("%ld", &x[f]) != 1)
                return 0;
        best = 0;
        for (c = 0; c < CLASSES; c++) {
            figure[c] = 0;
            for (f = 0; f < FEATURES; f++) {
                long low = THRESHOLD_LOW[c * FEATURES + f], high = THRESHOLD_HIGH[c * FEATURES + f];
#ifdef OP_DISTANCE_CLASSES
                int angle = (OP_DISTANCE_WRAP_MASK >> f) & 1;
                int inside = (angle && low > high) ? (x[f] >= low || x[f] <= high) : (x[f] >= low && x[f] <= high);
                long steps;
                if (inside)
                    steps = 0;
                else if (angle) {
                    long up = mod(low - x[f], OP_DISTANCE_PERIOD), down = mod(x[f] - high, OP_DISTANCE_PERIOD);
                    steps = up < down ? up : down;
                } else
                    steps = low > x[f] ? low - x[f] : x[f] - high;
                figure[c] += steps * (long)THRESHOLD_WEIGHT[c * FEATURES + f];
#else
                int wraps = ((OP_VOTE_WRAP_MASK >> f) & 1) && low > high;
                figure[c] += wraps ? (x[f] >= low || x[f] <= high) : (x[f] >= low && x[f] <= high);
#endif
            }
#ifdef OP_DISTANCE_CLASSES
            figure[c] = figure[c] * CLASSES + (long)CLASS_RANK[c];
            if (figure[c] < figure[best])         /* all keys differ: the smallest is one class */
                best = c;
#else
            /* the priority encoder: a later class wins only with strictly more votes */
            if (figure[c] > figure[best] || (!OP_DECIDE_TIES_FIRST && figure[c] == figure[best]))
                best = c;
#endif
        }
        printf("%d", best);
        for (c = 0; c < CLASSES; c++)
            printf(" %ld", figure[c]);
        printf("\n");
    }
}
