/* The fruit sorter's threshold classifier computed from the exported C header alone
 * (tests/test_fruit_pipeline.py).
 *
 * Built with: gcc -std=c99 -Wall -Wextra -pedantic -Werror -DCLASSIFIER_HEADER='"<name>.h"'
 * Reads samples from stdin, OP_VOTE_FEATURES feature words per line, and prints for each
 * the class word and the votes: "class votes_0 votes_1 ...". The bounds, their order
 * (kind-major), the wrap rule and the tie rule come from the header; nothing here knows the
 * trained intervals. */
#include <stdio.h>
#include <stdint.h>
#include CLASSIFIER_HEADER

int main(void)
{
    long x[OP_VOTE_FEATURES];
    int votes[OP_VOTE_CLASSES];
    int c, f, best;
    for (;;) {
        for (f = 0; f < OP_VOTE_FEATURES; f++)
            if (scanf("%ld", &x[f]) != 1)
                return 0;
        best = 0;
        for (c = 0; c < OP_VOTE_CLASSES; c++) {
            votes[c] = 0;
            for (f = 0; f < OP_VOTE_FEATURES; f++) {
                long low = THRESHOLD_LOW[c * OP_VOTE_FEATURES + f], high = THRESHOLD_HIGH[c * OP_VOTE_FEATURES + f];
                int wraps = ((OP_VOTE_WRAP_MASK >> f) & 1) && low > high;
                votes[c] += wraps ? (x[f] >= low || x[f] <= high) : (x[f] >= low && x[f] <= high);
            }
            /* the priority encoder: a later class wins only with strictly more votes */
            if (votes[c] > votes[best] || (!OP_DECIDE_TIES_FIRST && votes[c] == votes[best]))
                best = c;
        }
        printf("%d", best);
        for (c = 0; c < OP_VOTE_CLASSES; c++)
            printf(" %d", votes[c]);
        printf("\n");
    }
}
