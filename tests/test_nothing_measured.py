"""A figure over nothing is refused: eval and verify exit 1 with one line, and no JSON holds NaN.

Accuracy 0/0, an agreement over 0 fruits, or mAP of a folder without a labelled box look like
results and are not: each family's eval and verify stop with "nothing measured: ..." instead
(exit 1), as they do when no image can be read at all.
"""

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from conftest import error_lines as errors, run_cli as cli, smoke_recipe as recipe
from toolchain import artifacts
from toolchain.provenance import data_suffix


def chaincode_photos(run, folder, content):
    for name in ("square", "circle", "rectangle", "triangle"):
        (folder / name).mkdir(parents=True)
        for i in range(2):
            if content == "broken":
                (folder / name / f"{i}.jpg").write_bytes(b"\xff\xd8\xff not a jpeg")
            else:          # a plain grey picture: readable, no object in it
                cv2.imwrite(str(folder / name / f"{i}.png"), np.full((60, 80, 3), 128, np.uint8))
    return folder


@pytest.mark.parametrize("command", ["eval", "verify"])
def test_chaincode_with_no_readable_image_measures_nothing(smoke_copy, tmp_path, capsys, command):
    run = smoke_copy("chaincode")
    photos = chaincode_photos(run, tmp_path / "photos", "broken")
    code, out, err = cli(capsys, command, recipe("chaincode"), "--out", run, "--data", photos)
    assert code == 1 and errors(err) == [f"failed: nothing measured: {photos}: no image could be read "
                                         f"(8 unreadable, skipped)"], err
    assert not (run / f"{command}{data_suffix(photos)}").exists()


def test_chaincode_with_no_object_found_scores_every_image_a_miss(smoke_copy, tmp_path, capsys):
    run = smoke_copy("chaincode")
    photos = chaincode_photos(run, tmp_path / "photos", "blank")
    code, out, err = cli(capsys, "eval", recipe("chaincode"), "--out", run, "--data", photos)
    assert code == 0 and "accuracy 0.0000 (0/8, 8 misses), MSE n/a" in out, err
    metrics = json.loads((run / f"eval{data_suffix(photos)}" / "metrics.json").read_text())     # strict JSON: no NaN
    assert metrics["mse"] is None and metrics["accuracy"] == 0.0
    code, out, err = cli(capsys, "verify", recipe("chaincode"), "--out", run, "--data", photos)
    assert code == 1 and len(errors(err)) == 1 and errors(err)[0].startswith("failed: gate:"), err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", ["eval", "verify"])
def test_fruit_with_every_scene_skipped_measures_nothing(smoke_copy, tmp_path, capsys, command):
    run = smoke_copy("fruit")
    scenes = tmp_path / "scenes"
    for name in ("000000", "000001"):
        shutil.copytree(run / "data" / "scenes" / name, scenes / name)
        (scenes / name / "labels.json").write_text("not json")
    code, out, err = cli(capsys, command, recipe("fruit"), "--out", run, "--data", scenes)
    assert code == 1 and errors(err) == [f"failed: nothing measured: {scenes}: no labelled fruit in 0 readable "
                                         f"scenes (2 skipped, listed above)"], err


@pytest.mark.parametrize("command", ["eval", "verify"])
def test_a_yolo_folder_without_a_labelled_box_measures_nothing(smoke_copy, tmp_path, capsys, command):
    run = smoke_copy("tydet")
    folder = tmp_path / "boxless"
    shutil.copytree(run / "data" / "dataset", folder, ignore=shutil.ignore_patterns(artifacts.RECORD))
    for label in (folder / "labels").rglob("*.txt"):
        label.write_text("")
    code, out, err = cli(capsys, command, recipe("tydet"), "--out", run, "--data", folder)
    assert code == 1 and len(errors(err)) == 1, err
    assert errors(err)[0].startswith(f"failed: nothing measured: {folder}: the test split's ")
    assert errors(err)[0].endswith("images hold no labelled box, so there is nothing to find (mAP needs boxes)")


def test_metrics_json_is_strict(tmp_path):
    artifacts.write_json(tmp_path / "m.json", {"a": math.nan, "b": [np.float32("inf"), 1.5], "c": -math.inf})
    assert json.loads((tmp_path / "m.json").read_text(), parse_constant=lambda c: pytest.fail(c)) == \
        {"a": None, "b": [None, 1.5], "c": None}
