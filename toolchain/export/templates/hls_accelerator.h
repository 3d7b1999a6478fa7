/* The detector's accelerator in synthesizable C++ (Vitis HLS): the record of one layer and
 * the top function. toolchain (generated, do not edit); the layer table that drives it is
 * hls_layers.h, made from the exported header and manifest.json.
 *
 * Every word is a fixed-width integer: feature maps in fmap_t (FMAP_BITS), every product,
 * sum and shift in 64 bits (word64_t), which no exported accumulator passes (the manifest
 * states each sum's bound). Pragmas are written HLS_PIPELINE, HLS_UNROLL, ... so that a C++
 * compiler without the HLS headers reads none of them (no unknown-pragma warning under
 * -Wall -Werror); Vitis HLS defines __SYNTHESIS__ and reads each as its #pragma HLS.
 * hls_layers.h includes this file after the sizes it uses (FMAP_BITS, ROUTE_INPUTS,
 * WEIGHT_BYTES, FMAP_WORDS): include hls_layers.h, not this one. */
#ifndef HLS_ACCELERATOR_H
#define HLS_ACCELERATOR_H

#include <stdint.h>

#ifdef __SYNTHESIS__
#define HLS_PRAGMA(text) _Pragma(#text)
#define COUNT_TRIP()
#else
#define HLS_PRAGMA(text)
extern unsigned long long accelerator_trips;     /* C simulation only: product-array clocks */
#define COUNT_TRIP() (accelerator_trips++)
#endif
#define HLS_PIPELINE HLS_PRAGMA(HLS PIPELINE II=1)
#define HLS_UNROLL HLS_PRAGMA(HLS UNROLL)
#define HLS_ARRAY_PARTITION(array) HLS_PRAGMA(HLS ARRAY_PARTITION variable=array complete dim=0)
#define HLS_LOOP_TRIPCOUNT(low, high) HLS_PRAGMA(HLS LOOP_TRIPCOUNT min=low max=high)

typedef int64_t word64_t;
#if FMAP_BITS <= 16
typedef int16_t fmap_t;
#else
typedef int32_t fmap_t;
#endif

enum { LAYER_CONV = 0, LAYER_MAXPOOL = 1, LAYER_UPSAMPLE = 2, LAYER_CONCAT = 3 };
enum { ACTIVATION_LEAKY = 0, ACTIVATION_LINEAR = 1 };

/* One row of the layer table: offsets are words of the feature-map memory (fmaps) and bytes
 * of weights.bin; every shift is a right shift (negative: left), rounding and overflow are the
 * header's ROUNDING_* and OVERFLOW_* codes. */
struct layer_t {
    int kind;
    int in_offset, in_channels, in_height, in_width;
    int out_offset, out_channels, out_height, out_width;      /* the stored map */
    int out_bits, out_signed, out_rounding, out_overflow;     /* its format */
    /* conv: the kernel, the conv's own map (before a fused pool), the parameters in weights.bin */
    int kernel, stride, pad_top, pad_left, pad_bottom, pad_right, conv_height, conv_width;
    long long weight_offset; int weight_bytes, weight_signed;  /* U' of a Winograd layer */
    long long bias_offset; int bias_bytes, bias_signed;
    int bias_shift, bias_rounding;                          /* preload = fit(round(bias >> shift)) */
    int acc_bits, acc_overflow;                             /* the accumulator (signed), and the preload */
    int winograd, u_bits, v_bits, m_bits;
    int activation, leaky_multiplier, leaky_shift, out_shift;
    int pool;                                               /* 1: the fused 2x2 stride-2 max-pool */
    /* maxpool and upsample */
    int pool_size, pool_stride, pool_pad_top, pool_pad_left, up_stride;
    /* concat: each source's offset, channels, and its alignment (a requantize by route_shift) */
    int route_inputs;
    int route_offset[ROUTE_INPUTS], route_channels[ROUTE_INPUTS], route_align[ROUTE_INPUTS],
        route_shift[ROUTE_INPUTS];
};

/* The whole network on the image at FMAP_IMAGE_OFFSET; the heads are then at their offsets. */
void accelerator(const uint8_t blob[WEIGHT_BYTES], fmap_t fmaps[FMAP_WORDS]);
/* One layer, from its row of the table or a copy of it on a smaller map (the test bench's layer vectors). */
void accelerator_layer(const layer_t &row, const uint8_t blob[WEIGHT_BYTES], fmap_t fmaps[FMAP_WORDS]);

#endif /* HLS_ACCELERATOR_H */
