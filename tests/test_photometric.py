"""The detector's photometric augmentation (data/photometric.py): its arithmetic by hand, its
draws after the geometry's (boxes unchanged, nothing drawn when off), determinism, augment.jpg."""

import cv2
import numpy as np
import pytest

from toolchain.data import photometric
from toolchain.data.detection_batches import Augment, DetectionImages
from toolchain.data.photometric import Photometric, level_table


def test_the_level_table_by_hand():
    assert level_table(0.0, 1.0, 1.0).tolist() == list(range(256))
    contrast = level_table(0.0, 2.0, 1.0)
    # (v - 127.5) * 2 + 127.5: 0 -> -127.5 -> 0; 128 -> 128.5 -> 129 (halves up); 200 -> 272.5 -> 255
    assert (contrast[0], contrast[128], contrast[200], contrast[100]) == (0, 129, 255, 73)
    gamma = level_table(0.0, 1.0, 2.0)
    assert (gamma[128], gamma[255], gamma[0]) == (64, 255, 0)              # 255 (128/255)^2 = 64.25
    bright = level_table(0.1, 1.0, 1.0)
    assert (bright[10], bright[250]) == (36, 255)                          # 10 + 25.5 = 35.5 -> 36


def test_off_draws_nothing_and_changes_nothing():
    canvas = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    before, rng = canvas.copy(), np.random.default_rng(5)
    photometric.apply(canvas, rng, Photometric())
    assert np.array_equal(canvas, before) and rng.random() == np.random.default_rng(5).random()


def test_temperature_and_occlusion_follow_their_draws():
    canvas = np.full((40, 50, 3), 100, np.uint8)
    photometric.apply(canvas, np.random.default_rng(3), Photometric(temperature=0.2))
    t = np.random.default_rng(3).uniform(-0.2, 0.2)
    assert canvas[0, 0].tolist() == [int(np.floor(100 * (1 + t) + 0.5)), 100, int(np.floor(100 * (1 - t) + 0.5))]
    canvas = np.full((40, 50, 3), 100, np.uint8)
    photometric.apply(canvas, np.random.default_rng(4), Photometric(occlusion=1.0))
    changed = (canvas != 100).any(axis=2)
    rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
    h, w = rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1
    assert 4 <= h <= 12 and 5 <= w <= 15 and changed.sum() == h * w            # one rectangle, 0.1-0.3 a side
    assert len({tuple(v) for v in canvas[changed]}) == 1


def test_noise_and_blur_stay_within_their_strength():
    flat = np.full((64, 64, 3), 128, np.uint8)
    photometric.apply(flat, np.random.default_rng(1), Photometric(noise=8.0))
    sigma = np.random.default_rng(1).uniform(0, 8.0)
    assert abs(float(flat.astype(float).std()) - sigma) < 0.1 * sigma + 0.5
    edge = np.zeros((32, 32, 3), np.uint8)
    edge[:, 16:] = 255
    photometric.apply(edge, np.random.default_rng(2), Photometric(blur=3.0))
    assert 0 < edge[0, 15, 0] < 255 and edge[0, 0, 0] < 20 and edge[0, 31, 0] > 235


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    from toolchain.data.bin_scenes import write_dataset
    from toolchain.data.yolo_labels import read_yolo
    root = tmp_path_factory.mktemp("bins") / "scenes"
    write_dataset(root, 6, (1.0, 0.0, 0.0), seed=0, width=96, height=96, style="lab", workers=1)
    return read_yolo(root, "train")[0]


def test_photometric_draws_come_after_the_geometry_and_repeat_by_seed_epoch_and_image(samples):
    strong = Augment(brightness=0.2, contrast=0.3, gamma=0.5, temperature=0.1, blur=1.5, noise=6.0, occlusion=0.5)
    plain, lit = DetectionImages(samples, 64, 64, Augment(), 3), DetectionImages(samples, 64, 64, strong, 3)
    for i in range(len(samples)):
        (a, boxes_a), (b, boxes_b) = plain[i], lit[i]
        assert np.array_equal(boxes_a, boxes_b) and not np.array_equal(a, b)
        assert np.array_equal(lit[i][0], b)                        # the same draws again
    lit.set_epoch(1)
    assert not np.array_equal(lit[0][0], DetectionImages(samples, 64, 64, strong, 3)[0][0])


def test_train_writes_augment_jpg(smoke_runs):
    image = cv2.imread(str(smoke_runs("tydet") / "train" / "augment.jpg"))
    assert image is not None and image.shape[1] % 4 == 0 and image.shape[0] * 4 // image.shape[1] in (1, 2)
