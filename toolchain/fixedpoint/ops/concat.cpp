/* concat (toolchain/fixedpoint/ops/concat.py), Darknet's route: the sources stacked on the
 * channel axis in order, each brought to the concatenation's format by its alignment
 * requantize first (a source already in that format is copied as it is). */

static void concat_layer(const layer_t &L, fmap_t *fmaps) {
    const int plane = L.out_height * L.out_width;
    int first = 0;
    for (int k = 0; k < L.route_inputs; k++) {
        HLS_LOOP_TRIPCOUNT(1, ROUTE_INPUTS)
        for (int i = 0; i < L.route_channels[k] * plane; i++) {
            HLS_LOOP_TRIPCOUNT(1, MAX_CHANNELS * MAX_HEIGHT * MAX_WIDTH)
            HLS_PIPELINE
            word64_t v = fmaps[L.route_offset[k] + i];
            if (L.route_align[k])
                v = requantize_word(v, L.route_shift[k], L.out_rounding, L.out_bits, L.out_signed, L.out_overflow);
            fmaps[L.out_offset + first * plane + i] = (fmap_t)v;
        }
        first += L.route_channels[k];
    }
}
