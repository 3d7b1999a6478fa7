"""Inputs are size-checked before anything large is allocated (issue 8, class 3).

Image headers are read against OpenCV's own encoder and decoder (every format it writes, at
odd sizes, and hand-made ones it reads); an image above the pixel limit, a damaged header or
a format the toolchain does not accept is refused with one line before `cv2.imdecode` is
reached. A Darknet cfg's parameters and feature maps are counted from the text and checked
against the limits before any layer is built.
"""

import io
import json
import struct
import tracemalloc
import zlib

import cv2
import numpy as np
import pytest
import torch

from toolchain.data import image_folder
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.coco_labels import read_coco
from toolchain.data.labelled_image import LabelledImage
from toolchain.data.labelme_labels import read_labelme
from toolchain.data.yolo_labels import read_yolo
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, image_problem, read_image
from toolchain.data.image_header import JPEG_SOF, image_size
from toolchain.errors import UserError
from toolchain.features.shape_encoder import encode_file
from toolchain.models.darknet import DarknetModel, count_parameters
from toolchain.models.darknet_cfg import model_size, parse_cfg, read_cfg, scale_width, set_classes, set_input_size
from toolchain.plots import detection_examples
from conftest import STOCK_CFG as STOCK

needs_stock = pytest.mark.skipif(not STOCK.exists(), reason="needs shared/reference/darknet-yolov3-tiny.cfg")

W, H = 37, 23
PICTURE = np.random.default_rng(8).integers(0, 256, (H, W, 3), dtype=np.uint8)


def encoded(ext: str, image=PICTURE, params=()) -> bytes:
    ok, data = cv2.imencode(ext, image, list(params))
    assert ok
    return data.tobytes()


def decoded_shape(data: bytes) -> tuple:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return image.shape[1], image.shape[0]


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_claiming(width: int, height: int) -> bytes:
    """A PNG of a few bytes whose IHDR claims width x height (its IDAT is a stored deflate block)."""
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + png_chunk(b"IDAT", zlib.compress(b"\0" * 6, 0)) + png_chunk(b"IEND", b""))


def tiff(order: str, size_type: int) -> bytes:
    """An uncompressed RGB TIFF of PICTURE in byte order `order`, width/height tags of `size_type`."""
    pixels = np.ascontiguousarray(PICTURE[:, :, ::-1]).tobytes()
    entries = [(256, size_type, W), (257, size_type, H), (258, 3, 8), (259, 3, 1), (262, 3, 2), (273, 4, 8),
               (277, 3, 3), (278, 3, H), (279, 4, len(pixels))]
    directory = struct.pack(order + "H", len(entries))
    for tag, kind, value in entries:
        held = struct.pack(order + "HH", value, 0) if kind == 3 else struct.pack(order + "I", value)
        directory += struct.pack(order + "HHI", tag, kind, 1) + held
    magic = b"II*\x00" if order == "<" else b"MM\x00*"
    return magic + struct.pack(order + "I", 8 + len(pixels)) + pixels + directory + struct.pack(order + "I", 0)


def jpeg_with_segments(data: bytes) -> bytes:
    """`data` with a 64 KiB EXIF APP1, a comment and fill bytes between SOI and its own segments."""
    tiff_header = b"II*\x00" + struct.pack("<IHI", 8, 0, 0)
    exif = b"Exif\x00\x00" + tiff_header + bytes(65533 - 6 - len(tiff_header))
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + len(exif)) + exif
    comment = b"\xff\xfe" + struct.pack(">H", 7) + b"hello"
    return data[:2] + app1 + comment + b"\xff\xff" + data[2:]


# ---- image_size -----------------------------------------------------------------------------

@pytest.mark.parametrize("ext, params, marker", [
    (".jpg", (), b"\xff\xc0"),
    (".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1), b"\xff\xc2"),
    (".png", (), b"IHDR"),
    (".bmp", (), b"BM"),
    (".tif", (), b"II*\x00"),
    (".webp", (cv2.IMWRITE_WEBP_QUALITY, 80), b"VP8 "),
    (".webp", (cv2.IMWRITE_WEBP_QUALITY, 101), b"VP8L"),
])
def test_image_size_of_what_opencv_writes(ext, params, marker):
    data = encoded(ext, params=params)
    assert marker in data
    assert image_size(data) == image_size(io.BytesIO(data)) == decoded_shape(data) == (W, H)


def test_image_size_of_a_webp_with_alpha_and_a_tall_tiff():
    data = encoded(".webp", np.dstack([PICTURE, PICTURE[:, :, 0]]), (cv2.IMWRITE_WEBP_QUALITY, 80))
    assert data[12:16] == b"VP8X" and image_size(data) == decoded_shape(data) == (W, H)
    tall = encoded(".tif", np.zeros((700, 3, 3), np.uint8))       # its directory lies after the pixels
    assert image_size(io.BytesIO(tall)) == decoded_shape(tall) == (3, 700)


@pytest.mark.parametrize("order, size_type", [("<", 3), ("<", 4), (">", 3), (">", 4)])
def test_tiff_either_byte_order_short_or_long_sizes(order, size_type):
    data = tiff(order, size_type)
    assert image_size(data) == decoded_shape(data) == (W, H)


def test_bmp_top_down_and_core_header():
    bottom_up = encoded(".bmp")
    offset, header = struct.unpack_from("<II", bottom_up, 10)
    assert header == 40
    row = (3 * W + 3) // 4 * 4
    rows = [bottom_up[offset + k * row:offset + (k + 1) * row] for k in range(H)]
    top_down = bottom_up[:22] + struct.pack("<i", -H) + bottom_up[26:offset] + b"".join(rows[::-1])
    assert image_size(top_down) == (W, H)
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(top_down, np.uint8), cv2.IMREAD_COLOR), PICTURE)
    # OS/2's 12-byte BITMAPCOREHEADER: 16-bit width and height.
    core = (b"BM" + struct.pack("<IHHI", 26 + H * row, 0, 0, 26) + struct.pack("<IHHHH", 12, W, H, 1, 24)
            + b"".join(rows))
    assert image_size(core) == (W, H)
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(core, np.uint8), cv2.IMREAD_COLOR), PICTURE)


def test_jpeg_frame_after_long_segments_and_every_sof_marker():
    data = jpeg_with_segments(encoded(".jpg"))
    assert decoded_shape(data) == (W, H)                  # OpenCV reads it: the segments are well-formed
    assert image_size(io.BytesIO(data)) == image_size(data) == (W, H)
    assert image_size(data[:4096]) is None                # the frame header lies beyond these bytes
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    frame = struct.pack(">HBHHB", 11, 8, H, W, 1) + b"\x01\x11\x00"
    assert len(JPEG_SOF) == 13
    for marker in JPEG_SOF:
        assert image_size(b"\xff\xd8" + app0 + bytes([0xFF, marker]) + frame) == (W, H)
    for marker in (0xC4, 0xC8, 0xCC):                     # DHT, JPG, DAC: not frame headers
        tables = bytes([0xFF, marker]) + struct.pack(">H", 4) + b"\0\0"
        assert image_size(b"\xff\xd8" + app0 + tables + b"\xff\xda" + struct.pack(">H", 8) + bytes(6)) is None


def test_truncated_and_malformed_headers():
    jpeg, png, bmp, tif = (encoded(ext) for ext in (".jpg", ".png", ".bmp", ".tif"))
    webp, lossless = encoded(".webp", params=(cv2.IMWRITE_WEBP_QUALITY, 80)), encoded(".webp")
    directory = struct.unpack_from("<I", tif, 4)[0]
    # Bytes each header needs: PNG to IHDR's height, JPEG to SOF0's width, BMP to its height,
    # TIFF to the end of the first directory's entries, VP8 and VP8L to their heights.
    needs = {".png": (png, 24), ".jpg": (jpeg, jpeg.index(b"\xff\xc0") + 9), ".bmp": (bmp, 26),
             ".tif": (tif, directory + 2 + 12 * struct.unpack_from("<H", tif, directory)[0]), ".webp": (webp, 30),
             "VP8L": (lossless, 25)}
    for ext, (data, need) in needs.items():
        assert image_size(data[:need]) == (W, H), ext
        for n in (0, 1, 2, 8, 12, need - 1):
            assert image_size(data[:n]) is None, (ext, n)
            assert image_size(io.BytesIO(data[:n])) is None, (ext, n)
    assert image_size(b"\xff\xd8\xff\xe0\x00\x01") is None               # a segment length below 2
    assert image_size(b"\xff\xd8\x00\x00\x00\x00") is None               # no marker after SOI
    assert image_size(png_claiming(0, 5)) is None                        # a zero width
    assert image_size(b"RIFF\0\0\0\0WEBPVP8 " + bytes(14)) is None         # no VP8 start code
    assert image_size(b"not an image at all") is None


@pytest.mark.parametrize("ext, picture", [(".ppm", PICTURE), (".hdr", PICTURE.astype(np.float32))])
def test_other_formats_opencv_reads_are_refused(tmp_path, ext, picture):
    data = encoded(ext, picture)
    assert decoded_shape(data) == (W, H)                  # OpenCV would decode it, whatever its suffix
    assert image_size(data) is None
    path = tmp_path / "renamed.jpg"
    path.write_bytes(data)
    image, problem = read_image(path)
    assert image is None and problem.startswith(f"{path}: not a readable image") and "\n" not in problem


# ---- read_image and its callers ---------------------------------------------------------------

@pytest.fixture
def no_decoding(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("cv2.imdecode was reached")
    monkeypatch.setattr(cv2, "imdecode", refuse)


def test_a_tiny_png_claiming_60000_squared_is_refused_from_its_header(tmp_path, no_decoding):
    data = png_claiming(60000, 60000)
    assert len(data) == 74 and image_size(data) == (60000, 60000)
    path = tmp_path / "x.png"
    path.write_bytes(data)
    reason = f"{path}: 60000 x 60000 pixels is more than limits.image_pixels (50000000)"
    assert read_image(path) == (None, reason)
    assert image_problem(path) == reason
    (tmp_path / "y.png").write_bytes(png_claiming(30000, 30000))   # one OpenCV itself would decode
    assert image_problem(tmp_path / "y.png").endswith("30000 x 30000 pixels is more than limits.image_pixels "
                                                      "(50000000)")
    assert DEFAULT_MAX_PIXELS == 50_000_000


def test_damaged_headers_are_refused_before_decoding(tmp_path, no_decoding):
    data = encoded(".png")
    (tmp_path / "cut.png").write_bytes(data[:20])
    (tmp_path / "empty.jpg").write_bytes(b"")
    assert image_problem(tmp_path / "cut.png").startswith(f"{tmp_path / 'cut.png'}: not a readable image")
    assert image_problem(tmp_path / "empty.jpg") == f"{tmp_path / 'empty.jpg'}: empty file"


def test_the_pixel_limit_is_a_keyword(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(encoded(".png"))
    assert read_image(path, max_pixels=W * H)[1] is None
    np.testing.assert_array_equal(read_image(path, max_pixels=W * H)[0], PICTURE)
    assert image_problem(path, max_pixels=W * H - 1) == (
        f"{path}: {W} x {H} pixels is more than limits.image_pixels ({W * H - 1})")


def test_a_file_larger_than_any_image_within_the_limit_is_not_read_in(tmp_path, monkeypatch, no_decoding):
    monkeypatch.setattr(image_folder, "SPARE_BYTES", 0)     # the real allowance is 64 MiB more
    path = tmp_path / "a.png"
    path.write_bytes(encoded(".png") + bytes(16 * W * H))
    assert image_problem(path, max_pixels=W * H) == (
        f"{path}: {path.stat().st_size} bytes is more than an image within limits.image_pixels ({W * H}) takes")


def test_an_opencv_error_is_one_line(tmp_path, monkeypatch):
    path = tmp_path / "a.png"
    path.write_bytes(encoded(".png"))

    def fail(*args):
        raise cv2.error("OpenCV(4.x) loadsave.cpp:79: error: (-215:Assertion failed) pixels <= LIMIT in "
                        "function 'validateInputImageSize'\n")
    monkeypatch.setattr(cv2, "imdecode", fail)
    image, problem = read_image(path)
    assert image is None and problem == (f"{path}: not a readable image (OpenCV: (-215:Assertion failed) "
                                         f"pixels <= LIMIT in function 'validateInputImageSize')")


def test_every_image_reader_takes_the_limit(tmp_path):
    small = W * H - 1
    root = tmp_path / "set"
    (root / "images/train").mkdir(parents=True)
    (root / "images/train/a.png").write_bytes(encoded(".png"))
    (root / "data.yaml").write_text("names: [blank]\ntrain: images/train\n")
    image = (root / "images/train/a.png").resolve()
    over = f"{image}: {W} x {H} pixels is more than limits.image_pixels ({small})"

    assert len(read_yolo(root, "train")[0]) == 1
    samples, problems = read_yolo(root, "train", max_pixels=small)
    assert samples == [] and problems == [f"{over} (image skipped)"]

    (root / "images/train/a.json").write_text(json.dumps({"imagePath": "a.png", "shapes": []}))
    samples, problems = read_labelme(root / "images", ["blank"], max_pixels=small)
    assert samples == [] and problems == [f"{(root / 'images/train/a.json').resolve()}: {over} (image skipped)"]

    coco = {"images": [{"id": 1, "file_name": "a.png"}], "annotations": [], "categories": [{"id": 1, "name": "blank"}]}
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    samples, problems = read_coco(tmp_path / "coco.json", root / "images/train", max_pixels=small)
    assert samples == [] and problems == [f"{tmp_path / 'coco.json'}: images[0]: {over} (image skipped)"]

    sample = LabelledImage(image, np.zeros((0, 4), np.float32), np.zeros(0, np.int64))
    assert len(DetectionImages([sample], 32, 32)) == 1
    with pytest.raises(UserError, match=r"pixels is more than limits.image_pixels"):
        DetectionImages([sample], 32, 32, max_pixels=small)

    assert encode_file((image, {}, 0, [0, 0], small)) == (None, over, True, None)

    drawn, boxes, truths = tmp_path / "drawn.jpg", [np.zeros((0, 6))], [np.zeros((0, 5))]
    detection_examples([sample], boxes, truths, ["blank"], drawn, max_pixels=small)
    assert not drawn.exists()                             # its one image is refused: nothing to draw
    detection_examples([sample], boxes, truths, ["blank"], drawn)
    assert drawn.exists()


# ---- Darknet cfg sizes ----------------------------------------------------------------------

@needs_stock
def test_parameter_count_from_the_cfg_matches_the_built_model():
    sections = read_cfg(STOCK)
    assert model_size(sections).parameters == 8_852_366 == count_parameters(DarknetModel(sections))
    assert model_size(set_classes(sections, 1)).parameters == 8_669_876
    # 608 x 608, the size the default limits are derived from: the largest map is layer 0's 16 x 608 x 608.
    at_608 = model_size(set_input_size(sections, 608, 608))
    assert (at_608.parameters, at_608.feature_map_elements, at_608.largest_feature_map) == \
        (8_852_366, 17_509_222, 16 * 608 * 608)


@needs_stock
def test_feature_map_count_matches_the_outputs_of_a_forward_pass():
    sections = set_input_size(scale_width(set_classes(read_cfg(STOCK), 2), 0.125), 96, 64)
    model = DarknetModel(sections)
    sizes = []
    for layer in model.layers:
        layer.register_forward_hook(lambda module, inputs, output: sizes.append(output[0].numel()))
    with torch.no_grad():
        model(torch.zeros(1, 3, 64, 96))
    counted = model_size(sections)
    assert counted.feature_map_elements == sum(sizes) and counted.largest_feature_map == max(sizes)
    assert counted.layer_elements == tuple(sizes) and counted.parameters == count_parameters(model)


TINY_CFG = "[net]\nwidth=4\nheight=4\nchannels=1\n[convolutional]\nfilters=2\nsize=3\npad=1\nactivation=leaky\n" \
           "[maxpool]\nsize=2\nstride=2\n"


def test_model_size_by_hand():
    counted = model_size(parse_cfg(TINY_CFG))
    # conv: 2 x 1 x 3 x 3 weights + 2 biases; maps 2 x 4 x 4 then 2 x 2 x 2
    assert (counted.parameters, counted.feature_map_elements, counted.largest_feature_map) == (20, 40, 32)


@pytest.fixture
def no_layers(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a layer was built")
    monkeypatch.setattr(torch.nn, "Conv2d", refuse)
    monkeypatch.setattr(torch.nn, "BatchNorm2d", refuse)


def refused_cheaply(text: str, source: str = "x.cfg", **limits) -> str:
    """The UserError message of building `text`, which must come with under 1 MB of Python allocations."""
    tracemalloc.start()
    try:
        with pytest.raises(UserError) as raised:
            DarknetModel(parse_cfg(text, source), **limits)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20, peak
    assert len(raised.value.problems) == 1
    return raised.value.problems[0]


@needs_stock
def test_absurd_filters_are_refused_before_any_layer(no_layers):
    text = STOCK.read_text()
    line = text.splitlines().index("filters=16") + 1
    message = refused_cheaply(text.replace("filters=16", "filters=2000000000", 1))
    assert message.startswith(f"x.cfg:{line}: [convolutional] (layer 0) filters=2000000000 ")
    assert message.endswith("parameters is more than limits.model_parameters (200000000)")


@needs_stock
def test_absurd_input_sizes_are_refused_before_any_layer(no_layers):
    text = STOCK.read_text()
    line = text.splitlines().index("width=416") + 1
    wide = text.replace("width=416", "width=100000", 1)
    for cfg in (wide, wide.replace("height=416", "height=100000", 1)):
        message = refused_cheaply(cfg)
        assert f"input of [net] (x.cfg:{line})" in message
        assert message.endswith("feature-map elements per image is more than limits.feature_map_elements (500000000)")


@needs_stock
def test_the_model_limits_are_keywords():
    sections = read_cfg(STOCK)
    counted = model_size(sections)
    DarknetModel(sections, max_parameters=counted.parameters, max_feature_map_elements=counted.feature_map_elements)
    with pytest.raises(UserError, match=rf"{counted.parameters} parameters is more than limits.model_parameters "
                                        rf"\({counted.parameters - 1}\)"):
        DarknetModel(sections, max_parameters=counted.parameters - 1)
    with pytest.raises(UserError, match=r"feature-map elements per image is more than limits.feature_map_elements "
                                        rf"\({counted.feature_map_elements - 1}\)"):
        DarknetModel.from_cfg_text(STOCK.read_text(), max_feature_map_elements=counted.feature_map_elements - 1)


@pytest.mark.parametrize("change, bad, words", [
    ("width=4", "width=0", "[net] width=0 must be at least 1"),
    ("channels=1", "channels=-3", "[net] channels=-3 must be at least 1"),
    ("pad=1", "padding=-2", "[convolutional] padding=-2 must be at least 0"),
    ("stride=2", "stride=2\npadding=-1", "[maxpool] padding=-1 must be at least 0"),
    ("size=3", "size=-3", "[convolutional] size=-3 must be at least 1"),
])
def test_zero_and_negative_sizes_are_refused_when_the_cfg_is_read(change, bad, words):
    text = TINY_CFG.replace(change, bad, 1)
    line = text.splitlines().index(bad.split("\n")[-1]) + 1
    with pytest.raises(UserError) as raised:
        parse_cfg(text, "x.cfg")
    assert raised.value.problems == [f"x.cfg:{line}: {words}"]
