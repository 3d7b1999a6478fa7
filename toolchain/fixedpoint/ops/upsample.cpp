/* upsample (toolchain/fixedpoint/ops/upsample.py): nearest neighbour, each word repeated
 * stride x stride. The format is the input's. */

static void upsample_layer(const layer_t &L, fmap_t *fmaps) {
    const int plane_in = L.in_height * L.in_width, plane_out = L.out_height * L.out_width;
    for (int c = 0; c < L.out_channels; c++) {
        HLS_LOOP_TRIPCOUNT(1, MAX_CHANNELS)
        for (int oy = 0; oy < L.out_height; oy++) {
            HLS_LOOP_TRIPCOUNT(1, MAX_HEIGHT)
            for (int ox = 0; ox < L.out_width; ox++) {
                HLS_LOOP_TRIPCOUNT(1, MAX_WIDTH)
                HLS_PIPELINE
                fmaps[L.out_offset + c * plane_out + oy * L.out_width + ox] =
                    fmaps[L.in_offset + c * plane_in + (oy / L.up_stride) * L.in_width + ox / L.up_stride];
            }
        }
    }
}
