/* The detector's accelerator, synthesizable C++ (toolchain @@VERSION@@; generated, do not edit).
 * Each op's C++ form comes from its module in the toolchain's op registry
 * (toolchain/fixedpoint/ops/<op>.cpp); the layer table, formats and sizes from hls_layers.h. */
#include "hls_layers.h"

#ifndef __SYNTHESIS__
unsigned long long accelerator_trips = 0;
#endif

@@OP_SOURCES@@

static void run_layer(const layer_t &L, const uint8_t *blob, fmap_t *fmaps) {
    switch (L.kind) {
    case LAYER_CONV:
        conv_layer(L, blob, fmaps);
        break;
    case LAYER_MAXPOOL:
        maxpool_layer(L, fmaps);
        break;
    case LAYER_UPSAMPLE:
        upsample_layer(L, fmaps);
        break;
    default:
        concat_layer(L, fmaps);
        break;
    }
}

void accelerator_layer(const layer_t &row, const uint8_t blob[WEIGHT_BYTES], fmap_t fmaps[FMAP_WORDS]) {
    run_layer(row, blob, fmaps);
}

void accelerator(const uint8_t blob[WEIGHT_BYTES], fmap_t fmaps[FMAP_WORDS]) {
    HLS_PRAGMA(HLS INTERFACE m_axi port=blob offset=slave bundle=weights depth=WEIGHT_BYTES)
    HLS_PRAGMA(HLS INTERFACE m_axi port=fmaps offset=slave bundle=maps depth=FMAP_WORDS)
    HLS_PRAGMA(HLS INTERFACE s_axilite port=return)
    for (int l = 0; l < LAYER_COUNT; l++)
        run_layer(LAYERS[l], blob, fmaps);
}
