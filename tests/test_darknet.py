"""Darknet cfg, model, .weights and ONNX against Darknet's own semantics.

Two independent references read the cfg and .weights files the toolchain writes: OpenCV's
Darknet importer (`cv2.dnn.readNetFromDarknet`, OpenCV 4.x; OpenCV 5 removed it), and
`DarknetReference`: a literal numpy transcription of AlexeyAB/darknet's CPU inference (read_cfg, load_weights_upto, im2col +
gemm, forward_batchnorm_layer, forward_maxpool_layer, upsample_cpu, forward_route_layer,
shortcut, forward_yolo_layer, get_yolo_box). It imports nothing from the toolchain and
reads the cfg and .weights files the toolchain wrote. ONNX is checked with OpenCV's ONNX
importer and onnxruntime.
"""

import math
from pathlib import Path

import cv2
import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from toolchain.errors import UserError
from toolchain.models.darknet import (
    DarknetModel, count_parameters, export_onnx, read_darknet_weights, split_head, write_darknet_weights, yolo_decode,
)
from toolchain.models.darknet_cfg import (
    YoloHead, darknet_bflops, parse_cfg, read_cfg, remove_layers, scale_width, scaled_filters, set_classes,
    set_input_size, write_cfg, yolo_heads,
)
from conftest import STOCK_CFG as STOCK, randomised

pytestmark = pytest.mark.skipif(not STOCK.exists(), reason="needs shared/reference/darknet-yolov3-tiny.cfg")

# Layers with what Darknet can do beyond YOLOv3-tiny: grouped convs, route groups, shortcut,
# upsample scale, other activations, other maxpool geometries (odd maps, size 3, padding=).
FEATURES_CFG = """\
[net]
width=40
height=40
channels=3

[convolutional]
batch_normalize=1
filters=16
size=3
stride=1
pad=1
activation=mish

[maxpool]
size=3
stride=2

[convolutional]
filters=16
size=3
stride=1
pad=1
groups=2
activation=swish

[maxpool]
size=3
stride=1

[convolutional]
batch_normalize=1
filters=16
size=1
stride=1
pad=1
activation=relu

[shortcut]
from=-3
activation=leaky

[route]
layers=-1,2
groups=2
group_id=1

[maxpool]
size=2
stride=2

[maxpool]
size=3
stride=2
padding=1

[convolutional]
filters=8
size=3
stride=1
padding=1
activation=tanh

[upsample]
stride=2
scale=0.5

[maxpool]
size=2
stride=1

[convolutional]
batch_normalize=1
filters=12
size=3
stride=2
pad=0
padding=1

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear

[yolo]
mask=0,1
anchors=4,6,10,12,20,30
classes=4
num=3
scale_x_y=1.05
"""


# ---------------------------------------------------------------- the reference

class DarknetReference:
    """Darknet's CPU inference, transcribed loop by loop (vectorised over the free indices)."""

    def __init__(self, cfg_path: Path, weights_path: Path):
        self.sections = self.read_cfg(cfg_path)
        self.weights = np.fromfile(weights_path, dtype=np.uint8).tobytes()
        self.pos = 0

    @staticmethod
    def read_cfg(path):
        sections = []
        for line in Path(path).read_text().splitlines():
            line = "".join(line.split())  # strip(): removes every whitespace character
            if not line or line[0] in "#;":
                continue
            if line[0] == "[":
                sections.append((line, {}))
            else:
                key, _, value = line.partition("=")
                sections[-1][1][key] = value
        return sections

    def take(self, dtype, count):
        values = np.frombuffer(self.weights, dtype, count, offset=self.pos)
        self.pos += values.nbytes
        return values.astype(np.float64) if dtype == "<f4" else values

    def run(self, image):
        """image (c, h, w) -> list of (yolo input, yolo output, yolo options) per yolo layer."""
        major, minor, _ = self.take("<i4", 3)
        self.take("<i8" if (major * 10 + minor) >= 2 and major < 1000 and minor < 1000 else "<i4", 1)
        outputs, heads, x = [], [], image.astype(np.float64)
        for index, (kind, o) in enumerate(self.sections[1:]):
            if kind in ("[convolutional]", "[conv]"):
                x = self.convolutional(x, o)
            elif kind in ("[maxpool]", "[max]"):
                x = self.maxpool(x, o)
            elif kind == "[upsample]":
                x = self.upsample(x, int(o.get("stride", 2)), float(o.get("scale", 1)))
            elif kind == "[route]":
                x = self.route(outputs, index, o)
            elif kind == "[shortcut]":
                ref = int(o["from"])
                x = self.activate(x + outputs[index + ref if ref < 0 else ref], o.get("activation", "linear"))
            elif kind == "[yolo]":
                heads.append((x, self.yolo(x, o), o))
            outputs.append(x)
        assert self.pos == len(self.weights), "weights file longer than the cfg needs"
        return heads

    def convolutional(self, x, o):
        n, size, stride = int(o.get("filters", 1)), int(o.get("size", 1)), int(o.get("stride", 1))
        groups, bn = int(o.get("groups", 1)), int(o.get("batch_normalize", 0))
        padding = size // 2 if int(o.get("pad", 0)) else int(o.get("padding", 0))
        c, h, w = x.shape
        nweights = (c // groups) * n * size * size
        biases = self.take("<f4", n)
        if bn:
            scales, mean, variance = self.take("<f4", n), self.take("<f4", n), self.take("<f4", n)
        weights = self.take("<f4", nweights)
        out_h, out_w = (h + 2 * padding - size) // stride + 1, (w + 2 * padding - size) // stride + 1
        out = np.zeros((n, out_h * out_w))
        for j in range(groups):
            a = weights[j * nweights // groups:(j + 1) * nweights // groups].reshape(n // groups, -1)
            col = self.im2col(x[j * c // groups:(j + 1) * c // groups], size, stride, padding, out_h, out_w)
            out[j * n // groups:(j + 1) * n // groups] = a @ col
        if bn:
            out = (out - mean[:, None]) / np.sqrt(variance[:, None] + .000001)  # normalize_cpu
            out = out * scales[:, None]  # scale_bias
        out = out + biases[:, None]  # add_bias
        return self.activate(out.reshape(n, out_h, out_w), o.get("activation", "logistic"))

    @staticmethod
    def im2col(im, ksize, stride, pad, height_col, width_col):
        channels, height, width = im.shape
        col = np.zeros((channels * ksize * ksize, height_col * width_col))
        rows, cols = np.meshgrid(np.arange(height_col), np.arange(width_col), indexing="ij")
        for c in range(channels * ksize * ksize):
            w_offset, h_offset, c_im = c % ksize, (c // ksize) % ksize, c // ksize // ksize
            row = h_offset + rows * stride - pad  # im2col_get_pixel: row -= pad
            column = w_offset + cols * stride - pad
            inside = (row >= 0) & (column >= 0) & (row < height) & (column < width)
            values = np.where(inside, im[c_im, row.clip(0, height - 1), column.clip(0, width - 1)], 0.0)
            col[c] = values.ravel()
        return col

    @staticmethod
    def maxpool(x, o):
        stride = int(o.get("stride", 1))
        size = int(o.get("size", stride))
        pad = int(o.get("padding", size - 1))
        c, h, w = x.shape
        out_h, out_w = (h + pad - size) // stride + 1, (w + pad - size) // stride + 1
        w_offset = h_offset = -int(pad / 2)
        best = np.full((c, out_h, out_w), -np.finfo(np.float32).max)
        i, j = np.meshgrid(np.arange(out_h), np.arange(out_w), indexing="ij")
        for n in range(size):
            for m in range(size):
                cur_h, cur_w = h_offset + i * stride + n, w_offset + j * stride + m
                valid = (cur_h >= 0) & (cur_h < h) & (cur_w >= 0) & (cur_w < w)
                val = np.where(valid, x[:, cur_h.clip(0, h - 1), cur_w.clip(0, w - 1)], -np.finfo(np.float32).max)
                best = np.maximum(best, val)
        return best

    @staticmethod
    def upsample(x, stride, scale):
        c, h, w = x.shape
        j, i = np.meshgrid(np.arange(h * stride), np.arange(w * stride), indexing="ij")
        flat = x.reshape(c, -1)
        return scale * flat[:, (j // stride) * w + i // stride]

    @staticmethod
    def route(outputs, index, o):
        groups, group_id = int(o.get("groups", 1)), int(o.get("group_id", 0))
        parts, shape = [], None
        for ref in (int(v) for v in o["layers"].split(",")):
            source = outputs[index + ref if ref < 0 else ref]
            shape = source.shape[1:]
            part = source.size // groups
            parts.append(source.ravel()[part * group_id:part * (group_id + 1)])
        return np.concatenate(parts).reshape(-1, *shape)

    @staticmethod
    def activate(x, name):
        if name == "leaky":
            return np.where(x > 0, x, .1 * x)
        if name == "logistic":
            return 1 / (1 + np.exp(-x))
        if name == "relu":
            return x * (x > 0)
        if name == "tanh":
            return np.tanh(x)
        if name == "mish":  # mish_yashas: x * tanh(softplus(x)), softplus threshold 20
            softplus = np.where(x > 20, x, np.where(x < -20, np.exp(x), np.log1p(np.exp(np.minimum(x, 20)))))
            return x * np.tanh(softplus)
        if name == "swish":
            return x / (1 + np.exp(-x))
        assert name == "linear"
        return x

    @staticmethod
    def yolo(x, o):
        """forward_yolo_layer's output: logistic on x, y, objectness and classes."""
        out = x.copy()
        classes, mask = int(o["classes"]), o["mask"].split(",")
        scale_x_y = float(o.get("scale_x_y", 1))
        for n in range(len(mask)):
            base = n * (classes + 5)
            out[base:base + 2] = 1 / (1 + np.exp(-out[base:base + 2])) * scale_x_y - 0.5 * (scale_x_y - 1)
            out[base + 4:base + 5 + classes] = 1 / (1 + np.exp(-out[base + 4:base + 5 + classes]))
        return out

    @staticmethod
    def yolo_box(out, o, n, row, col, net_w, net_h):
        """get_yolo_box for anchor n of the mask at a cell."""
        classes = int(o["classes"])
        mask = [int(v) for v in o["mask"].split(",")]
        biases = [float(v) for v in o["anchors"].split(",")]
        base = n * (classes + 5)
        lh, lw = out.shape[1:]
        return (
            (col + out[base + 0, row, col]) / lw,
            (row + out[base + 1, row, col]) / lh,
            math.exp(out[base + 2, row, col]) * biases[2 * mask[n]] / net_w,
            math.exp(out[base + 3, row, col]) * biases[2 * mask[n] + 1] / net_h,
        )


# ---------------------------------------------------------------- helpers

def stock():
    return read_cfg(STOCK)




def close(actual, expected, rel=1e-4):
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    assert actual.shape == expected.shape
    scale = max(1.0, float(np.abs(expected).max()))
    assert float(np.abs(actual - expected).max()) <= rel * scale


def against_reference(sections, tmp_path, height, width, seed=0):
    sections = set_input_size(sections, width, height)  # Darknet runs at the cfg's size
    model = randomised(sections, seed)
    (tmp_path / "net.cfg").write_text(write_cfg(sections))
    write_darknet_weights(model, tmp_path / "net.weights", seen=12345)
    image = np.random.default_rng(seed).uniform(0, 1, (model.channels, height, width)).astype(np.float32)
    reference = DarknetReference(tmp_path / "net.cfg", tmp_path / "net.weights").run(image)
    with torch.no_grad():
        raw = model(torch.from_numpy(image)[None])
    assert len(raw) == len(reference) == len(model.yolo_heads)
    for head_raw, (ref_in, _, _) in zip(raw, reference):
        close(head_raw[0].numpy(), ref_in)
    return model, raw, reference


# ---------------------------------------------------------------- cfg

def test_stock_cfg_counts_match_the_paper():
    sections = stock()
    assert count_parameters(DarknetModel(sections)) == 8_852_366
    assert count_parameters(DarknetModel(set_classes(sections, 1))) == 8_669_876
    assert round(darknet_bflops(sections, 416, 416), 3) == 5.565


def test_stock_cfg_layer_indices_and_heads():
    sections = stock()
    layers = [s.type for s in sections[1:]]
    assert len(layers) == 24 and layers[16] == layers[23] == "yolo"
    assert [h.layer for h in yolo_heads(sections)] == [16, 23]
    first, second = yolo_heads(sections)
    assert first.mask == (3, 4, 5) and first.anchors == ((81, 82), (135, 169), (344, 319))
    assert second.mask == (0, 1, 2) and second.anchors == ((10, 14), (23, 27), (37, 58))
    assert first.classes == 80 and first.ignore_thresh == 0.7
    model = DarknetModel(sections)
    assert model.layers[17].sources == [13] and model.layers[20].sources == [19, 8]
    shapes = [tuple(t.shape) for t in model(torch.zeros(1, 3, 416, 416))]
    assert shapes == [(1, 255, 13, 13), (1, 255, 26, 26)]


def test_cfg_round_trip():
    sections = stock()
    text = write_cfg(sections)
    assert parse_cfg(text) == sections
    assert write_cfg(parse_cfg(text)) == text
    assert sections[1].options == {"batch_normalize": "1", "filters": "16", "size": "3", "stride": "1",
                                   "pad": "1", "activation": "leaky"}
    assert parse_cfg(FEATURES_CFG) == parse_cfg(write_cfg(parse_cfg(FEATURES_CFG)))


def test_whitespace_comments_and_aliases_read_as_darknet_does():
    text = "[net]\n width = 64 \n# c\n; c\n\n[conv]\nfilters = 8\nactivation=leaky\n[max]\nsize=2\nstride=2\n"
    sections = parse_cfg(text)
    assert [s.type for s in sections] == ["net", "convolutional", "maxpool"]
    assert sections[0].options == {"width": "64"} and sections[1].line == 6


@pytest.mark.parametrize("text, line, words", [
    ("filters=3\n[net]\n", 1, "before any [section]"),
    ("[net]\nwidth=32\n[convolutional]\nfilters\n", 4, "key=value"),
    ("[net]\n[dropout]\nprobability=.5\n", 2, "unknown or unsupported section"),
    ("[net]\n[convolutional]\nfilters=1x6\n", 3, "not a valid whole number"),
    ("[net]\n[convolutional]\nfilters=0\n", 3, "at least 1"),
    ("[net]\n[convolutional]\nfilters=8\n[route]\nlayers=-4\n", 5, "outside layers 0..0"),
    ("[net]\n[convolutional]\nfilters=8\n[route]\nlayers=1\n", 5, "points to layer 1"),
    ("[net]\n[convolutional]\nfilters=8\ndilation=2\n", 4, "dilation is not supported"),
    ("[net]\n[convolutional]\nactivation=gelu\n", 3, "activation=gelu"),
    ("[net]\n[convolutional]\nsize=3\nsize=1\n", 4, "sets size twice"),
    ("[net]\n[convolutional]\nfilters=21\n[yolo]\nmask=0,1,2\nanchors=1,2,3,4\nnum=3\n", 6, "needs 6 anchor values"),
    ("[net]\n[convolutional]\nfilters=21\n[yolo]\nmask=0,3\nanchors=1,2,3,4,5,6\nnum=3\n", 5, "mask value 3"),
    ("[net]\n[net]\n", 2, "second [net]"),
    ("[convolutional]\nfilters=2\n", 1, "starts with a [net]"),
])
def test_malformed_cfg_names_file_and_line(text, line, words):
    with pytest.raises(UserError) as caught:
        parse_cfg(text, source="bad.cfg")
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"bad.cfg:{line}: ") and words in message


def test_read_cfg_reports_missing_file(tmp_path):
    with pytest.raises(UserError, match="nope.cfg: cfg file not found"):
        read_cfg(tmp_path / "nope.cfg")


def test_model_build_reports_shape_mistakes_with_line():
    text = write_cfg(stock()).replace("filters=255", "filters=254", 1)
    with pytest.raises(UserError, match=r"^x.cfg:\d+: \[yolo\] \(layer 16\) expects 255 channels"):
        DarknetModel(parse_cfg(text, "x.cfg"))
    odd = set_input_size(stock(), 400, 400)  # 25x25 at layer 8 against 13 -> 26 upsampled
    with pytest.raises(UserError, match=r"\[route\] \(layer 20\) joins maps of different sizes: 26x26, 25x25"):
        DarknetModel(odd)


# ---------------------------------------------------------------- edits

def test_set_classes_sets_yolo_and_the_conv_before_it():
    sections = set_classes(stock(), 3)
    assert [h.classes for h in yolo_heads(sections)] == [3, 3]
    assert sections[16].get_int("filters") == sections[23].get_int("filters") == 24
    assert stock()[16].get_int("filters") == 255  # the input is not edited


def test_set_input_size_and_scale_width():
    sections = set_input_size(stock(), 320, 256)
    assert DarknetModel(sections).net_width == 320 and sections[0].get_int("height") == 256
    assert [scaled_filters(f, 0.25) for f in (16, 32, 20, 1024, 255)] == [8, 8, 8, 256, 64]
    assert scaled_filters(12, 1.0) == 16 and scaled_filters(100, 1.0) == 104  # half up to a multiple of 8
    narrow = scale_width(stock(), 0.5)
    filters = [s.get_int("filters") for s in narrow[1:] if s.type == "convolutional"]
    assert filters == [8, 16, 32, 64, 128, 256, 512, 128, 256, 255, 64, 128, 255]


def test_remove_layers_renumbers_references():
    sections = remove_layers(stock(), [1])  # the first maxpool
    routes = [s.options["layers"] for s in sections[1:] if s.type == "route"]
    assert routes == ["-4", "-1,7"]  # relative stays relative; absolute 8 becomes 7
    assert DarknetModel(sections).layers[19].sources == [18, 7]
    with pytest.raises(UserError, match=r"\[route\] \(layer 17\) reads layer 13, which is being removed"):
        remove_layers(stock(), [13])
    with pytest.raises(UserError, match="cannot remove layers \\[24\\]"):
        remove_layers(stock(), [24])


def test_removing_the_26x26_head_matches_the_paper():
    full, full_1 = stock(), set_classes(stock(), 1)
    degraded, degraded_1 = remove_layers(full, range(17, 24)), remove_layers(full_1, range(17, 24))
    model = DarknetModel(degraded)
    assert len(model.yolo_heads) == 1 and len(model.layers) == 17
    assert [tuple(t.shape) for t in model(torch.zeros(1, 3, 416, 416))] == [(1, 255, 13, 13)]
    params, params_1 = count_parameters(model), count_parameters(DarknetModel(degraded_1))
    assert (params, params_1) == (7_868_559, 7_746_978)
    assert round(darknet_bflops(degraded, 416, 416), 3) == 4.269
    assert round(100 * (1 - params / 8_852_366), 1) == 11.1
    assert round(100 * (1 - params_1 / 8_669_876), 1) == 10.6
    assert round(100 * (1 - darknet_bflops(degraded) / darknet_bflops(full))) == 23


# ---------------------------------------------------------------- model against Darknet

@pytest.mark.slow
def test_stock_model_matches_darknet_reference(tmp_path):
    against_reference(stock(), tmp_path, 96, 96)


def test_narrow_one_class_model_matches_darknet_reference(tmp_path):
    sections = set_input_size(set_classes(scale_width(stock(), 0.25), 1), 128, 128)
    against_reference(sections, tmp_path, 128, 128, seed=1)


def test_degraded_model_matches_darknet_reference(tmp_path):
    against_reference(remove_layers(scale_width(stock(), 0.25), range(17, 24)), tmp_path, 64, 96, seed=2)


def test_other_darknet_layers_match_reference(tmp_path):
    against_reference(parse_cfg(FEATURES_CFG), tmp_path, 40, 40, seed=3)
    against_reference(parse_cfg(FEATURES_CFG), tmp_path, 37, 43, seed=4)  # odd sizes everywhere


@pytest.mark.slow
def test_yolo_decode_matches_darknet_get_yolo_box(tmp_path):
    # (height, width): square, and a 96 x 160 network (3 x 5 and 6 x 10 maps) where a swapped
    # width and height would show.
    for sections, height, width in ((stock(), 96, 96), (stock(), 96, 160), (parse_cfg(FEATURES_CFG), 40, 40)):
        model, raw, reference = against_reference(sections, tmp_path, height, width)
        for head, head_raw, (_, ref_out, options) in zip(model.yolo_heads, raw, reference):
            decoded = yolo_decode(head_raw, head, width, height)
            planes = split_head(torch.from_numpy(ref_out)[None], head)
            close(decoded.objectness, planes[..., 4])
            close(decoded.class_probs, planes[..., 5:])
            rows, cols = ref_out.shape[1:]
            for n, row, col in ((0, 0, 0), (len(head.mask) - 1, 1, 2), (1, 2, 1), (1, rows - 1, cols - 1)):
                expected = DarknetReference.yolo_box(ref_out, options, n, row, col, width, height)
                close(decoded.boxes[0, n, row, col], expected)


def test_yolo_decode_by_hand():
    head = yolo_heads(stock())[1]  # 26x26 head, anchors (10,14), (23,27), (37,58)
    raw = torch.zeros(1, 255, 26, 26)
    raw[0, 85 + 0, 3, 5] = 0.0        # anchor 1, tx: sigmoid 0.5
    raw[0, 85 + 2, 3, 5] = math.log(2)  # tw: exp = 2
    raw[0, 85 + 4, 3, 5] = 10.0
    boxes, objectness, probs = yolo_decode(raw, head, 416, 416)
    assert torch.allclose(boxes[0, 1, 3, 5], torch.tensor([5.5 / 26, 3.5 / 26, 2 * 23 / 416, 27 / 416]))
    assert float(objectness[0, 1, 3, 5]) == pytest.approx(1 / (1 + math.exp(-10)), rel=1e-6)   # 0.9999546
    assert probs.shape == (1, 3, 26, 26, 80) and float(probs[0, 0, 0, 0, 0]) == 0.5  # logistic, not softmax


def test_yolo_decode_on_a_non_square_network_by_hand():
    """Width and height are not interchangeable: a 96 x 64 network with a 3-column, 2-row map."""
    head = YoloHead(layer=0, mask=(0, 1), anchors=((24, 32), (48, 16)), all_anchors=((24, 32), (48, 16)),
                    classes=1, num=2, ignore_thresh=0.7, scale_x_y=1.0)
    raw = torch.zeros(1, 2 * 6, 2, 3)           # (N, A * (5 + C), rows H = 2, columns W = 3)
    # Anchor 1 (channels 6..11) at row 1, column 2: tx 0 (sigmoid 1/2), ty log 3 (sigmoid 3/4),
    # tw log 1.5, th log 2.
    raw[0, 7, 1, 2], raw[0, 8, 1, 2], raw[0, 9, 1, 2] = math.log(3), math.log(1.5), math.log(2)
    boxes = yolo_decode(raw, head, 96, 64).boxes
    assert boxes.shape == (1, 2, 2, 3, 4)
    # cx = (2 + 1/2) / 3 columns, cy = (1 + 3/4) / 2 rows, w = 48 * 1.5 / 96, h = 16 * 2 / 64.
    assert torch.allclose(boxes[0, 1, 1, 2], torch.tensor([5 / 6, 7 / 8, 3 / 4, 1 / 2]), atol=1e-6)
    # Anchor 0 at row 0, column 0, raw zeros: cx = 0.5 / 3, cy = 0.5 / 2, w = 24 / 96, h = 32 / 64.
    assert torch.allclose(boxes[0, 0, 0, 0], torch.tensor([1 / 6, 1 / 4, 1 / 4, 1 / 2]), atol=1e-6)
    # Anchor 0 at row 1, column 1: cx = 1.5 / 3, cy = 1.5 / 2.
    assert torch.allclose(boxes[0, 0, 1, 1], torch.tensor([1 / 2, 3 / 4, 1 / 4, 1 / 2]), atol=1e-6)


def test_maxpool_size2_stride1_pads_bottom_right_with_minus_infinity():
    sections = parse_cfg("[net]\nwidth=2\nheight=2\nchannels=1\n[maxpool]\nsize=2\nstride=1\n")
    pool = DarknetModel(sections).layers[0]
    out = pool(torch.tensor([[[[-1.0, -2.0], [-3.0, -4.0]]]]))
    # Windows start at the pixel itself and run off the bottom/right edge: each output is
    # the max of the pixel and its right/lower neighbours that exist. Zero padding would
    # give [[-1, 0], [0, 0]]; top/left padding [[-1, -1], [-1, -2]].
    assert out.tolist() == [[[[-1.0, -2.0], [-3.0, -4.0]]]]
    stride2 = DarknetModel(parse_cfg("[net]\nwidth=13\nheight=13\nchannels=1\n[maxpool]\nsize=2\nstride=2\n"))
    assert stride2.layers[0](torch.zeros(1, 1, 13, 13)).shape[-2:] == (7, 7)  # (13 + 1 - 2) / 2 + 1


@pytest.mark.parametrize("size, stride, padding", [
    (2, 2, None), (2, 1, None), (3, 2, None), (3, 1, None), (3, 2, 1), (2, 1, 0),
    (4, 1, None), (3, 3, 1), (3, 3, None), (5, 2, 2), (2, 3, 1),
])
def test_maxpool_geometries_match_darknet(size, stride, padding):
    options = {"size": str(size), "stride": str(stride)} | ({} if padding is None else {"padding": str(padding)})
    text = "[net]\nwidth=11\nheight=11\nchannels=2\n[maxpool]\n" + "".join(f"{k}={v}\n" for k, v in options.items())
    pool = DarknetModel(parse_cfg(text)).layers[0]
    for height, width in ((11, 11), (12, 9), (6, 7)):
        x = np.random.default_rng(height).normal(size=(2, height, width))
        expected = DarknetReference.maxpool(x, options)
        got = pool(torch.from_numpy(x)[None])[0].numpy()
        assert got.shape == expected.shape and np.array_equal(got, expected)


def test_batch_norm_follows_darknet_rolling_average():
    model = DarknetModel(parse_cfg("[net]\nwidth=4\nheight=4\nchannels=1\n[convolutional]\n"
                                   "batch_normalize=1\nfilters=1\nsize=1\nactivation=linear\n"))
    layer = model.layers[0]
    assert layer.conv.bias is None and layer.bn.eps == 1e-5
    with torch.no_grad():
        layer.conv.weight.fill_(1.0)
        layer.bn.running_mean.fill_(2.0)
    model.train()(torch.full((2, 1, 4, 4), 7.0))
    assert math.isclose(float(layer.bn.running_mean), 0.99 * 2.0 + 0.01 * 7.0, rel_tol=1e-6)


# ---------------------------------------------------------------- .weights

def test_weights_round_trip_and_header(tmp_path):
    model = randomised(stock(), seed=5)
    write_darknet_weights(model, tmp_path / "m.weights", seen=64_000)
    assert (tmp_path / "m.weights").stat().st_size == 20 + 4 * 8_858_734  # learnable + 2 stats per BN channel
    fresh = DarknetModel(stock())
    header = read_darknet_weights(fresh, tmp_path / "m.weights")
    assert header == (0, 2, 0, 64_000, 24)  # major, minor, revision, seen, layers loaded
    for (name, a), b in zip(model.state_dict().items(), fresh.state_dict().values()):
        assert torch.equal(a, b), name


def test_old_header_with_int32_seen_reads(tmp_path):
    model = randomised(parse_cfg(FEATURES_CFG))
    write_darknet_weights(model, tmp_path / "new.weights")
    body = (tmp_path / "new.weights").read_bytes()[20:]
    old = np.array([0, 1, 0, 99], "<i4").tobytes() + body
    (tmp_path / "old.weights").write_bytes(old)
    fresh = DarknetModel(parse_cfg(FEATURES_CFG))
    assert read_darknet_weights(fresh, tmp_path / "old.weights").seen == 99
    assert torch.equal(fresh.layers[0].conv.weight, model.layers[0].conv.weight)


def test_truncated_or_too_long_weights_name_the_file(tmp_path):
    model = DarknetModel(parse_cfg(FEATURES_CFG))
    write_darknet_weights(model, tmp_path / "good.weights")
    data = (tmp_path / "good.weights").read_bytes()
    (tmp_path / "short.weights").write_bytes(data[:-10])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(UserError, match=r"short.weights: truncated at byte \d+: convolutional layer 13 needs bytes"):
        read_darknet_weights(model, tmp_path / "short.weights")
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # nothing half-loaded
    (tmp_path / "half.weights").write_bytes(data[:1000])
    with pytest.raises(UserError, match=r"half.weights: truncated at byte 1000: convolutional layer 0 needs bytes 276\.\.2004 "
                                         r"for 432 values"):  # 20 + 4 * 16 * 4 BN values, then 16x3x3x3 weights
        read_darknet_weights(model, tmp_path / "half.weights")
    (tmp_path / "long.weights").write_bytes(data + b"\0" * 8)
    with pytest.raises(UserError, match=r"long.weights: \d+ bytes, but the cfg's convolutional layers need \d+; 8 bytes"):
        read_darknet_weights(model, tmp_path / "long.weights")
    (tmp_path / "tiny.weights").write_bytes(data[:6])
    with pytest.raises(UserError, match="tiny.weights: 6 bytes is too short"):
        read_darknet_weights(model, tmp_path / "tiny.weights")
    with pytest.raises(UserError, match="absent.weights: weights file not found"):
        read_darknet_weights(model, tmp_path / "absent.weights")


@pytest.mark.parametrize("edit, size", [
    (lambda s: s, 96),                                                   # the stock cfg, 80 classes
    (lambda s: set_classes(scale_width(s, 0.25), 1), 128),               # narrow, one class
    (lambda s: remove_layers(s, range(17, 24)), 96),                     # the 26x26 head removed
])
def test_written_model_loads_in_opencv_darknet_importer_with_the_same_outputs(tmp_path, edit, size):
    sections = set_input_size(edit(stock()), size, size)
    model = randomised(sections, 3)
    (tmp_path / "n.cfg").write_text(write_cfg(sections))
    write_darknet_weights(model, tmp_path / "n.weights")
    net = cv2.dnn.readNetFromDarknet(str(tmp_path / "n.cfg"), str(tmp_path / "n.weights"))
    image = np.random.default_rng(0).uniform(0, 1, (1, 3, size, size)).astype(np.float32)
    net.setInput(image)
    # OpenCV names layer i `conv_i`; the raw heads are the convs that feed the [yolo] layers
    heads = [f"conv_{head.layer - 1}" for head in yolo_heads(sections)]
    with torch.no_grad():
        raw = model(torch.from_numpy(image))
    for got, want in zip(net.forward(heads), raw):
        close(got, want.numpy())


# ---------------------------------------------------------------- ONNX

@pytest.mark.parametrize("name, sections, height, width", [
    ("stock", stock, 96, 96),
    ("features", lambda: parse_cfg(FEATURES_CFG), 40, 48),
])
def test_onnx_export_matches_opencv_and_onnxruntime(tmp_path, name, sections, height, width):
    model = randomised(sections())
    export_onnx(model, tmp_path / "m.onnx", height, width)
    onnx.checker.check_model(onnx.load(str(tmp_path / "m.onnx")))
    image = np.random.default_rng(7).uniform(0, 1, (1, 3, height, width)).astype(np.float32)
    with torch.no_grad():
        expected = [t.numpy() for t in model(torch.from_numpy(image))]
    net = cv2.dnn.readNetFromONNX(str(tmp_path / "m.onnx"))
    net.setInput(image)
    names = [f"head{i}" for i in range(len(expected))]
    for got, want in zip(net.forward(names), expected):
        close(got, want)
    session = onnxruntime.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    for got, want in zip(session.run(names, {"images": image}), expected):
        close(got, want)
    if name == "stock":
        ops = {n.op_type for n in onnx.load(str(tmp_path / "m.onnx")).graph.node}
        assert "Pad" not in ops  # Darknet's maxpools map onto MaxPool's own padding
