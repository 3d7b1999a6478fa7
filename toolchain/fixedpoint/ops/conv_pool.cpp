/* conv_pool (toolchain/fixedpoint/ops/conv_pool.py), the paper's writeOutputBufMaxPool: the
 * activation on each accumulator word of an output channel's tile (`tile`, the conv's
 * OutputBuffer), then the largest of each 2x2 output tile (three comparators), so the conv's
 * full-size map is never stored. A pixel tile starts on an even row and column and is an even
 * number of words across, so no pool window straddles two tiles; window positions past the
 * conv's map are ignored, as the pool's padding is. */

static void pool_output_tile(const layer_t &L, const word64_t tile[TILE_ROWS][TILE_COLS], int to, int a, int ty, int tx,
                             int rows, int cols, fmap_t *fmaps) {
    const int plane = L.out_height * L.out_width;
    for (int pr = 0; pr < (rows + 1) / 2; pr++) {
        HLS_LOOP_TRIPCOUNT(1, TILE_ROWS / 2)
        for (int pc = 0; pc < (cols + 1) / 2; pc++) {
            HLS_LOOP_TRIPCOUNT(1, TILE_COLS / 2)
            HLS_PIPELINE
            const int py = ty / 2 + pr, px = tx / 2 + pc;
            if (py >= L.out_height || px >= L.out_width)
                continue;
            word64_t best = 0;
            int found = 0;
            for (int dy = 0; dy < 2; dy++) {
                for (int dx = 0; dx < 2; dx++) {
                    const int r = 2 * pr + dy, c = 2 * pc + dx;
                    if (r >= rows || c >= cols)
                        continue;       /* past the conv's map: the pool's padding, which never wins */
                    const word64_t acc = fit(tile[r][c], L.acc_bits, 1, L.acc_overflow);
                    const word64_t y = leaky_word(acc, L);
                    if (!found || y > best)
                        best = y;
                    found = 1;
                }
            }
            fmaps[L.out_offset + (to + a) * plane + py * L.out_width + px] = (fmap_t)best;
        }
    }
}
