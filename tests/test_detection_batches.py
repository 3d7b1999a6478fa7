"""Letterbox, augmentation and batches: boxes stay on their objects, exactly where no pixels move."""

import math

import cv2
import numpy as np
import pytest
import torch

from toolchain.data import detection_batches as batches, photometric
from toolchain.data.detection_batches import GREY, Augment, DetectionImages, epoch_order, letterbox_geometry
from toolchain.data.labelled_image import LabelledImage

RECT = (50, 30, 130, 70)    # x0, y0, x1, y1 pixel edges of the white rectangle in a 200 x 120 image
# Three other rectangles, so samples that are mixed up show it.
RECTS = [(50, 30, 130, 70), (10, 10, 60, 50), (120, 50, 190, 110)]


def rectangle_sample(tmp_path, name="rect.png", width=200, height=120, rect=RECT, cls=1) -> LabelledImage:
    image = np.zeros((height, width, 3), np.uint8)
    x0, y0, x1, y1 = rect
    image[y0:y1, x0:x1] = 255
    path = tmp_path / name
    cv2.imwrite(str(path), image)
    box = np.array([[(x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height]], np.float32)
    return LabelledImage(path, box, np.array([cls]), width, height)


def white_box(image: np.ndarray):
    ys, xs = np.nonzero(image.min(-1) > 150)
    return xs.min(), ys.min(), xs.max() + 1, ys.max() + 1


def label_box(labels: np.ndarray, net_w: int, net_h: int):
    _, cx, cy, w, h = labels[0]
    return np.array([(cx - w / 2) * net_w, (cy - h / 2) * net_h, (cx + w / 2) * net_w, (cy + h / 2) * net_h])


def test_letterbox_is_darknets_and_maps_boxes_back():
    # 200 x 120 into 96 x 96: width is the tighter fit (96/200 < 96/120), so 96 x (120 * 96 // 200 = 57),
    # centred (96 - 57) // 2 = 19 px down.
    box = letterbox_geometry(200, 120, 96, 96)
    assert (box.pad_x, box.pad_y, round(box.scale_y * 120)) == (0, 19, 57)
    assert (box.scale_x, box.scale_y) == (0.48, 0.475)                        # 96 / 200, 57 / 120
    # RECT in network pixels: x * 0.48, y * 0.475 + 19; and what lies beyond the image is clipped to it.
    assert np.allclose(box.to_original([[24, 33.25, 62.4, 52.25]]), [RECT])
    assert np.allclose(box.to_original([[-5, 0, 100, 96]]), [[0, 0, 200, 120]])
    # 90 x 300 into 64 x 128: height is the tighter fit, so (90 * 128 // 300 = 38) x 128, (64 - 38) // 2 = 13 px right.
    tall = letterbox_geometry(90, 300, 64, 128)
    assert (tall.pad_x, tall.pad_y) == (13, 0)


def test_letterboxed_image_and_labels_agree(tmp_path):
    data = DetectionImages([rectangle_sample(tmp_path)], 96, 96)
    image, labels = data[0]
    assert image.shape == (96, 96, 3) and image[0, 0, 0] == 127                # grey padding above
    expected = np.array([24, 33.25, 62.4, 52.25])      # RECT at x * 0.48, y * 0.475 + 19 (see above)
    assert np.abs(label_box(labels, 96, 96) - expected).max() < 1e-5
    assert np.abs(np.array(white_box(image)) - expected).max() <= 1.0


def test_augmented_boxes_still_bound_the_object(tmp_path):
    augment = Augment(flip=0.5, flip_vertical=0.5, scale=0.3, aspect=0.3, translate=0.15, hue=0.1,
                      saturation=1.5, exposure=1.3)
    data = DetectionImages([rectangle_sample(tmp_path)], 128, 96, augment, seed=3)
    flips = set()
    for epoch in range(12):
        data.set_epoch(epoch)
        image, labels = data[0]
        assert image.shape == (96, 128, 3)
        box = label_box(labels, 128, 96)
        assert np.abs(np.array(white_box(image)) - box).max() <= 1.5, epoch
        flips.add(box[0] > 64)
    assert flips == {True, False}                   # the rectangle, left of centre, is sometimes mirrored


def test_boxes_pushed_out_of_the_image_are_clipped_or_dropped(tmp_path):
    near_edge = rectangle_sample(tmp_path, rect=(2, 40, 30, 80))
    augment = Augment(flip=0, hue=0, saturation=1, exposure=1, scale=0, aspect=0, translate=0.25)
    data = DetectionImages([near_edge], 200, 120, augment, seed=0)
    seen_dropped = seen_clipped = False
    for epoch in range(30):
        data.set_epoch(epoch)
        image, labels = data[0]
        if len(labels) == 0:
            seen_dropped = True
            continue
        box = label_box(labels, 200, 120)
        assert box.min() >= 0 and box[2] <= 200 and box[3] <= 120
        assert np.abs(np.array(white_box(image)) - box).max() <= 1.5
        seen_clipped |= box[0] == 0
    assert seen_dropped and seen_clipped


def test_augmentation_is_deterministic_per_seed_epoch_and_index(tmp_path):
    samples = [rectangle_sample(tmp_path, f"{k}.png", rect=rect) for k, rect in enumerate(RECTS)]
    a = DetectionImages(samples, 64, 64, Augment(), seed=7)
    b = DetectionImages(samples[::-1], 64, 64, Augment(), seed=7)     # the middle sample keeps index 1
    a.set_epoch(2)
    b.set_epoch(2)
    first = a[1]                                   # a's first draw
    other_index = b[0]                             # b draws twice before its index 1: call order must not count
    b[2]
    again = b[1]
    assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    assert not np.array_equal(other_index[0], a[2][0])    # the same image at another index: another draw
    a.set_epoch(3)
    assert not np.array_equal(a[1][0], first[0])
    assert np.array_equal(epoch_order(10, 1, 4), epoch_order(10, 1, 4))
    assert not np.array_equal(epoch_order(10, 1, 4), epoch_order(10, 1, 5))


def test_batch_is_float_channels_last_with_indexed_targets(tmp_path):
    # 200 x 100 into 64 x 64: scale 0.32 both ways, 64 x 32 placed 16 px down: x_net = 0.32 x, y_net = 0.32 y + 16.
    rects = [(50, 25, 150, 75), (0, 0, 100, 50), (100, 50, 200, 100)]
    samples = [rectangle_sample(tmp_path, f"{k}.png", 200, 100, rect, cls=k) for k, rect in enumerate(rects)]
    data = DetectionImages(samples, 64, 64)
    images, targets = data.batch([2, 0, 1])
    assert images.shape == (3, 3, 64, 64) and images.dtype == torch.float32
    assert images.is_contiguous(memory_format=torch.channels_last)
    assert 0 <= float(images.min()) and float(images.max()) <= 1
    assert targets.shape == (3, 6) and targets[:, 0].tolist() == [0, 1, 2]
    # network boxes: rect 2 (32, 32)-(64, 48), rect 0 (16, 24)-(48, 40), rect 1 (0, 16)-(32, 32); / 64
    assert np.allclose(targets.numpy(), [[0, 2, 0.75, 0.625, 0.5, 0.25],
                                         [1, 0, 0.5, 0.5, 0.5, 0.25],
                                         [2, 1, 0.25, 0.375, 0.5, 0.25]], atol=1e-6)
    for k, index in enumerate([2, 0, 1]):                        # as the samples one by one
        image, labels = data[index]
        assert np.array_equal(np.rint(images[k].permute(1, 2, 0).numpy() * 255), image)
        assert np.allclose(targets[k, 1:].numpy(), labels[0])
    # white inside each rectangle, black beside it in the image, grey padding above
    assert images[0, :, 40, 48].tolist() == [1.0, 1.0, 1.0] and images[0, :, 20, 10].tolist() == [0.0, 0.0, 0.0]
    assert images[1, :, 32, 32].tolist() == [1.0, 1.0, 1.0] and images[1, :, 20, 10].tolist() == [0.0, 0.0, 0.0]
    assert images[2, :, 24, 16].tolist() == [1.0, 1.0, 1.0] and images[2, :, 40, 48].tolist() == [0.0, 0.0, 0.0]
    assert images[0, 0, 5, 5] == pytest.approx(127 / 255)


def test_detections_map_back_to_original_pixels():
    from toolchain.models.darknet_cfg import YoloHead
    from toolchain.models.yolo_postprocess import detections

    head = YoloHead(layer=0, mask=(0,), anchors=((32, 32),), all_anchors=((32, 32),), classes=2, num=1,
                    ignore_thresh=0.7, scale_x_y=1.0)
    raw = torch.full((1, 7, 2, 2), -10.0)
    raw[0, 0:4] = 0.0                     # every box on its cell centre, anchor-sized
    raw[0, 4, 1, 0] = 10.0                # objectness at row 1, column 0
    raw[0, 6, 1, 0] = 10.0                # class 1 there
    box = letterbox_geometry(200, 100, 64, 64)          # scale 0.32, 64 x 32 placed 16 px down
    found = detections([raw], [head], 64, 64, [box])[0]
    assert found.shape == (1, 6)
    # network box (0, 32)-(32, 64) -> original (0, 50)-(100, 150), clipped to the 100 px height
    assert np.allclose(found[0, :4], [0, 50, 100, 100]) and found[0, 5] == 1
    assert found[0, 4] == pytest.approx((1 / (1 + math.exp(-10))) ** 2, rel=1e-6)   # objectness * class prob


def test_detections_on_a_non_square_network_by_hand():
    """A 96 x 64 network: boxes are scaled by the width across and the height down, never swapped."""
    from toolchain.models.darknet_cfg import YoloHead
    from toolchain.models.yolo_postprocess import detections

    head = YoloHead(layer=0, mask=(0,), anchors=((48, 16),), all_anchors=((48, 16),), classes=1, num=1,
                    ignore_thresh=0.7, scale_x_y=1.0)
    raw = torch.full((1, 6, 2, 3), -10.0)   # 2 rows, 3 columns: 32 px cells
    raw[0, 0:4] = 0.0                       # every box on its cell centre, anchor-sized: 48 x 16 px
    raw[0, 4, 1, 2] = 10.0                  # objectness at row 1, column 2
    raw[0, 5, 1, 2] = 10.0
    # centre ((2 + 0.5) / 3 * 96, (1 + 0.5) / 2 * 64) = (80, 48); 48 x 16 px -> (56, 40)-(104, 56)
    found = detections([raw], [head], 96, 64)[0]
    assert found.shape == (1, 6)
    assert np.allclose(found[0, :4], [56, 40, 104, 56], atol=1e-4) and found[0, 5] == 0
    # 300 x 100 into 96 x 64: 96 / 300 = 0.32 < 64 / 100, so 96 x (100 * 96 // 300 = 32), 16 px down.
    # x / 0.32: 56 -> 175, 104 -> 325 (clipped to 300); (y - 16) / 0.32: 40 -> 75, 56 -> 125 (clipped to 100).
    box = letterbox_geometry(300, 100, 96, 64)
    assert (box.scale_x, box.scale_y, box.pad_x, box.pad_y) == (0.32, 0.32, 0, 16)
    found = detections([raw], [head], 96, 64, [box])[0]
    assert np.allclose(found[0, :4], [175, 75, 300, 100], atol=1e-3)


MOSAIC_RECTS = [(10, 20, 50, 60), (30, 10, 90, 40), (5, 50, 45, 90), (60, 60, 92, 88)]


def test_mosaic_tiles_four_images_at_their_own_scale_and_its_boxes_are_their_white_pixels(tmp_path):
    # 96 x 96 images into a 96 x 96 network without zoom or stretch (flipped or not; the shift is
    # drawn but the pin decides the place): each quarter shows a crop of an
    # image whose inner corner sits at the centre, pixel for pixel, so the white pixels are exactly
    # the union of the label boxes, and no box is larger than its rectangle.
    samples = [rectangle_sample(tmp_path, f"m{k}.png", 96, 96, rect, cls=k) for k, rect in enumerate(MOSAIC_RECTS)]
    flat = Augment(flip=0.5, flip_vertical=0.5, hue=0.0, saturation=1.0, exposure=1.0, scale=0.0, aspect=0.0,
                   translate=0.3,
                   min_box_pixels=0.5, min_box_kept=0.0, mosaic=1.0)   # every sliver kept (edges are whole pixels)
    data = DetectionImages(samples, 96, 96, flat, seed=4)
    sizes = {k: (x1 - x0, y1 - y0) for k, (x0, y0, x1, y1) in enumerate(MOSAIC_RECTS)}
    whole_boxes = 0
    for epoch in range(3):
        data.set_epoch(epoch)
        for index in range(4):
            image, labels = data[index]
            white = image.min(-1) > 150
            boxes = np.zeros_like(white)
            for cls, cx, cy, w, h in labels:
                x0, y0, x1, y1 = (round(v) for v in ((cx - w / 2) * 96, (cy - h / 2) * 96, (cx + w / 2) * 96,
                                                     (cy + h / 2) * 96))
                assert x1 - x0 <= sizes[int(cls)][0] and y1 - y0 <= sizes[int(cls)][1]
                whole_boxes += (x1 - x0, y1 - y0) == sizes[int(cls)]
                boxes[y0:y1, x0:x1] = True
            assert np.array_equal(white, boxes)
            # Between the images: black image background, and grey where a quarter reaches past its image.
            assert set(np.unique(image)) <= {0, GREY, 255}
            again, labels_again = data[index]
            assert np.array_equal(image, again) and np.array_equal(labels, labels_again)
    assert whole_boxes > 0


def test_without_mosaic_an_image_draws_what_it_drew_before_mosaic_existed(tmp_path):
    # The draw order before mosaic, step by step from the generator of (seed, epoch, index): HSV,
    # then the warp, then the photometric steps. A recipe without mosaic must still draw exactly this.
    samples = [rectangle_sample(tmp_path, f"m{k}.png", 96, 96, rect, cls=k) for k, rect in enumerate(MOSAIC_RECTS)]
    augment = Augment(brightness=0.1, noise=3.0)
    data = DetectionImages(samples, 96, 96, augment, seed=2)
    for epoch in range(2):
        data.set_epoch(epoch)
        for index in range(4):
            rng = np.random.default_rng([2, epoch, index])
            image = batches._distort_hsv(data.images[index], rng, augment)
            matrix = batches._random_affine(rng, augment, 96, 96, 96, 96)
            expected = np.empty((96, 96, 3), np.uint8)
            batches._warp(image, matrix, expected)
            photometric.apply(expected, rng, augment.photometric())
            assert np.array_equal(data[index][0], expected)


def test_mosaic_draws_other_images_per_epoch(tmp_path):
    samples = [rectangle_sample(tmp_path, f"m{k}.png", 96, 96, rect, cls=k) for k, rect in enumerate(MOSAIC_RECTS)]
    mixed = DetectionImages(samples, 96, 96, Augment(mosaic=1.0), seed=2)
    classes = set()
    for epoch in range(6):
        mixed.set_epoch(epoch)
        classes |= {tuple(sorted(set(mixed[0][1][:, 0].astype(int))))}
    assert len(classes) > 1 and any(len(c) > 1 for c in classes)      # image 0 meets other images


def test_an_integer_graphs_words_are_the_letterbox_the_float_model_reads(tmp_path):
    from toolchain.hw.darknet_accelerator import image_words

    # images of two other shapes than the network's square: each padded with grey to 96 x 96
    samples = [rectangle_sample(tmp_path), rectangle_sample(tmp_path, "tall.png", 90, 160, (20, 30, 60, 100))]
    data = DetectionImages(samples, 96, 96)
    words = image_words(data, [0, 1])
    floats, _ = data.batch([0, 1])
    assert words.shape == (2, 3, 96, 96) and words.dtype == np.uint8
    assert np.array_equal(words, (floats * 255).round().numpy().astype(np.uint8))
    assert words[0, :, 0, 0].tolist() == [GREY] * 3 and words[1, :, 0, 0].tolist() == [GREY] * 3
    assert np.array_equal(words[0].transpose(1, 2, 0), data[0][0])
