"""Bin-scene renderer: determinism, visible-box labels, the drop rule and the YOLO files it writes."""

import cv2
import numpy as np
import pytest
import yaml

from toolchain.data import bin_scenes
from toolchain.data.bin_scenes import BACKGROUND, CLASSES, MIN_VISIBLE, SLEEVE, STYLES, render, visible_objects
from toolchain.data.yolo_labels import read_yolo, yolo_names
from toolchain.errors import UserError


def scenes(style, count=12, width=256, height=256, seed=3):
    return [render(np.random.default_rng([seed, i]), width, height, STYLES[style]) for i in range(count)]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("bins") / "data"
    card = bin_scenes.write_dataset(root, 10, (0.6, 0.2, 0.2), 5, 256, 192, "lab", 1)
    return root, card


def folder_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_whatever_the_worker_count(tmp_path, written):
    root, _ = written
    again = tmp_path / "again"
    bin_scenes.write_dataset(again, 10, (0.6, 0.2, 0.2), 5, 256, 192, "lab", 2)
    assert folder_bytes(again) == folder_bytes(root)


def test_each_image_renders_alone_the_same(written):
    root, _ = written
    jpeg, labels = bin_scenes._render_file((7, 5, 256, 192, "lab"))
    assert (root / "images/val/000007.jpg").read_bytes() == jpeg
    assert (root / "labels/val/000007.txt").read_text() == labels


def test_other_seed_other_images(tmp_path):
    jpeg_a, _ = bin_scenes._render_file((0, 1, 256, 256, "lab"))
    jpeg_b, _ = bin_scenes._render_file((0, 2, 256, 256, "lab"))
    assert jpeg_a != jpeg_b


@pytest.mark.parametrize("style", ["lab", "shifted"])
@pytest.mark.parametrize("width,height", [(256, 256), (320, 240)])
def test_images_have_the_requested_size(style, width, height):
    scene = render(np.random.default_rng(0), width, height, STYLES[style])
    assert scene.image.shape == (height, width, 3) and scene.image.dtype == np.uint8
    assert scene.owner.shape == (height, width)


def test_written_files_have_the_requested_size_and_layout(written):
    root, card = written
    assert card["images"] == {"train": 6, "val": 2, "test": 2}
    for split, count in card["images"].items():
        images = sorted((root / "images" / split).glob("*.jpg"))
        assert len(images) == count == len(list((root / "labels" / split).glob("*.txt")))
        for image in images:
            assert cv2.imread(str(image)).shape == (192, 256, 3)
    data = yaml.safe_load((root / "data.yaml").read_text())
    assert data["names"] == list(CLASSES) and data["nc"] == 5
    assert (data["train"], data["val"], data["test"]) == ("images/train", "images/val", "images/test")
    assert data["seed"] == 5 and data["style"] == "lab" and data["generator"]["scale"] == list(STYLES["lab"].scale)


@pytest.mark.parametrize("style", ["lab", "shifted"])
def test_labels_are_the_boxes_of_the_visible_pixels(style):
    for scene in scenes(style):
        height, width = scene.owner.shape
        for index, placed in enumerate(scene.objects):
            ys, xs = np.nonzero(scene.owner == index)
            assert placed.visible == len(xs) <= placed.area
            assert placed.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
            assert placed.labelled == (placed.visible >= MIN_VISIBLE * placed.area)
        assert set(np.unique(scene.owner)) <= set(range(len(scene.objects))) | {BACKGROUND, SLEEVE}
        expected = [(CLASSES.index(p.kind), p.box) for p in scene.objects if p.labelled]
        lines = [line.split() for line in scene.label_lines().splitlines()]
        assert len(lines) == len(expected)
        for fields, (cls, (x0, y0, x1, y1)) in zip(lines, expected):
            assert all(len(v.split(".")[1]) == 6 for v in fields[1:])
            cx, cy, w, h = map(float, fields[1:])
            assert int(fields[0]) == cls
            assert all(0 <= v <= 1 for v in (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2))
            assert np.allclose([cx, cy, w, h], [(x0 + x1) / 2 / width, (y0 + y1) / 2 / height,
                                                (x1 - x0) / width, (y1 - y0) / height], atol=5e-7)


def test_drop_rule_on_a_hand_made_occlusion_map():
    owner = np.full((10, 20), BACKGROUND, np.int16)
    owner[0, :], owner[3, :9] = 0, 0       # object 0: 29 of its 100 pixels visible: dropped
    owner[1, :], owner[2, :10] = 1, 1      # object 1: 30 of 100 visible: kept
    owner[5:7, 3:5] = SLEEVE               # object 2 is wholly hidden under a sleeve
    owner[9, 19] = 3                       # object 3: one pixel, all of it
    placed = visible_objects(owner, ["ring", "blank", "flange", "hand"], [100, 100, 40, 1])
    assert [p.visible for p in placed] == [29, 30, 0, 1]
    assert [p.labelled for p in placed] == [False, True, False, True]
    assert placed[0].box == (0, 0, 20, 4)
    assert placed[1].box == (0, 1, 20, 3)
    assert placed[2].box is None
    assert placed[3].box == (19, 9, 20, 10)


def test_rendered_scenes_drop_mostly_hidden_objects_and_keep_them_drawn():
    dropped = [(scene, p) for scene in scenes("shifted", 60, seed=0) for p in scene.objects if not p.labelled]
    assert dropped, "the drop rule should fire in cluttered scenes"
    for scene, placed in dropped:
        assert placed.visible < MIN_VISIBLE * placed.area
        assert scene.label_lines().count("\n") == sum(p.labelled for p in scene.objects)


def test_scenes_hold_every_class_at_a_learnable_size():
    found = {}
    for scene in scenes("lab", 40, seed=1):
        assert 3 <= len([p for p in scene.objects if p.kind != "hand"]) <= 10
        for placed in scene.objects:
            if placed.labelled:
                x0, y0, x1, y1 = placed.box
                found.setdefault(placed.kind, []).append(max(x1 - x0, y1 - y0))
    assert set(found) == set(CLASSES)
    longest = [side for sides in found.values() for side in sides]
    assert max(longest) <= 130 and np.median(longest) >= 30


def test_yolo_files_read_back_exactly(written):
    root, card = written
    assert yolo_names(root) == list(CLASSES)
    index = 0
    for split in ("train", "val", "test"):
        samples, problems = read_yolo(root, split)
        assert problems == []
        assert len(samples) == card["images"][split]
        for sample in samples:
            assert sample.image.name == f"{index:06d}.jpg" and (sample.width, sample.height) == (256, 192)
            scene = render(np.random.default_rng([5, index]), 256, 192, STYLES["lab"])
            labelled = [p for p in scene.objects if p.labelled]
            boxes = np.array([[(x0 + x1) / 512, (y0 + y1) / 384, (x1 - x0) / 256, (y1 - y0) / 192]
                              for x0, y0, x1, y1 in (p.box for p in labelled)]).reshape(-1, 4)
            assert sample.classes.tolist() == [CLASSES.index(p.kind) for p in labelled]
            assert np.abs(sample.boxes - boxes).max(initial=0) <= 1e-6
            index += 1


def test_an_unrelated_folder_is_never_replaced(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "photo.jpg").write_bytes(b"precious")
    with pytest.raises(UserError, match="was not written by the toolchain"):
        bin_scenes.write_dataset(tmp_path / "mine", 1, (1, 0, 0), 0, 64, 64, "lab", 1)
    assert (tmp_path / "mine" / "photo.jpg").read_bytes() == b"precious"
    assert not list(tmp_path.glob(".*tmp*")), "no temporary folder left behind"


def test_split_counts_and_bad_arguments(tmp_path):
    assert bin_scenes.split_counts(10, (0.6, 0.2, 0.2)) == {"train": 6, "val": 2, "test": 2}
    assert bin_scenes.split_counts(7, (1, 0, 0)) == {"train": 7, "val": 0, "test": 0}
    with pytest.raises(UserError, match="three non-negative"):
        bin_scenes.split_counts(10, (0.5, 0.5))
    with pytest.raises(UserError, match="style"):
        bin_scenes.write_dataset(tmp_path / "x", 2, (1, 0, 0), 0, 128, 128, "studio", 1)
    assert not (tmp_path / "x").exists()
