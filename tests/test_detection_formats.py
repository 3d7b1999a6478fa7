"""YOLO, Labelme and COCO readers against hand-computed boxes; each kind of bad label; conversion."""

import json
import os

import cv2
import numpy as np
import pytest
import yaml

from toolchain.data.coco_labels import coco_names, read_coco
from toolchain.data.labelled_image import LabelledImage
from toolchain.data.labelme_labels import read_labelme
from toolchain.data.yolo_labels import read_yolo, yolo_names
from toolchain.data.yolo_writer import convert_to_yolo, yolo_label_text
from toolchain.errors import UserError

SKIPPED = "(image skipped)"


def image(path, width=100, height=50):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((height, width, 3), 90, np.uint8))
    return path


def text(path, content):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(content)
    return path


def one_problem(problems, where, *words):
    """The single problem line that starts with `where`; it names the file (and line) and the words."""
    found = [p for p in problems if p.startswith(where)]
    assert len(found) == 1, (where, problems)
    assert all(w in found[0] for w in words), (found[0], words)
    return found[0]


# ---- YOLO ---------------------------------------------------------------------------------

@pytest.fixture
def yolo(tmp_path):
    root = tmp_path / "set"
    text(root / "data.yaml", "names: {0: blank, 1: ring}\ntrain: images/train\nval: val.txt\n")
    image(root / "images/train/a.png")
    text(root / "labels/train/a.txt", "1 0.5 0.5 0.25 0.5\n\n0 0.1 0.2 0.2 0.4\n")
    image(root / "images/train/b.png", 40, 20)                   # no label file: no objects
    image(root / "images/val/c.png")
    text(root / "labels/val/c.txt", "0 0.5 0.5 1.008 0.5\n")    # overhangs by 0.4%: clipped
    text(root / "val.txt", "./images/val/c.png\n")
    return root


def test_yolo_tiny_set(yolo):
    assert yolo_names(yolo) == ["blank", "ring"]
    samples, problems = read_yolo(yolo, "train")
    assert problems == []
    assert [s.image for s in samples] == [(yolo / f"images/train/{n}.png").resolve() for n in "ab"]
    a, b = samples
    assert a.classes.tolist() == [1, 0] and a.classes.dtype == np.int64 and a.boxes.dtype == np.float32
    np.testing.assert_allclose(a.boxes, [[0.5, 0.5, 0.25, 0.5], [0.1, 0.2, 0.2, 0.4]], atol=1e-7)
    assert (a.width, a.height, b.width, b.height) == (100, 50, 40, 20)
    assert b.boxes.shape == (0, 4) and b.classes.shape == (0,)


def test_yolo_list_split_and_clipping(yolo):
    samples, problems = read_yolo(yolo / "data.yaml", "val")
    assert problems == [] and len(samples) == 1
    np.testing.assert_allclose(samples[0].boxes, [[0.5, 0.5, 1.0, 0.5]], atol=1e-7)


def test_yolo_polygon_line_gives_its_box(yolo):
    # a triangle (0.1, 0.2), (0.5, 0.2), (0.3, 0.6), as segmentation exports write it: x 0.1..0.5, y 0.2..0.6
    text(yolo / "labels/train/b.txt", "1 0.1 0.2 0.5 0.2 0.3 0.6\n")
    samples, problems = read_yolo(yolo, "train")
    assert problems == []
    b = samples[1]
    assert b.image.name == "b.png" and b.classes.tolist() == [1]
    np.testing.assert_allclose(b.boxes, [[0.3, 0.4, 0.4, 0.4]], atol=1e-7)


def test_yolo_path_key_and_names_list(tmp_path):
    text(tmp_path / "data.yaml", "path: inner\nnames: [blank]\nnc: 1\ntrain: images\n")
    image(tmp_path / "inner/images/x.jpg")
    text(tmp_path / "inner/labels/x.txt", "0 0.5 0.5 0.5 0.5\n")
    samples, problems = read_yolo(tmp_path, "train")
    assert problems == [] and samples[0].classes.tolist() == [0]


def test_yolo_roboflow_style_entries(tmp_path):
    text(tmp_path / "data.yaml", "names: [blank]\ntrain: ../train/images\n")
    image(tmp_path / "train/images/x.jpg")
    text(tmp_path / "train/labels/x.txt", "0 0.5 0.5 0.5 0.5\n")
    samples, problems = read_yolo(tmp_path, "train")
    assert problems == [] and len(samples) == 1 and len(samples[0].boxes) == 1


@pytest.mark.parametrize("content,words", [
    ("2 0.5 0.5 0.2 0.2", ["class 2 is out of range 0..1"]),
    ("0 0.9 0.5 0.4 0.2", ["outside", "fractions of the image size"]),
    ("0 320 240 50 50", ["outside"]),
    ("0 0.5 0.5 0.2", ["got 4 fields"]),
    ("0 0.1 0.2 0.5 0.2 0.3", ["got 6 fields"]),               # neither a box nor whole points
    ("0 0.1 0.2 0.5 0.2 0.3 0.6 0.4", ["got 8 fields"]),
    ("0 0.5 zero 0.2 0.2", ["not all numbers"]),
    ("0.5 0.5 0.5 0.2 0.2", ["not a whole number"]),
    ("0 0.5 0.5 0 0.2", ["no width or height"]),
])
def test_yolo_bad_label_lines(yolo, content, words):
    text(yolo / "labels/train/bad.txt", "0 0.5 0.5 0.1 0.1\n" + content + "\n")
    image(yolo / "images/train/bad.png")
    samples, problems = read_yolo(yolo, "train")
    label = (yolo / "labels/train/bad.txt").resolve()
    line = one_problem(problems, f"{label}:2: ", *words)
    assert line.endswith(SKIPPED) and len(problems) == 1
    assert [s.image.name for s in samples] == ["a.png", "b.png"]


def test_yolo_unreadable_and_missing_images(yolo):
    (yolo / "images/train/broken.png").write_bytes(b"not an image at all")
    text(yolo / "val.txt", "./images/val/c.png\nimages/val/gone.png\n")
    samples, problems = read_yolo(yolo, "train")
    one_problem(problems, f"{(yolo / 'images/train/broken.png').resolve()}: ", "not a readable image", SKIPPED)
    assert len(samples) == 2
    samples, problems = read_yolo(yolo, "val")
    one_problem(problems, f"{(yolo / 'val.txt').resolve()}:2: ", "gone.png", "no such image", SKIPPED)
    assert [s.image.name for s in samples] == ["c.png"]


def test_yolo_paths_that_leave_the_dataset_are_refused(yolo, tmp_path):
    secret = image(tmp_path / "secret.png")
    text(yolo / "val.txt", f"../../etc/passwd\n/etc/passwd\n{secret}\n../secret.png\nimages/val/c.png\n")
    samples, problems = read_yolo(yolo, "val")
    listing = (yolo / "val.txt").resolve()
    for number in (1, 2, 3, 4):
        one_problem(problems, f"{listing}:{number}: ", "leads outside the dataset folder", "refused", SKIPPED)
    assert [s.image.name for s in samples] == ["c.png"]


def test_yolo_links_out_of_the_dataset_are_refused(yolo, tmp_path):
    outside = image(tmp_path / "elsewhere/x.png")
    os.symlink(outside, yolo / "images/train/link.png")
    os.symlink(tmp_path / "elsewhere/x.png", yolo / "images/val/link.png")
    text(yolo / "val.txt", "images/val/link.png\n")
    samples, problems = read_yolo(yolo, "val")
    assert samples == []
    one_problem(problems, f"{(yolo / 'val.txt').resolve()}:1: ", "leads outside", "refused", SKIPPED)
    samples, problems = read_yolo(yolo, "train")
    one_problem(problems, f"{(yolo / 'images/train').resolve() / 'link.png'}: ", "refused", SKIPPED)
    assert [s.image.name for s in samples] == ["a.png", "b.png"]
    os.symlink("/etc/passwd", yolo / "labels/train/b.txt")
    _, problems = read_yolo(yolo, "train")
    one_problem(problems, f"{(yolo / 'labels/train').resolve() / 'b.txt'}: ", "leads outside", "refused", SKIPPED)


def test_yolo_label_without_image_is_reported(yolo):
    text(yolo / "labels/train/lost.txt", "0 0.5 0.5 0.1 0.1\n")
    _, problems = read_yolo(yolo, "train")
    assert problems == [f"{(yolo / 'labels/train/lost.txt').resolve()}: label file without an image (not used)"]


def test_yolo_whole_dataset_mistakes_raise(yolo, tmp_path):
    with pytest.raises(UserError, match="no 'test' entry"):
        read_yolo(yolo, "test")
    text(yolo / "data.yaml", "names: [a, b]\ntrain: /etc\n")
    with pytest.raises(UserError, match=r"data.yaml:2: train: .* leads outside"):
        read_yolo(yolo, "train")
    text(yolo / "data.yaml", "names: {0: a, 2: b}\ntrain: images/train\n")
    with pytest.raises(UserError, match=r"data.yaml:1: names: class ids must run 0..1"):
        read_yolo(yolo, "train")
    text(yolo / "data.yaml", "names: [a, b]\nnc: 3\ntrain: images/train\n")
    with pytest.raises(UserError, match=r"data.yaml:2: nc is 3 but names lists 2 classes"):
        read_yolo(yolo, "train")
    with pytest.raises(UserError, match=r"nc is 3 but names lists 2 classes"):
        yolo_names(yolo)
    text(yolo / "data.yaml", "names: [ring, blank, ring]\ntrain: images/train\n")
    with pytest.raises(UserError, match=r"data.yaml:1: names: 'ring' listed twice; class names must differ"):
        read_yolo(yolo, "train")
    text(yolo / "data.yaml", "names: [a\ntrain: images/train\n")
    with pytest.raises(UserError, match="not valid YAML"):
        read_yolo(yolo, "train")
    with pytest.raises(UserError, match="no such file"):
        read_yolo(tmp_path / "nowhere", "train")


# ---- Labelme ------------------------------------------------------------------------------

def labelme(path, image_path, shapes, width=100, height=50):
    return text(path, json.dumps({"version": "5.2.1", "flags": {}, "shapes": shapes, "imagePath": image_path,
                                  "imageData": None, "imageWidth": width, "imageHeight": height}, indent=2))


def shape(label, kind, points):
    return {"label": label, "points": points, "group_id": None, "shape_type": kind, "flags": {}}


NAMES = ["blank", "ring", "hand"]


@pytest.fixture
def annotated(tmp_path):
    folder = tmp_path / "labelme"
    image(folder / "img.png")
    labelme(folder / "img.json", "img.png", [shape("ring", "rectangle", [[30, 25], [10, 5]]),
                                             shape("hand", "polygon", [[50, 10], [70, 10], [60, 40]]),
                                             shape("blank", "circle", [[20, 20], [25, 20]])])
    image(folder / "images/two.png", 80, 40)
    labelme(folder / "annotations/two.json", "..\\images\\two.png", [], 80, 40)   # written on Windows
    return folder


def test_labelme_rectangle_polygon_circle(annotated):
    samples, problems = read_labelme(annotated, NAMES)
    assert problems == []
    img, two = sorted(samples, key=lambda s: s.image.name)
    assert img.image == (annotated / "img.png").resolve() and (img.width, img.height) == (100, 50)
    assert img.classes.tolist() == [1, 2, 0]
    # rectangle x 10..30, y 5..25; polygon x 50..70, y 10..40; circle centre (20, 20) radius 5
    np.testing.assert_allclose(img.boxes, [[0.2, 0.3, 0.2, 0.4], [0.6, 0.5, 0.2, 0.6], [0.2, 0.4, 0.1, 0.2]],
                               atol=1e-7)
    assert two.image == (annotated / "images/two.png").resolve() and two.boxes.shape == (0, 4)


@pytest.mark.parametrize("shapes,image_path,words", [
    ([shape("dog", "rectangle", [[1, 1], [5, 5]])], "bad.png", ["shapes[0]", "unknown label 'dog'"]),
    ([shape("ring", "rectangle", [[10, 10], [120, 20]])], "bad.png", ["shapes[0] 'ring'", "outside the 100 x 50"]),
    ([shape("ring", "point", [[10, 10]])], "bad.png", ["shapes[0] 'ring'", "encloses no area"]),
    ([shape("ring", "polygon", [[10, 10], [20, 20]])], "bad.png", ["needs 3 or more points"]),
    ([shape("ring", "polygon", [[10, "x"], [20, 20], [5, 5]])], "bad.png", ["points must be"]),
    ([], "missing.png", ["imagePath", "'missing.png': no such image"]),
    ([], "../../etc/passwd", ["imagePath", "leads outside the dataset folder", "refused"]),
    ([], "/etc/passwd", ["imagePath", "leads outside the dataset folder", "refused"]),
    ([], "C:\\Users\\x\\bad.png", ["imagePath", "leads outside the dataset folder", "refused"]),
])
def test_labelme_bad_labels(annotated, shapes, image_path, words):
    image(annotated / "bad.png")
    labelme(annotated / "bad.json", image_path, shapes)
    samples, problems = read_labelme(annotated, NAMES)
    one_problem(problems, f"{annotated / 'bad.json'}", *words, SKIPPED)
    assert len(problems) == 1
    assert sorted(s.image.name for s in samples) == ["img.png", "two.png"]


def test_labelme_malformed_json_names_its_line(annotated):
    image(annotated / "bad.png")
    text(annotated / "bad.json", '{\n  "shapes": [\n    {"label": "ring",,}\n  ]\n}\n')
    samples, problems = read_labelme(annotated, NAMES)
    one_problem(problems, f"{annotated / 'bad.json'}:3: not valid JSON", SKIPPED)
    assert len(samples) == 2 and len(problems) == 1


def test_labelme_size_that_differs_from_the_image(annotated):
    image(annotated / "bad.png", 64, 48)
    labelme(annotated / "bad.json", "bad.png", [], 100, 50)
    _, problems = read_labelme(annotated, NAMES)
    one_problem(problems, f"{annotated / 'bad.json'}: ", "100 x 50 but the image is 64 x 48", SKIPPED)


def test_labelme_images_without_json_are_counted(annotated):
    image(annotated / "later/unlabelled.png")
    _, problems = read_labelme(annotated, NAMES)
    assert problems == [f"{annotated.resolve()}: 1 images have no Labelme JSON and are not used "
                        f"(later/unlabelled.png)"]


# ---- COCO ---------------------------------------------------------------------------------

@pytest.fixture
def coco(tmp_path):
    images = tmp_path / "images"
    image(images / "a.png")
    image(images / "sub/b.png", 200, 100)
    image(images / "empty.png")
    data = {
        "images": [{"id": 1, "file_name": "a.png", "width": 100, "height": 50},
                   {"id": 2, "file_name": "sub/b.png", "width": 200, "height": 100},
                   {"id": 3, "file_name": "empty.png", "width": 100, "height": 50}],
        "categories": [{"id": 7, "name": "ring"}, {"id": 3, "name": "blank"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 7, "bbox": [10, 5, 20, 20], "iscrowd": 0, "area": 400},
            {"id": 2, "image_id": 2, "category_id": 3, "bbox": [50, 20, 100, 60], "iscrowd": 0},
            {"id": 3, "image_id": 2, "category_id": 3, "bbox": [0, 0, 200, 100], "iscrowd": 1},
            {"id": 4, "image_id": 1, "category_id": 3, "bbox": [0, 0, 100.5, 50], "iscrowd": 0},
        ],
    }
    return tmp_path / "instances.json", images, data


def write_coco(coco):
    path, images, data = coco
    text(path, json.dumps(data))
    return path, images


def test_coco_boxes_classes_and_crowds(coco):
    path, images = write_coco(coco)
    assert coco_names(path) == ["blank", "ring"]              # ascending category id: 3, 7
    samples, problems = read_coco(path, images)
    assert problems == [f"{path}: 1 crowd annotations (iscrowd: 1) left out; their images are kept"]
    a, b, empty = samples
    assert a.classes.tolist() == [1, 0] and (a.width, a.height) == (100, 50)
    # [10, 5, 20, 20] in 100 x 50 -> centre (20, 15); the second overhangs 0.5 px and is clipped
    np.testing.assert_allclose(a.boxes, [[0.2, 0.3, 0.2, 0.4], [0.5, 0.5, 1.0, 1.0]], atol=1e-7)
    assert b.image == (images / "sub/b.png").resolve()
    np.testing.assert_allclose(b.boxes, [[0.5, 0.5, 0.5, 0.6]], atol=1e-7)
    assert empty.boxes.shape == (0, 4)


def test_coco_names_choose_the_class_order(coco):
    path, images = write_coco(coco)
    samples, _ = read_coco(path, images, names=["ring", "blank", "hand"])
    assert samples[0].classes.tolist() == [0, 1]


@pytest.mark.parametrize("change,where,words", [
    (lambda d: d["annotations"][0].update(category_id=99), "annotations[0]", ["category_id 99"]),
    (lambda d: d["annotations"][0].update(bbox=[90, 5, 20, 20]), "annotations[0]", ["outside the 100 x 50"]),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, 3]), "annotations[0]", ["bbox must be"]),
    (lambda d: d["annotations"][0].update(bbox=[10, 5, 0, 20]), "annotations[0]", ["no width or height"]),
    (lambda d: d["images"][0].update(file_name="gone.png"), "images[0]", ["'gone.png': no such image"]),
    (lambda d: d["images"][0].update(file_name="../../etc/passwd"), "images[0]", ["leads outside", "refused"]),
    (lambda d: d["images"][0].update(file_name="/etc/passwd"), "images[0]", ["leads outside", "refused"]),
    (lambda d: d["images"][0].update(width=120), "images[0]", ["width x height is 120 x 50 but the image is 100 x 50"]),
])
def test_coco_bad_labels_skip_their_image(coco, change, where, words):
    change(coco[2])
    path, images = write_coco(coco)
    samples, problems = read_coco(path, images)
    one_problem(problems, f"{path}: {where}", *words, SKIPPED)
    assert len(problems) == 2                      # and the crowd count
    assert [s.image.name for s in samples] == ["b.png", "empty.png"]


def test_coco_unreadable_image_and_stray_annotation(coco):
    path, images, data = coco
    (images / "a.png").write_bytes(b"")
    data["annotations"].append({"id": 9, "image_id": 42, "category_id": 3, "bbox": [1, 1, 2, 2]})
    path, images = write_coco(coco)
    samples, problems = read_coco(path, images)
    one_problem(problems, f"{path}: images[0]: ", "empty file", SKIPPED)
    one_problem(problems, f"{path}: annotations[4]: ", "image_id 42 is not in images")
    assert [s.image.name for s in samples] == ["b.png", "empty.png"]


def test_coco_duplicate_image_ids_skip_every_image_of_that_id(coco):
    path, images, data = coco
    data["images"].append({"id": 1, "file_name": "empty.png", "width": 100, "height": 50})
    path, images = write_coco(coco)
    samples, problems = read_coco(path, images)
    one_problem(problems, f"{path}: images[3]: ", "image id 1 appears twice (all its images skipped)")
    assert len(problems) == 2                      # and the crowd count: id 1's annotations are not orphans
    assert [s.image.name for s in samples] == ["b.png", "empty.png"]


def test_coco_file_mistakes_raise(tmp_path):
    text(tmp_path / "bad.json", '{"images": [\n  {"id": 1,\n}')
    with pytest.raises(UserError, match=r"bad.json:3: not valid JSON"):
        read_coco(tmp_path / "bad.json", tmp_path)
    text(tmp_path / "bad.json", '{"images": []}')
    with pytest.raises(UserError, match="not a COCO detection file"):
        read_coco(tmp_path / "bad.json", tmp_path)


# ---- conversion ---------------------------------------------------------------------------

def same_samples(read, written):
    """Same boxes image by image (matched by file name: the YOLO reader lists images by name)."""
    assert sorted(s.image.name for s in read) == sorted(s.image.name for s in written)
    for r, w in zip(sorted(read, key=lambda s: s.image.name), sorted(written, key=lambda s: s.image.name)):
        assert r.classes.tolist() == w.classes.tolist()
        assert np.abs(r.boxes - w.boxes).max(initial=0) <= 1e-6
        assert (r.width, r.height) == (w.width, w.height)


def test_labelme_to_yolo_round_trip(annotated, tmp_path):
    samples, _ = read_labelme(annotated, NAMES)
    card = convert_to_yolo(samples, NAMES, tmp_path / "yolo", source="labelme")
    assert card["images"] == {"train": 2} and yolo_names(tmp_path / "yolo") == NAMES
    back, problems = read_yolo(tmp_path / "yolo", "train")
    assert problems == []
    same_samples(back, samples)
    assert os.stat(tmp_path / "yolo/images/train/img.png").st_ino == os.stat(annotated / "img.png").st_ino  # linked
    first = (tmp_path / "yolo/labels/train/img.txt").read_text().splitlines()[0]
    assert first == "1 0.200000 0.300000 0.200000 0.400000"


def test_coco_to_yolo_round_trip_with_splits_and_copies(coco, tmp_path):
    path, images = write_coco(coco)
    samples, _ = read_coco(path, images)
    out = tmp_path / "yolo"
    convert_to_yolo({"train": samples[:2], "val": samples[2:]}, coco_names(path), out, link=False)
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert (data["names"], data["train"], data["val"]) == (["blank", "ring"], "images/train", "images/val")
    train, problems = read_yolo(out, "train")
    val, _ = read_yolo(out, "val")
    assert problems == []
    same_samples(train + val, samples)
    assert os.stat(out / "images/train/a.png").st_ino != os.stat(images / "a.png").st_ino     # copied
    assert not (tmp_path / ".yolo.tmp").exists()


def test_label_text_by_hand():
    assert yolo_label_text([2, 0], [[0.5, 0.25, 0.125, 1 / 3], [0.1, 0.9, 0.0000004, 1.0]]) == \
        "2 0.500000 0.250000 0.125000 0.333333\n0 0.100000 0.900000 0.000000 1.000000\n"
    assert yolo_label_text([], np.zeros((0, 4))) == ""


def test_conversion_keeps_clashing_names_apart(tmp_path):
    first, second = image(tmp_path / "x/a.png"), image(tmp_path / "y/a.png")
    third = image(tmp_path / "y/A.jpg")
    samples = [_labelled(first, 0), _labelled(second, 1), _labelled(third, 1)]
    convert_to_yolo(samples, ["blank", "ring"], tmp_path / "out", split="val")
    names = sorted(p.name for p in (tmp_path / "out/images/val").iterdir() if not p.name.startswith("."))
    assert names == ["A_2.jpg", "a.png", "a_1.png"]
    back, _ = read_yolo(tmp_path / "out", "val")
    assert {s.image.name: s.classes.tolist() for s in back} == {"A_2.jpg": [1], "a.png": [0], "a_1.png": [1]}


def test_conversion_refuses_to_replace_a_folder_that_is_not_a_dataset(tmp_path):
    text(tmp_path / "home/notes.txt", "precious")
    with pytest.raises(UserError, match="was not written by the toolchain"):
        convert_to_yolo([], ["blank"], tmp_path / "home")
    assert (tmp_path / "home/notes.txt").read_text() == "precious"
    convert_to_yolo([], ["blank"], tmp_path / "fresh")
    convert_to_yolo([], ["blank"], tmp_path / "fresh")          # a dataset it wrote is replaced
    assert (tmp_path / "fresh/data.yaml").is_file()


def _labelled(path, cls):
    return LabelledImage(path.resolve(), np.array([[0.5, 0.5, 0.2, 0.2]], np.float32), np.array([cls]), 100, 50)
