"""The fruit sorter on a user's folder: honest scoring, and a folder that works the first time.

Every labelled fruit is correct, wrong, missed or merged, and every object that holds no fruit
is an extra object; the error rate counts both. A labels file in another tool's format is one
line with a count; an unknown kind gets a did-you-mean and leaves the scene's other fruits in;
two `--data` folders of one last name keep their results apart; `validate` counts a
`data.path` folder's scenes against the split.
"""

import json
import shutil

import numpy as np
import pytest

from conftest import copy_scenes, error_lines as errors, run_cli as cli, smoke_recipe
from toolchain.features.fruit_dataset import Rows, skipped_lines, unknown_kind_lines
from toolchain.pipelines.fruit_sorter import _scored
from toolchain.provenance import data_suffix

RECIPE = smoke_recipe("fruit")


def test_the_error_rate_counts_wrong_missed_merged_and_extra_by_hand():
    # 3 rows: kinds 0, 1, 1 named 0, 1, 0 (one wrong); 2 fruits missed or merged; 3 extra objects
    rows = Rows(np.zeros((3, 6), np.int64), np.array([0, 1, 1]), ["a", "a", "b"],
                misses=["b: x (no object)", "b: y (merged with 1 others)"], unlabelled=["a: box"] * 3,
                missed_labels=np.array([0, 1]))
    report = _scored(rows, np.array([0, 1, 0]), ["x", "y"])
    assert (report["count"], report["correct"], report["extra_objects"]) == (5, 2, 3)
    assert report["accuracy"] == pytest.approx(2 / 5)
    assert report["error_rate"] == pytest.approx((5 - 2 + 3) / (5 + 3))
    empty = Rows(np.zeros((0, 6), np.int64), np.zeros(0, np.int64), [])
    assert _scored(empty, np.zeros(0, np.int64), ["x"])["error_rate"] is None


def test_eval_on_a_folder_reports_extra_objects_the_error_rate_and_the_baselines(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes", 6)
    # a fruit's label moved away from every object: that object holds no fruit (extra), the fruit is missed
    labels = json.loads((scenes / "000002" / "labels.json").read_text())
    labels["objects"][0]["centre"] = [1, 1]
    (scenes / "000002" / "labels.json").write_text(json.dumps(labels))
    code, out, err = cli(capsys, "eval", RECIPE, "--out", run, "--data", scenes)
    assert code == 0, err
    report = json.loads((run / f"eval{data_suffix(scenes)}" / "metrics.json").read_text())
    assert report["extra_objects"] >= 1 and report["front_end"]["extra_objects"] == report["extra_objects"]
    wrong = report["count"] - report["correct"]
    assert report["error_rate"] == pytest.approx((wrong + report["extra_objects"]) /
                                                 (report["count"] + report["extra_objects"]))
    assert set(report["baselines"]) == {"decision_tree", "knn"}
    assert f"error rate {report['error_rate']:.4f} ({report['extra_objects']} extra objects); decision tree" in \
        out.splitlines()[-1]


def test_labels_in_another_format_are_one_line_with_a_count(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes", 5)
    for name in ("000000", "000001", "000003"):       # a COCO-like file instead of ours
        (scenes / name / "labels.json").write_text(json.dumps({"annotations": [{"bbox": [1, 2, 3, 4]}]}))
    code, out, err = cli(capsys, "eval", RECIPE, "--out", run, "--data", scenes)
    assert code == 0, err
    said = [text for text in out.splitlines() if text.startswith("skipped")]
    assert len(said) == 1 and said[0].startswith(f"skipped 3 scenes whose labels.json is not a labels file (first: "
                                                 f"{scenes / '000000'}: not a labels file (KeyError: 'objects'))")
    assert said[0].endswith('each holds {"objects": [{"kind": "<one of data.kinds>", "centre": [x, y]}, ...]} '
                            '(see datasets/README.md)')


def test_skipped_lines_keep_other_reasons_one_per_scene():
    lines = skipped_lines(["a: no frame image (frame.jpg, ...)", "b: not a labels file (x)", "c: not a labels file (y)"])
    assert lines[0] == "skipped a: no frame image (frame.jpg, ...)" and lines[1].startswith("skipped 2 scenes")


def test_an_unknown_kind_gets_a_did_you_mean_and_the_other_fruits_stay(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes", 4)
    labels = json.loads((scenes / "000001" / "labels.json").read_text())
    kind = labels["objects"][0]["kind"]
    labels["objects"][0]["kind"] = kind[:-1] + "x" if len(kind) > 3 else kind + "x"
    (scenes / "000001" / "labels.json").write_text(json.dumps(labels))
    code, out, err = cli(capsys, "eval", RECIPE, "--out", run, "--data", scenes)
    assert code == 0, err
    said = [text for text in out.splitlines() if "not among data.kinds" in text]
    assert said == [f"1 fruits of kind {labels['objects'][0]['kind']!r} in 1 scenes (first 000001) are not among "
                    f"data.kinds (did you mean {kind!r}?); left out of every figure, the scenes' other fruits kept; "
                    f"kinds: " + ", ".join(json.loads((run / "train" / "classifier.json").read_text())["classes"])]
    report = json.loads((run / f"eval{data_suffix(scenes)}" / "metrics.json").read_text())
    total = sum(len(json.loads((scenes / n / "labels.json").read_text())["objects"]) for n in
                ("000000", "000001", "000002", "000003"))
    assert report["count"] == total - 1 and report["front_end"]["skipped_scenes"] == 0
    assert report["front_end"]["unknown_kinds"] == {labels["objects"][0]["kind"]: 1}


def test_unknown_kind_lines_by_hand():
    lines = unknown_kind_lines([("s1", "banan"), ("s2", "banan"), ("s2", "zzz")], ["banana", "fig"])
    assert lines == ["2 fruits of kind 'banan' in 2 scenes (first s1) are not among data.kinds (did you mean "
                     "'banana'?); left out of every figure, the scenes' other fruits kept; kinds: banana, fig",
                     "1 fruits of kind 'zzz' in 1 scenes (first s2) are not among data.kinds; left out of every "
                     "figure, the scenes' other fruits kept; kinds: banana, fig"]


def test_two_data_folders_of_one_name_keep_apart(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    first = copy_scenes(run, tmp_path / "a" / "photos", 3)
    second = copy_scenes(run, tmp_path / "b" / "photos", 5)
    for folder in (first, second):
        code, out, err = cli(capsys, "eval", RECIPE, "--out", run, "--data", folder)
        assert code == 0, err
    assert data_suffix(first) != data_suffix(second) and data_suffix(first).startswith("-photos-")
    a = json.loads((run / f"eval{data_suffix(first)}" / "metrics.json").read_text())
    b = json.loads((run / f"eval{data_suffix(second)}" / "metrics.json").read_text())
    assert a["front_end"]["scenes"] == 3 and b["front_end"]["scenes"] == 5


def test_validate_counts_the_scenes_of_data_path_against_the_split(smoke_runs, capsys):
    scenes = smoke_runs("fruit") / "data" / "scenes"
    code, out, err = cli(capsys, "validate", RECIPE, f"data.path={scenes}", "data.split=[0.9,0.1,0.0]")
    assert code == 2 and errors(err) == [
        "error: override 'data.split=[0.9,0.1,0.0]': data.split: [0.9, 0.1, 0.0] of the 120 scene folders of "
        "data.path leaves test without scenes ({'train': 108, 'val': 12, 'test': 0}); to test on another folder "
        "whole, set data.test_path to it and the test fraction to 0"]
    assert cli(capsys, "validate", RECIPE, f"data.path={scenes}")[0] == 0


def test_train_on_one_folder_and_test_on_another(smoke_runs, tmp_path, capsys):
    """data.test_path is the test split whole: train and verify score its every scene, the
    split's test fraction must be 0, and a folder without scenes is refused before any stage."""
    run = smoke_runs("fruit")
    scenes = sorted(p.name for p in (run / "data" / "scenes").iterdir() if p.is_dir())
    train, test = tmp_path / "mine", tmp_path / "other"
    for name in scenes[:40]:
        shutil.copytree(run / "data" / "scenes" / name, train / name)
    for name in scenes[40:46]:
        shutil.copytree(run / "data" / "scenes" / name, test / name)
    keys = [f"data.path={train}", f"data.test_path={test}"]
    code, out, err = cli(capsys, "validate", RECIPE, *keys)
    assert code == 2 and errors(err) == [
        f"error: {RECIPE.parent / 'fruit-sorter.yaml'}:38: data.split: [0.6, 0.2, 0.2] gives a test fraction, but data.test_path is the test "
        f"split; set the third fraction to 0"]
    (tmp_path / "empty").mkdir()
    code, out, err = cli(capsys, "validate", RECIPE, f"data.path={train}", f"data.test_path={tmp_path / 'empty'}",
                         "data.split=[0.8,0.2,0]")
    (line,) = errors(err)
    assert code == 2 and line.startswith("error: override 'data.test_path=") and line.endswith(
        f": data.test_path: {tmp_path / 'empty'}: holds no scene folder (background, frame, labels.json; see "
        f"datasets/README.md)")
    out_dir = tmp_path / "run"
    code, out, err = cli(capsys, "run", RECIPE, "--out", out_dir, *keys, "data.split=[0.8,0.2,0]")
    assert code in (0, 1), err                 # 1: the smoke gate may fail on so few scenes
    fruits = sum(len(json.loads((test / name / "labels.json").read_text())["objects"]) for name in scenes[40:46])
    trained = json.loads((out_dir / "train" / "metrics.json").read_text())
    verified = json.loads((out_dir / "verify" / "metrics.json").read_text())
    assert trained["count"] == verified["count"] == fruits
    assert trained["front_end"]["test"]["scenes"] == verified["front_end"]["scenes"] == 6
    assert trained["front_end"]["train"]["scenes"] + trained["front_end"]["val"]["scenes"] == 40
