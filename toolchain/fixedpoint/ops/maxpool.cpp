/* maxpool (toolchain/fixedpoint/ops/maxpool.py): the largest word of each window's positions
 * inside the map; padded positions never win. The format is the input's. */

static void maxpool_layer(const layer_t &L, fmap_t *fmaps) {
    const int plane_in = L.in_height * L.in_width, plane_out = L.out_height * L.out_width;
    for (int c = 0; c < L.out_channels; c++) {
        HLS_LOOP_TRIPCOUNT(1, MAX_CHANNELS)
        for (int oy = 0; oy < L.out_height; oy++) {
            HLS_LOOP_TRIPCOUNT(1, MAX_HEIGHT)
            for (int ox = 0; ox < L.out_width; ox++) {
                HLS_LOOP_TRIPCOUNT(1, MAX_WIDTH)
                HLS_PIPELINE
                word64_t best = 0;
                int found = 0;
                for (int ky = 0; ky < L.pool_size; ky++) {
                    HLS_LOOP_TRIPCOUNT(1, MAX_POOL)
                    for (int kx = 0; kx < L.pool_size; kx++) {
                        HLS_LOOP_TRIPCOUNT(1, MAX_POOL)
                        const int iy = oy * L.pool_stride - L.pool_pad_top + ky;
                        const int ix = ox * L.pool_stride - L.pool_pad_left + kx;
                        if (iy < 0 || iy >= L.in_height || ix < 0 || ix >= L.in_width)
                            continue;
                        const word64_t v = fmaps[L.in_offset + c * plane_in + iy * L.in_width + ix];
                        if (!found || v > best)
                            best = v;
                        found = 1;
                    }
                }
                fmaps[L.out_offset + c * plane_out + oy * L.out_width + ox] = (fmap_t)best;
            }
        }
    }
}
