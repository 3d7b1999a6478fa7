/* conv2d (toolchain/fixedpoint/ops/conv2d.py), the paper's Algorithm 1: for each output-channel
 * tile (Tcout), pixel tile (TILE_ROWS x TILE_COLS of the conv's map) and input-channel tile
 * (Tcin) the weights of the tile are loaded into WeightBuffer[Tcout][Tcin][K][K] from the
 * weight stream (weights.bin, tile after tile, the order the export stores them in) and the
 * input pixels into InputPixelBuffer[Tcin][rows][cols]; a Tcout x Tcin array of multipliers
 * adds its products into the wide accumulators OutputBuffer[Tcout][rows][cols], which were
 * pre-loaded with the aligned biases. A Winograd layer (F(2x2, 3x3), toolchain/fixedpoint/
 * winograd.py) loads U' = G' g G'^T (stored, 16 words per kernel) instead of g, transforms each
 * 4x4 input tile (V = B^T d B), multiplies elementwise and sums over the input channels into M,
 * then Y' = A^T M A and y = preload + (Y' >> 2). The accumulator saturates or wraps once, when it
 * is written out through the activation (and, fused, the 2x2 max-pool). */

static word64_t OutputBuffer[TCOUT][TILE_ROWS][TILE_COLS];
static word64_t WeightBuffer[TCOUT][TCIN][WEIGHT_TAPS][WEIGHT_TAPS];
static word64_t InputPixelBuffer[TCIN][INPUT_ROWS][INPUT_COLS];
static word64_t WinogradSum[TCOUT][TILE_ROWS / 2][TILE_COLS / 2][4][4];   /* M, summed over the input channels */

static const int WINOGRAD_BT[4][4] = {{1, 0, -1, 0}, {0, 1, 1, 0}, {0, -1, 1, 0}, {0, 1, 0, -1}};
static const int WINOGRAD_AT[2][4] = {{1, 1, 1, 0}, {0, 1, -1, -1}};

/* One word of weights.bin: little-endian, `bytes` wide, sign-extended when the parameter is signed. */
static word64_t blob_word(const uint8_t *blob, word64_t offset, word64_t index, int bytes, int is_signed) {
    uint64_t pattern = 0;
    for (int i = bytes - 1; i >= 0; i--)
        pattern = pattern * 256 + blob[offset + index * bytes + i];
    const uint64_t half = (uint64_t)1 << (8 * bytes - 1);
    if (is_signed && pattern >= half)              /* two's complement: the pattern minus 2^(8 bytes) */
        return -(word64_t)(2 * half - pattern - 1) - 1;
    return (word64_t)pattern;
}

static void load_weights(const layer_t &L, const uint8_t *blob, int to, int ti, int taps) {
    const int tiles_in = (L.in_channels + TCIN - 1) / TCIN;
    const word64_t block = (word64_t)(to / TCOUT) * tiles_in + ti / TCIN;
    const word64_t first = block * TCOUT * TCIN * taps * taps;
    for (int a = 0; a < TCOUT; a++)
        for (int b = 0; b < TCIN; b++)
            for (int ky = 0; ky < taps; ky++)
                for (int kx = 0; kx < taps; kx++) {
                    HLS_PIPELINE
                    const word64_t index = first + ((a * TCIN + b) * taps + ky) * taps + kx;
                    word64_t w = blob_word(blob, L.weight_offset, index, L.weight_bytes, L.weight_signed);
                    if (L.winograd)
                        w = fit(w, L.u_bits, 1, L.acc_overflow);     /* U' is held in u_bits */
                    WeightBuffer[a][b][ky][kx] = w;
                }
}

/* Input rows iy0.., columns ix0.. of channels ti..ti+Tcin-1: 0 outside the map (the padding) and
 * past the last input channel (the zero-padded weights multiply them). */
static void load_input(const layer_t &L, const fmap_t *fmaps, int ti, int iy0, int ix0, int in_rows, int in_cols) {
    const int plane = L.in_height * L.in_width;
    for (int b = 0; b < TCIN; b++)
        for (int r = 0; r < in_rows; r++) {
            HLS_LOOP_TRIPCOUNT(1, INPUT_ROWS)
            for (int c = 0; c < in_cols; c++) {
                HLS_LOOP_TRIPCOUNT(1, INPUT_COLS)
                HLS_PIPELINE
                const int ci = ti + b, iy = iy0 + r, ix = ix0 + c;
                const int inside = ci < L.in_channels && iy >= 0 && iy < L.in_height && ix >= 0 && ix < L.in_width;
                InputPixelBuffer[b][r][c] = inside ? (word64_t)fmaps[L.in_offset + ci * plane + iy * L.in_width + ix]
                                                   : 0;
            }
        }
}

static void direct_products(const layer_t &L, int rows, int cols) {
    for (int ky = 0; ky < L.kernel; ky++) {
        HLS_LOOP_TRIPCOUNT(1, MAX_KERNEL)
        for (int kx = 0; kx < L.kernel; kx++) {
            HLS_LOOP_TRIPCOUNT(1, MAX_KERNEL)
            for (int r = 0; r < rows; r++) {
                HLS_LOOP_TRIPCOUNT(1, TILE_ROWS)
                for (int c = 0; c < cols; c++) {
                    HLS_LOOP_TRIPCOUNT(1, TILE_COLS)
                    HLS_PIPELINE
                    COUNT_TRIP();
                    for (int a = 0; a < TCOUT; a++) {
                        HLS_UNROLL
                        word64_t sum = 0;
                        for (int b = 0; b < TCIN; b++) {     /* the adder tree */
                            HLS_UNROLL
                            sum += InputPixelBuffer[b][r * L.stride + ky][c * L.stride + kx] * WeightBuffer[a][b][ky][kx];
                        }
                        OutputBuffer[a][r][c] += sum;
                    }
                }
            }
        }
    }
}

/* V = B^T d B of each 4x4 input tile, then M += U' . V elementwise (the four parallel matrix units). */
static void winograd_products(const layer_t &L, int rows, int cols) {
    for (int ty = 0; ty < (rows + 1) / 2; ty++) {
        HLS_LOOP_TRIPCOUNT(1, TILE_ROWS / 2)
        for (int tx = 0; tx < (cols + 1) / 2; tx++) {
            HLS_LOOP_TRIPCOUNT(1, TILE_COLS / 2)
            word64_t V[TCIN][4][4];
            HLS_ARRAY_PARTITION(V)
            for (int b = 0; b < TCIN; b++) {
                HLS_UNROLL
                word64_t BtD[4][4];
                for (int i = 0; i < 4; i++)
                    for (int k = 0; k < 4; k++) {
                        word64_t s = 0;
                        for (int j = 0; j < 4; j++)
                            s += WINOGRAD_BT[i][j] * InputPixelBuffer[b][2 * ty + j][2 * tx + k];
                        BtD[i][k] = s;
                    }
                for (int i = 0; i < 4; i++)
                    for (int m = 0; m < 4; m++) {
                        word64_t s = 0;
                        for (int k = 0; k < 4; k++)
                            s += BtD[i][k] * WINOGRAD_BT[m][k];
                        V[b][i][m] = fit(s, L.v_bits, 1, L.acc_overflow);
                    }
            }
            for (int i = 0; i < 4; i++)
                for (int j = 0; j < 4; j++) {
                    HLS_PIPELINE
                    COUNT_TRIP();
                    for (int a = 0; a < TCOUT; a++) {
                        HLS_UNROLL
                        word64_t sum = 0;
                        for (int b = 0; b < TCIN; b++) {
                            HLS_UNROLL
                            sum += WeightBuffer[a][b][i][j] * V[b][i][j];
                        }
                        WinogradSum[a][ty][tx][i][j] += sum;
                    }
                }
        }
    }
}

/* M fitted into m_bits, Y' = A^T M A, and each output word preload + (Y' >> 2) (Y' is 4 x the sum). */
static void winograd_outputs(const layer_t &L, int rows, int cols) {
    for (int a = 0; a < TCOUT; a++)
        for (int ty = 0; ty < (rows + 1) / 2; ty++) {
            HLS_LOOP_TRIPCOUNT(1, TILE_ROWS / 2)
            for (int tx = 0; tx < (cols + 1) / 2; tx++) {
                HLS_LOOP_TRIPCOUNT(1, TILE_COLS / 2)
                HLS_PIPELINE
                word64_t M[4][4];
                for (int i = 0; i < 4; i++)
                    for (int j = 0; j < 4; j++)
                        M[i][j] = fit(WinogradSum[a][ty][tx][i][j], L.m_bits, 1, L.acc_overflow);
                for (int p = 0; p < 2; p++)
                    for (int q = 0; q < 2; q++) {
                        word64_t y4 = 0;
                        for (int i = 0; i < 4; i++)
                            for (int j = 0; j < 4; j++)
                                y4 += WINOGRAD_AT[p][i] * M[i][j] * WINOGRAD_AT[q][j];
                        const int r = 2 * ty + p, c = 2 * tx + q;
                        if (r < rows && c < cols)
                            OutputBuffer[a][r][c] += shift_round(y4, 2, ROUNDING_FLOOR);
                    }
            }
        }
}

static void write_output_tile(const layer_t &L, int to, int ty, int tx, int rows, int cols, fmap_t *fmaps) {
    const int plane = L.out_height * L.out_width;
    for (int a = 0; a < TCOUT; a++) {
        if (to + a >= L.out_channels)
            continue;
        if (L.pool) {
            pool_output_tile(L, OutputBuffer[a], to, a, ty, tx, rows, cols, fmaps);
            continue;
        }
        for (int r = 0; r < rows; r++) {
            HLS_LOOP_TRIPCOUNT(1, TILE_ROWS)
            for (int c = 0; c < cols; c++) {
                HLS_LOOP_TRIPCOUNT(1, TILE_COLS)
                HLS_PIPELINE
                const word64_t acc = fit(OutputBuffer[a][r][c], L.acc_bits, 1, L.acc_overflow);
                fmaps[L.out_offset + (to + a) * plane + (ty + r) * L.out_width + tx + c] =
                    (fmap_t)activation_word(acc, L);
            }
        }
    }
}

static void conv_layer(const layer_t &L, const uint8_t *blob, fmap_t *fmaps) {
    const int taps = L.winograd ? 4 : L.kernel;
    for (int to = 0; to < L.out_channels; to += TCOUT) {
        HLS_LOOP_TRIPCOUNT(1, MAX_CHANNELS / TCOUT)
        word64_t preload[TCOUT];
        for (int a = 0; a < TCOUT; a++) {
            const word64_t bias = to + a < L.out_channels
                ? blob_word(blob, L.bias_offset, to + a, L.bias_bytes, L.bias_signed) : 0;
            preload[a] = requantize_word(bias, L.bias_shift, L.bias_rounding, L.acc_bits, 1, L.acc_overflow);
        }
        for (int ty = 0; ty < L.conv_height; ty += TILE_ROWS) {
            HLS_LOOP_TRIPCOUNT(1, MAX_HEIGHT / TILE_ROWS)
            for (int tx = 0; tx < L.conv_width; tx += TILE_COLS) {
                HLS_LOOP_TRIPCOUNT(1, MAX_WIDTH / TILE_COLS)
                const int rows = L.conv_height - ty < TILE_ROWS ? L.conv_height - ty : TILE_ROWS;
                const int cols = L.conv_width - tx < TILE_COLS ? L.conv_width - tx : TILE_COLS;
                for (int a = 0; a < TCOUT; a++)
                    for (int r = 0; r < TILE_ROWS; r++)
                        for (int c = 0; c < TILE_COLS; c++) {
                            HLS_PIPELINE
                            OutputBuffer[a][r][c] = preload[a];
                        }
                if (L.winograd)
                    for (int a = 0; a < TCOUT; a++)
                        for (int i = 0; i < TILE_ROWS / 2; i++)
                            for (int j = 0; j < TILE_COLS / 2; j++)
                                for (int p = 0; p < 4; p++)
                                    for (int q = 0; q < 4; q++)
                                        WinogradSum[a][i][j][p][q] = 0;
                for (int ti = 0; ti < L.in_channels; ti += TCIN) {
                    HLS_LOOP_TRIPCOUNT(1, MAX_CHANNELS / TCIN)
                    load_weights(L, blob, to, ti, taps);
                    if (L.winograd) {
                        /* the 4x4 tiles of the rows and columns rounded up to even: their tops past the map are 0 */
                        load_input(L, fmaps, ti, ty - L.pad_top, tx - L.pad_left, 2 * ((rows + 1) / 2) + 2,
                                   2 * ((cols + 1) / 2) + 2);
                        winograd_products(L, rows, cols);
                    } else {
                        load_input(L, fmaps, ti, ty * L.stride - L.pad_top, tx * L.stride - L.pad_left,
                                   (rows - 1) * L.stride + L.kernel, (cols - 1) * L.stride + L.kernel);
                        direct_products(L, rows, cols);
                    }
                }
                if (L.winograd)
                    winograd_outputs(L, rows, cols);
                write_output_tile(L, to, ty, tx, rows, cols, fmaps);
            }
        }
    }
}
