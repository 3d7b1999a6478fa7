/* C simulation test bench of the detector's accelerator (toolchain @@VERSION@@; generated, do not edit).
 *
 *   hls_testbench network [--data DIR] [--images N] [--write-heads FILE]
 *       runs the top function on each image of DIR/vectors_in.mem (C, H, W words) and compares
 *       every word of every head with DIR/vectors_<head>.mem; --write-heads writes the heads'
 *       words (int32, little-endian, image after image, heads in table order)
 *   hls_testbench layers [--data DIR]
 *       runs each case of DIR/hls_layer_vectors.mem: a layer index, the case's geometry (input
 *       rows and columns, output's, the conv's map: a layer runs on any map up to its own), the
 *       words of its input map(s), the words its output must hold (FMAP_BITS two's complement)
 *   hls_testbench trips [--data DIR]
 *       runs the first image layer by layer, printing the product array's clocks of each layer
 *
 * weights.bin is read from DIR. The first mismatching word is printed with its layer,
 * channel, y and x; the exit status is 0 when every word matches, 1 when one differs, 2 when
 * a file cannot be read. */
#include "hls_layers.h"

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

namespace {

struct Words {
    std::vector<long long> values;
    size_t next = 0;
};

/* The words of a $readmemh file: one hex word per line, `//` comments. */
bool read_mem(const std::string &path, Words &out) {
    std::ifstream file(path);
    if (!file) {
        std::fprintf(stderr, "%s: cannot be read\n", path.c_str());
        return false;
    }
    std::string line;
    size_t number = 0;
    while (std::getline(file, line)) {
        number++;
        const size_t comment = line.find("//");
        if (comment != std::string::npos)
            line.resize(comment);
        size_t start = line.find_first_not_of(" \t\r");
        if (start == std::string::npos)
            continue;
        size_t end = line.find_last_not_of(" \t\r");
        const std::string word = line.substr(start, end - start + 1);
        char *stop = nullptr;
        const unsigned long long value = std::strtoull(word.c_str(), &stop, 16);
        if (*stop != '\0') {
            std::fprintf(stderr, "%s:%zu: %s is not a hex word\n", path.c_str(), number, word.c_str());
            return false;
        }
        out.values.push_back((long long)value);
    }
    return true;
}

long long sign_extend(long long pattern, int bits, int is_signed) {
    if (!is_signed || bits >= 64)
        return pattern;
    const long long span = 1LL << bits;
    pattern &= span - 1;
    return pattern >= span / 2 ? pattern - span : pattern;
}

bool next_word(Words &words, const std::string &path, long long &value) {
    if (words.next >= words.values.size()) {
        std::fprintf(stderr, "%s: ends after %zu words (truncated?)\n", path.c_str(), words.values.size());
        return false;
    }
    value = words.values[words.next++];
    return true;
}

bool read_blob(const std::string &dir, std::vector<uint8_t> &blob) {
    const std::string path = dir + "/weights.bin";
    std::ifstream file(path, std::ios::binary);
    if (!file) {
        std::fprintf(stderr, "%s: cannot be read\n", path.c_str());
        return false;
    }
    blob.assign(std::istreambuf_iterator<char>(file), std::istreambuf_iterator<char>());
    if (blob.size() != (size_t)WEIGHT_BYTES) {
        std::fprintf(stderr, "%s: %zu bytes, the layer table reads %lld\n", path.c_str(), blob.size(),
                     (long long)WEIGHT_BYTES);
        return false;
    }
    return true;
}

/* Where word `index` of a (C, H, W) map sits. */
void report(const char *what, const char *layer, int index, int height, int width, long long got,
            long long expected) {
    const int plane = height * width;
    std::printf("MISMATCH %s layer %s channel %d y %d x %d: got %lld, expected %lld\n", what, layer,
                index / plane, index % plane / width, index % width, got, expected);
}

int network(const std::string &dir, long images, const char *heads_out) {
    std::vector<uint8_t> blob;
    Words in;
    if (!read_blob(dir, blob) || !read_mem(dir + "/vectors_in.mem", in))
        return 2;
    std::vector<Words> expected(HEAD_COUNT);
    for (int h = 0; h < HEAD_COUNT; h++)
        if (!read_mem(dir + "/vectors_" + HEAD_NAMES[h] + ".mem", expected[h]))
            return 2;
    const long available = (long)(in.values.size() / IMAGE_WORDS);
    if (in.values.size() % IMAGE_WORDS != 0) {
        std::fprintf(stderr, "%s/vectors_in.mem: %zu words, not whole images of %d\n", dir.c_str(),
                     in.values.size(), IMAGE_WORDS);
        return 2;
    }
    if (images < 0 || images > available)
        images = available;
    std::FILE *dump = heads_out ? std::fopen(heads_out, "wb") : nullptr;
    if (heads_out && !dump) {
        std::fprintf(stderr, "%s: cannot be written\n", heads_out);
        return 2;
    }
    std::vector<fmap_t> fmaps(FMAP_WORDS, 0);
    long long mismatches = 0, compared = 0;
    double seconds = 0;
    for (long n = 0; n < images; n++) {
        for (int i = 0; i < IMAGE_WORDS; i++)
            fmaps[FMAP_IMAGE_OFFSET + i] = (fmap_t)in.values[n * IMAGE_WORDS + i];
        const auto start = std::chrono::steady_clock::now();
        accelerator(blob.data(), fmaps.data());
        seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        for (int h = 0; h < HEAD_COUNT; h++) {
            for (int i = 0; i < HEAD_WORDS[h]; i++) {
                const long long got = fmaps[HEAD_OFFSET[h] + i];
                if (dump) {
                    const int32_t word = (int32_t)got;
                    std::fwrite(&word, sizeof word, 1, dump);
                }
                const size_t at = (size_t)n * HEAD_WORDS[h] + i;
                if (at >= expected[h].values.size())
                    continue;          /* no expected words for this image: run only */
                compared++;
                const long long want = sign_extend(expected[h].values[at], HEAD_BITS[h], HEAD_SIGNED[h]);
                if (got != want) {
                    if (mismatches == 0) {
                        std::printf("image %ld: ", n);
                        report("head", HEAD_NAMES[h], i, HEAD_HEIGHT[h], HEAD_WIDTH[h], got, want);
                    }
                    mismatches++;
                }
            }
        }
    }
    if (dump)
        std::fclose(dump);
    std::printf("network: %ld images, %lld head words compared, %lld mismatches, %.4f s per image\n", images,
                compared, mismatches, images ? seconds / images : 0.0);
    return mismatches ? 1 : 0;
}

/* Each case of the layer vectors: its input maps into the memory, the layer run on the case's
 * geometry, every word of its output compared. */
int layers(const std::string &dir) {
    std::vector<uint8_t> blob;
    Words words;
    const std::string path = dir + "/hls_layer_vectors.mem";
    if (!read_blob(dir, blob) || !read_mem(path, words))
        return 2;
    std::vector<fmap_t> fmaps(FMAP_WORDS, 0);
    long long cases = 0, compared = 0, mismatches = 0;
    long long value;
    while (words.next < words.values.size()) {
        if (!next_word(words, path, value))
            return 2;
        value = sign_extend(value, FMAP_BITS, 1);
        if (value < 0 || value >= LAYER_COUNT) {
            std::fprintf(stderr, "%s: word %zu: layer %lld is not in the table\n", path.c_str(), words.next - 1, value);
            return 2;
        }
        const int l = (int)value;
        layer_t L = LAYERS[l];          /* the layer on the case's map: its geometry, the row's arithmetic */
        long long dims[6];
        for (int d = 0; d < 6; d++) {
            if (!next_word(words, path, dims[d]))
                return 2;
            dims[d] = sign_extend(dims[d], FMAP_BITS, 1);
        }
        if (dims[0] < 1 || dims[1] < 1 || dims[0] > L.in_height || dims[1] > L.in_width || dims[2] > L.out_height ||
            dims[3] > L.out_width || dims[4] > L.conv_height || dims[5] > L.conv_width) {
            std::fprintf(stderr, "%s: case %lld of layer %s is larger than the layer\n", path.c_str(), cases,
                         LAYER_NAMES[l]);
            return 2;
        }
        L.in_height = (int)dims[0];
        L.in_width = (int)dims[1];
        L.out_height = (int)dims[2];
        L.out_width = (int)dims[3];
        L.conv_height = (int)dims[4];
        L.conv_width = (int)dims[5];
        const int sources = L.kind == LAYER_CONCAT ? L.route_inputs : 1;
        for (int k = 0; k < sources; k++) {
            const int offset = L.kind == LAYER_CONCAT ? L.route_offset[k] : L.in_offset;
            const int count = L.kind == LAYER_CONCAT ? L.route_channels[k] * L.out_height * L.out_width
                                                     : L.in_channels * L.in_height * L.in_width;
            for (int i = 0; i < count; i++) {
                if (!next_word(words, path, value))
                    return 2;
                fmaps[offset + i] = (fmap_t)sign_extend(value, FMAP_BITS, 1);
            }
        }
        accelerator_layer(L, blob.data(), fmaps.data());
        const int count = L.out_channels * L.out_height * L.out_width;
        for (int i = 0; i < count; i++) {
            if (!next_word(words, path, value))
                return 2;
            const long long want = sign_extend(value, FMAP_BITS, 1);
            const long long got = fmaps[L.out_offset + i];
            compared++;
            if (got != want) {
                if (mismatches == 0) {
                    std::printf("case %lld: ", cases);
                    report("layer vector", LAYER_NAMES[l], i, L.out_height, L.out_width, got, want);
                }
                mismatches++;
            }
        }
        cases++;
    }
    std::printf("layers: %lld cases, %lld words compared, %lld mismatches\n", cases, compared, mismatches);
    if (cases != LAYER_VECTOR_CASES) {
        std::fprintf(stderr, "%s: %lld cases, the layer table says %d (another export's file?)\n", path.c_str(),
                     cases, LAYER_VECTOR_CASES);
        return 2;
    }
    return mismatches ? 1 : 0;
}

int trips(const std::string &dir) {
    std::vector<uint8_t> blob;
    Words in;
    if (!read_blob(dir, blob) || !read_mem(dir + "/vectors_in.mem", in))
        return 2;
    if (in.values.size() < (size_t)IMAGE_WORDS) {
        std::fprintf(stderr, "%s/vectors_in.mem: holds no whole image\n", dir.c_str());
        return 2;
    }
    std::vector<fmap_t> fmaps(FMAP_WORDS, 0);
    for (int i = 0; i < IMAGE_WORDS; i++)
        fmaps[FMAP_IMAGE_OFFSET + i] = (fmap_t)in.values[i];
    for (int l = 0; l < LAYER_COUNT; l++) {
        accelerator_trips = 0;
        accelerator_layer(LAYERS[l], blob.data(), fmaps.data());
        std::printf("trips %s %llu\n", LAYER_NAMES[l], accelerator_trips);
    }
    return 0;
}

}  // namespace

int main(int argc, char **argv) {
    if (argc < 2) {
        std::fprintf(stderr, "usage: %s network|layers|trips [--data DIR] [--images N] [--write-heads FILE]\n",
                     argv[0]);
        return 2;
    }
    const std::string mode = argv[1];
    std::string dir = ".";
    long images = -1;
    const char *heads_out = nullptr;
    for (int i = 2; i < argc; i++) {
        const std::string option = argv[i];
        if (i + 1 >= argc) {
            std::fprintf(stderr, "%s: %s needs a value\n", argv[0], option.c_str());
            return 2;
        }
        if (option == "--data")
            dir = argv[++i];
        else if (option == "--images")
            images = std::strtol(argv[++i], nullptr, 10);
        else if (option == "--write-heads")
            heads_out = argv[++i];
        else {
            std::fprintf(stderr, "%s: unknown option %s\n", argv[0], option.c_str());
            return 2;
        }
    }
    if (mode == "network")
        return network(dir, images, heads_out);
    if (mode == "layers")
        return layers(dir);
    if (mode == "trips")
        return trips(dir);
    std::fprintf(stderr, "%s: unknown mode %s (network, layers or trips)\n", argv[0], mode.c_str());
    return 2;
}
