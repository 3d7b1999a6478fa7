"""The detector flow from the command line: data, train, eval on the smoke recipe; the
trained model as Darknet files OpenCV runs; --convert from Labelme and COCO with bad labels."""

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import onnx
import pytest
import torch
import yaml

from toolchain import recipe as recipes
from toolchain.cli import main
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.yolo_labels import read_yolo
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_folder import load_model
from toolchain.provenance import data_suffix
from conftest import run_fixtures, smoke_recipe

SMOKE = str(smoke_recipe("yolov3-tiny"))


run_folder, run_copy = run_fixtures("yolov3-tiny")


def test_run_writes_every_stage(run_folder):
    for stage in ("data", "train", "eval"):
        assert (run_folder / stage / "recipe.yaml").exists() and (run_folder / stage / "metrics.json").exists()
    data_yaml = yaml.safe_load((run_folder / "data" / "dataset" / "data.yaml").read_text())
    assert data_yaml["names"] == ["blank", "ring", "flange", "bracket", "hand"]
    report = json.loads((run_folder / "eval" / "metrics.json").read_text())
    assert {"map50", "map50_95", "per_class", "precision", "recall"} <= set(report)
    assert set(report["per_class"]) == set(data_yaml["names"])
    assert 0.0 <= report["map50_95"] <= report["map50"] <= 1.0
    assert (run_folder / "eval" / "pr_curves.png").stat().st_size > 1000
    assert (run_folder / "eval" / "examples.jpg").stat().st_size > 1000
    train = json.loads((run_folder / "train" / "metrics.json").read_text())
    assert train["epochs"] == 2 and len(train["history"]["loss"]) == 2 and train["anchors"]["mean_iou"] > 0.3


def test_trained_model_runs_in_opencv_from_its_darknet_files(run_folder):
    model, names = load_model(recipes.load(SMOKE, [], SCHEMAS), run_folder)
    assert names == ["blank", "ring", "flange", "bracket", "hand"]
    samples, _ = read_yolo(run_folder / "data" / "dataset", "test")
    images = DetectionImages(samples[:2], model.net_width, model.net_height)
    batch, _ = images.batch(range(2))
    batch = batch.contiguous()
    net = cv2.dnn.readNetFromDarknet(str(run_folder / "train" / "model.cfg"), str(run_folder / "train" / "model.weights"))
    net.setInput(batch.numpy())
    heads = [f"conv_{head.layer - 1}" for head in model.yolo_heads]
    with torch.no_grad():
        raw = model(batch)
    for got, want in zip(net.forward(heads), raw):
        np.testing.assert_allclose(got, want.numpy(), atol=1e-4 * max(1.0, float(want.abs().max())))
    onnx.checker.check_model(onnx.load(str(run_folder / "train" / "model.onnx")))


def test_eval_on_a_users_yolo_folder(run_copy):
    assert main(["eval", SMOKE, "--out", str(run_copy), "--data", str(run_copy / "data" / "dataset")]) == 0
    report = json.loads((run_copy / f"eval{data_suffix(run_copy / 'data' / 'dataset')}" / "metrics.json").read_text())
    assert report["images"] == 8 and "map50" in report
    # --data picks that folder's test split: the run's own eval of the same images
    assert report["data"].endswith("(test)") and report["skipped"] == 0
    assert report["map50"] == json.loads((run_copy / "eval" / "metrics.json").read_text())["map50"]


def test_eval_data_leaves_skipped_images_out_of_the_figures(run_copy, tmp_path):
    """An unreadable image is listed and counted, not scored as an image where nothing was found."""
    users = tmp_path / "users"
    shutil.copytree(run_copy / "data" / "dataset", users)
    (users / "images" / "test" / "broken.jpg").write_bytes(b"\xff\xd8\xff garbage")
    (users / "labels" / "test" / "broken.txt").write_text("1 0.5 0.5 0.2 0.2\n")
    assert main(["eval", SMOKE, "--out", str(run_copy), "--data", str(users)]) == 0
    report = json.loads((run_copy / f"eval{data_suffix(users)}" / "metrics.json").read_text())
    own = json.loads((run_copy / "eval" / "metrics.json").read_text())
    assert (report["images"], report["skipped"]) == (8, 1) and "broken.jpg" in report["problems"][0]
    assert report["map50"] == own["map50"] and report["per_class"] == own["per_class"]


def test_anchor_tool_beats_the_cfg_anchors_on_its_dataset(run_copy, capsys):
    assert main(["anchors", SMOKE, "--out", str(run_copy)]) == 0
    printed = capsys.readouterr().out
    assert "anchors = " in printed
    report = json.loads((run_copy / "anchors" / "metrics.json").read_text())
    assert len(report["anchors"]) == 12 and report["mean_iou"] > report["cfg_anchors_mean_iou"]
    areas = np.prod(np.reshape(report["anchors"], (-1, 2)), axis=1)
    assert (np.diff(areas) >= 0).all(), "sorted by area, as the masks expect"


def labelme(folder, name, shapes, width=80, height=60, with_image=True):
    if with_image:
        cv2.imwrite(str(folder / f"{name}.jpg"), np.full((height, width, 3), 100, np.uint8))
    doc = {"imagePath": f"{name}.jpg", "imageWidth": width, "imageHeight": height,
           "shapes": [{"label": label, "points": points, "shape_type": kind} for label, kind, points in shapes]}
    (folder / f"{name}.json").write_text(json.dumps(doc, indent=1))


@pytest.mark.slow
def test_convert_labelme_reports_bad_labels_and_keeps_the_rest(tmp_path):
    source = tmp_path / "labelme"
    source.mkdir()
    for i in range(6):
        labelme(source, f"ok{i}", [("ring", "rectangle", [[10, 10], [30, 20]]),
                                   ("hand", "polygon", [[40, 5], [60, 15], [50, 40]])])
    labelme(source, "outside", [("ring", "rectangle", [[10, 10], [300, 20]])])
    labelme(source, "noimage", [("ring", "rectangle", [[10, 10], [30, 20]])], with_image=False)
    done = subprocess.run([sys.executable, "-m", "toolchain", "data", SMOKE, "--convert", str(source),
                           "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    skipped = [line for line in done.stdout.splitlines() if line.startswith("skipped ")]
    assert len(skipped) == 2
    assert any("outside.json" in line and "(image skipped)" in line for line in skipped)
    assert any("noimage.json" in line and "(image skipped)" in line for line in skipped)
    assert json.loads((tmp_path / "run" / "data" / "metrics.json").read_text())["skipped"] == 2
    root = tmp_path / "run" / "data" / "dataset"
    assert yaml.safe_load((root / "data.yaml").read_text())["names"] == ["hand", "ring"]
    converted = sum(len(read_yolo(root, split)[0]) for split in ("train", "val", "test"))
    assert converted == 6
    sample = read_yolo(root, "train")[0][0]
    # the ring rectangle (10,10)-(30,20) in an 80 x 60 image: class 1, centre (20, 15), size 20 x 10
    ring = sample.boxes[sample.classes == 1][0]
    np.testing.assert_allclose(ring, [20 / 80, 15 / 60, 20 / 80, 10 / 60], atol=1e-6)


@pytest.mark.slow
def test_convert_coco(tmp_path):
    source = tmp_path / "coco"
    source.mkdir()
    images, annotations = [], []
    for i in range(5):
        cv2.imwrite(str(source / f"{i}.jpg"), np.full((50, 100, 3), 100, np.uint8))
        images.append({"id": i, "file_name": f"{i}.jpg", "width": 100, "height": 50})
        annotations.append({"id": i, "image_id": i, "category_id": 7, "bbox": [10, 5, 20, 10], "iscrowd": 0})
    annotations.append({"id": 99, "image_id": 4, "category_id": 3, "bbox": [0, 0, 10, 10], "iscrowd": 0})
    (source / "instances.json").write_text(json.dumps({"images": images, "annotations": annotations,
                                                       "categories": [{"id": 7, "name": "flange"}]}))
    done = subprocess.run([sys.executable, "-m", "toolchain", "data", SMOKE, "--convert",
                           str(source / "instances.json"), "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert any("annotations[5]" in line and "(image skipped)" in line for line in done.stdout.splitlines())
    root = tmp_path / "run" / "data" / "dataset"
    assert sum(len(read_yolo(root, split)[0]) for split in ("train", "val", "test")) == 4


def test_convert_needs_a_detector_recipe_and_a_real_source(tmp_path):
    code = main(["data", str(smoke_recipe("chaincode")), "--convert", str(tmp_path), "--out", str(tmp_path)])
    assert code == 2
    code = main(["data", SMOKE, "--convert", str(tmp_path / "nothing.txt"), "--out", str(tmp_path)])
    assert code == 2
