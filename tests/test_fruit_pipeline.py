"""The fruit sorter (seed 002) end to end: recipes/fruit-sorter-smoke.yaml through data, train,
eval, quantize, export and verify.

What this proves: the exported threshold ROMs, read back from every file format, hold the
trained intervals (clamped to the feature word); the test vectors' expected classes are what
the trained rule (`threshold_classifier.predict`, an implementation independent of the
graph) answers; a C program that knows only the header classifies the vectors the same;
verify finds agreement 1.0 and the trained accuracy; too narrow feature words are caught by
the gate (exit 1); a user's folder with broken scenes is scored with those scenes reported
and counted; an edited ROM file and recipe mistakes are refused with one line (exit 2).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolchain import recipe as recipes
from toolchain.artifacts import read_json
from toolchain.cli import main
from toolchain.export import hardware_files, memory_files
from toolchain.features.fruit_dataset import FEATURES
from toolchain.fixedpoint.format import Fixed
from toolchain.pipelines import SCHEMAS
from toolchain.models import threshold_classifier as tc
from toolchain.provenance import data_suffix
from conftest import run_fixtures, smoke_recipe

SMOKE = str(smoke_recipe("fruit"))


run_folder, run_copy = run_fixtures("fruit")


def _intervals(out: Path) -> tc.Intervals:
    return tc.Intervals.from_dict(read_json(out / "train" / "classifier.json"))


def _vectors(out: Path) -> tuple[np.ndarray, np.ndarray]:
    tensors = read_json(out / "export" / "manifest.json")["graph"]["tensors"]
    width, class_bits = (Fixed.parse(tensors[name]["format"]).bits for name in ("features", "class"))
    count = read_json(out / "export" / "metrics.json")["test_vectors"]
    words = memory_files.read(out / "export" / "vectors_in.mem", "mem", width, count * len(FEATURES))
    classes = memory_files.read(out / "export" / "vectors_out.mem", "mem", class_bits, count)
    return np.asarray(words, np.int64).reshape(count, len(FEATURES)), np.asarray(classes, np.int64)


def test_train_reports_the_papers_tables_and_the_baselines(run_folder):
    metrics = read_json(run_folder / "train" / "metrics.json")
    kinds = metrics["classes"]
    assert len(kinds) == 13 and len(metrics["table"]) == 14              # header + one line per kind
    intervals = _intervals(run_folder)
    hue = FEATURES.index("hue")
    wrapping = [k for i, k in enumerate(kinds) if intervals.low[i, hue] > intervals.high[i, hue]]
    assert wrapping and set(wrapping) <= {"red_apple", "orange", "dragon_fruit", "grape", "mangosteen"}
    for i, kind in enumerate(kinds):       # the paper's form: a red hue as "0~15, 300~359"
        cell = f"0~{intervals.high[i, hue]}, {intervals.low[i, hue]}~359"
        assert (cell in metrics["table"][1 + i]) == (kind in wrapping)
    assert set(metrics["baselines"]) == {"decision_tree", "knn"}
    assert metrics["table5"]["yellow_pear"]["paper"] == 0.93
    # every labelled fruit of the test scenes is scored: a row of its own, or a miss
    from toolchain.pipelines import fruit_sorter

    recipe = recipes.load(SMOKE, [], SCHEMAS)
    root = run_folder / "data" / "scenes"
    labelled = sum(len(read_json(root / name / "labels.json")["objects"])
                   for name in fruit_sorter.split_scenes(recipe, root)["test"])
    scored = metrics["front_end"]["test"]
    assert metrics["count"] == labelled == scored["objects_scored"] + scored["missed_fruits"]
    assert np.asarray(metrics["confusion"]).sum() + metrics["misses"] == labelled
    assert (run_folder / "train" / "confusion.png").stat().st_size > 1000


@pytest.mark.parametrize("source", ["coe", "mem", "mif", "c", "vhdl"])
def test_every_export_format_holds_the_trained_intervals(run_folder, source):
    intervals = _intervals(run_folder)
    graph = hardware_files.read(run_folder / "export", source)
    top = (1 << graph.tensors["features"].format.bits) - 1
    assert graph.params["threshold_low"].words.tolist() == np.clip(intervals.low, 0, top).tolist()
    assert graph.params["threshold_high"].words.tolist() == np.clip(intervals.high, 0, top).tolist()
    assert graph.ops[0].attrs["wrap"] == [FEATURES.index("hue")]


def test_the_vectors_expect_what_the_trained_rule_answers(run_folder):
    words, classes = _vectors(run_folder)
    assert len(words) == 40 and len(set(classes.tolist())) > 5
    assert classes.tolist() == tc.predict(words, _intervals(run_folder)).tolist()


def _classified_by_the_c_header(run: Path, tmp_path: Path) -> tuple[list, np.ndarray, np.ndarray]:
    """tests/c/classify_from_header.c built on the run's exported header and run on its test
    vectors: (each answer [class, per-class figures...], the vectors' words, their classes)."""
    header = next((run / "export").glob("*_classifier.h"))
    program = tmp_path / "classify"
    source = Path(__file__).parent / "c" / "classify_from_header.c"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror",
                    f"-DCLASSIFIER_HEADER=\"{header}\"", str(source), "-o", str(program)], check=True)
    words, classes = _vectors(run)
    text = "\n".join(" ".join(map(str, row)) for row in words.tolist()) + "\n"
    done = subprocess.run([str(program)], input=text, capture_output=True, text=True, check=True)
    return [list(map(int, line.split())) for line in done.stdout.splitlines()], words, classes


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
def test_the_classifier_computed_from_the_c_header_alone(run_folder, tmp_path):
    answers, words, classes = _classified_by_the_c_header(run_folder, tmp_path)
    assert [a[0] for a in answers] == classes.tolist()
    intervals = _intervals(run_folder)
    assert intervals.rule == "nearest"               # the default; the priority rule's votes: test below
    keys = tc.distances(words, intervals) * len(intervals.classes) + tc.ranks(intervals.classes)[None]
    assert [a[1:] for a in answers] == keys.tolist()


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
def test_the_papers_priority_rule_computed_from_the_c_header_alone(run_folder, tmp_path):
    paper = tmp_path / "paper"
    shutil.copytree(run_folder, paper, symlinks=True)
    for stage in ("train", "quantize", "export", "verify"):
        assert main([stage, SMOKE, "train.rule=priority", "train.bounds=quantile", "--out", str(paper)]) == 0
    answers, words, classes = _classified_by_the_c_header(paper, tmp_path)
    intervals = _intervals(paper)
    assert intervals.rule == "priority" and [a[0] for a in answers] == classes.tolist()
    assert [a[1:] for a in answers] == tc.votes(words, intervals).tolist()


def test_verify_agrees_fruit_for_fruit(run_folder):
    report = read_json(run_folder / "verify" / "metrics.json")
    assert report["agreement"] == 1.0 and report["disagreements"] == 0
    assert report["deployed_accuracy"] == report["trained_accuracy"] == read_json(
        run_folder / "train" / "metrics.json")["accuracy"]
    assert report["gate"]["passed"] is True
    manifest = read_json(run_folder / "export" / "manifest.json")
    front = manifest["arithmetic"]["front_end"]
    recipe = recipes.load(SMOKE, [], SCHEMAS)
    assert front["settings"] == {k: v for k, v in recipe.features.to_dict().items()}
    assert front["luma"] == "Y = (77 R + 150 G + 29 B + 128) >> 8"
    header = next((run_folder / "export").glob("*_classifier.h")).read_text()
    assert "#define CLASS_BANANA 2" in header
    assert f"#define FRONT_END_THRESHOLD {recipe.features.threshold}" in header
    assert f"#define FRONT_END_PLATFORM_2 {recipe.features.platform[2]}" in header


def test_the_gate_fails_below_its_accuracy(run_copy, tmp_path, capsys):
    """A folder of test scenes where one fruit is labelled as another kind: the sorter names it
    as before, that fruit is an error, and a gate asking for accuracy 1.0 exits 1."""
    user = tmp_path / "relabelled"
    root = run_copy / "data" / "scenes"
    for name in sorted(p.name for p in root.iterdir() if p.is_dir())[:6]:
        shutil.copytree(root / name, user / name)
    first = sorted(user.iterdir())[0] / "labels.json"
    labels = read_json(first)
    labels["objects"][0]["kind"] = "grape" if labels["objects"][0]["kind"] != "grape" else "banana"
    first.write_text(json.dumps(labels))
    assert main(["verify", SMOKE, "gate.min_deployed_accuracy=1.0", "--data", str(user), "--out", str(run_copy)]) == 1
    assert "gate.min_deployed_accuracy" in capsys.readouterr().err
    report = read_json(run_copy / f"verify{data_suffix(user)}" / "metrics.json")
    assert report["gate"]["passed"] is False and report["deployed_accuracy"] < 1.0 and report["agreement"] == 1.0


def test_a_classifier_that_answers_otherwise_fails_the_agreement(run_folder, tmp_path):
    """The threshold words of the kind answered most often set to the largest word (no fruit
    reaches it): the graph answers those fruits unlike the trained intervals, and the score
    names the disagreement as the gate's failure."""
    from toolchain.pipelines import fruit_sorter

    recipe = recipes.load(SMOKE, [], SCHEMAS)
    confusion = np.asarray(read_json(run_folder / "verify" / "metrics.json")["confusion"])
    kind = int(confusion.sum(axis=0).argmax())
    graph = hardware_files.read(run_folder / "export", "coe")
    top = (1 << graph.tensors["features"].format.bits) - 1
    graph.params["threshold_low"].words[kind] = top
    graph.params["threshold_high"].words[kind] = top
    scored = fruit_sorter.DEPLOYMENT.score(recipe, run_folder, graph, lambda suffix: tmp_path, None)
    assert scored.report["disagreements"] == confusion[:, kind].sum()
    assert scored.report["agreement"] < 1.0 and "unlike the trained one" in scored.failure


def test_a_users_folder_with_broken_scenes(run_copy, tmp_path, capsys):
    scenes = sorted(p for p in (run_copy / "data" / "scenes").iterdir() if p.is_dir())[:8]
    user = tmp_path / "user"
    for scene in scenes:
        shutil.copytree(scene, user / scene.name)
    (user / scenes[0].name / "frame.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    (user / scenes[1].name / "labels.json").write_text("{\"objects\": 3}")
    code = main(["verify", SMOKE, "--data", str(user), "--out", str(run_copy)])
    printed = capsys.readouterr().out
    assert code in (0, 1)
    assert f"skipped {user / scenes[0].name}" in printed and f"skipped {user / scenes[1].name}" in printed
    report = read_json(run_copy / f"verify{data_suffix(user)}" / "metrics.json")
    assert report["front_end"]["skipped_scenes"] == 2 and report["agreement"] == 1.0


def test_mistakes_are_refused_with_one_line(run_copy, tmp_path, capsys):
    assert main(["validate", SMOKE, "features.light=sun"]) == 2
    assert main(["validate", SMOKE, "features.threshld=3"]) == 2
    assert "did you mean" in capsys.readouterr().err
    out = run_copy
    assert main(["verify", SMOKE, "--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    coe = out / "export" / "threshold_low.coe"
    coe.write_text(coe.read_text().replace(",", ";", 1))
    assert main(["verify", SMOKE, "--out", str(out)]) == 2
    assert "threshold_low.coe" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("ghdl") is None, reason="GHDL is not installed")
def test_ghdl_analyses_the_package_and_reads_the_thresholds(run_folder, tmp_path):
    package = next((run_folder / "export").glob("*_classifier_pkg.vhd"))
    name = package.name[:-len("_pkg.vhd")]
    shutil.copy(package, tmp_path / package.name)
    (tmp_path / "read_back.vhd").write_text(
        f"library work;\nuse work.{name}.all;\nentity read_back is end entity;\n"
        "architecture a of read_back is begin\n  process begin\n"
        "    report \"low=\" & integer'image(THRESHOLD_LOW(0)) & \" high_last=\" & "
        "integer'image(THRESHOLD_HIGH(THRESHOLD_HIGH'high)) & \" banana=\" & integer'image(CLASS_BANANA) & "
        "\" threshold=\" & integer'image(FRONT_END_THRESHOLD);\n    wait;\n  end process;\nend architecture;\n")
    for step in (["-a", package.name], ["-a", "read_back.vhd"], ["-e", "read_back"]):
        subprocess.run(["ghdl", *step[:1], "--std=08", *step[1:]], cwd=tmp_path, check=True, capture_output=True)
    out = subprocess.run(["ghdl", "-r", "--std=08", "read_back"], cwd=tmp_path, capture_output=True, text=True,
                         check=True).stdout
    graph = hardware_files.read(run_folder / "export", "coe")
    low, high = graph.params["threshold_low"].words, graph.params["threshold_high"].words
    threshold = recipes.load(SMOKE, [], SCHEMAS).features.threshold
    assert f"low={low[0, 0]} high_last={high[-1, -1]} banana=2 threshold={threshold}" in out
