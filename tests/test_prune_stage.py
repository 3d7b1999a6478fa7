"""`toolchain prune` end to end on the TYDET smoke recipe: files Darknet loads, the figures, the gate, resume."""

import json
import shutil

import cv2
import numpy as np
import torch

from toolchain import recipe as recipes
from toolchain.cli import main
from toolchain.data.yolo_labels import read_yolo
from toolchain.models import darknet
from toolchain.models.darknet_cfg import layer_sections, read_cfg
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_folder import images_of, load_model
from conftest import run_fixtures, smoke_recipe

SMOKE = smoke_recipe("tydet")


run_folder, run_copy = run_fixtures("tydet")


def test_prune_writes_a_smaller_darknet_model_that_opencv_runs_alike(run_folder):
    trained = read_cfg(run_folder / "train" / "model.cfg")
    pruned = read_cfg(run_folder / "prune" / "model.cfg")
    assert len(layer_sections(pruned)) == len(layer_sections(trained)) - 7, "the 26 x 26 branch (7 layers) went"
    metrics = json.loads((run_folder / "prune" / "metrics.json").read_text())
    filters = [s.get_int("filters", 1) for s in layer_sections(pruned) if s.type == "convolutional"]
    assert [metrics["channels"][str(i)]["after"] for i in sorted(map(int, metrics["channels"]))] == filters[:-1]
    assert all(n % 8 == 0 for n in filters[:-1]) and filters[-1] == 3 * (5 + 5), "tiles of 8; the head conv whole"
    recipe = recipes.load(SMOKE, [], SCHEMAS)
    model, _ = load_model(recipe, run_folder, "prune")
    assert darknet.count_parameters(model) == metrics["parameters"]["pruned"] < metrics["parameters"]["degraded"]
    samples, _ = read_yolo(run_folder / "data" / "dataset", "test")
    batch = images_of(recipe, samples[:2], model).batch(range(2))[0].contiguous()
    net = cv2.dnn.readNetFromDarknet(str(run_folder / "prune" / "model.cfg"), str(run_folder / "prune" / "model.weights"))
    net.setInput(batch.numpy())
    with torch.no_grad():
        want = model(batch)[0]
    got = net.forward(f"conv_{model.yolo_heads[0].layer - 1}")
    np.testing.assert_allclose(got, want.numpy(), atol=1e-4 * max(1.0, float(want.abs().max())))


def test_prune_reports_each_model_and_eval_scores_the_pruned_one(run_folder):
    metrics = json.loads((run_folder / "prune" / "metrics.json").read_text())
    assert [row["grid"] for row in metrics["heads"]] == ["3x3", "6x6", "all"] and metrics["dropped_heads"] == [1]
    assert set(metrics["test"]) == {"trained", "degraded", "pruned", "fine_tuned"}
    assert metrics["fine_tune"]["epochs"] == 1 and metrics["gate"]["passed"]
    assert metrics["border_effect"]["border_max"] > 0, "zero padding at the borders still sees the removed channels"
    evaluated = json.loads((run_folder / "eval" / "metrics.json").read_text())
    assert evaluated["map50"] == metrics["test"]["fine_tuned"]["map50"]
    for plot in ("thresholds.png", "channels.png"):
        assert (run_folder / "prune" / plot).read_bytes()[:4] == b"\x89PNG"


def test_the_gate_fails_the_pruned_model_with_exit_1(run_copy, capsys):
    code = main(["prune", str(SMOKE), "gate.min_map50=0.99", "--out", str(run_copy)])
    err = capsys.readouterr().err
    assert code == 1 and err.strip().splitlines()[-1].startswith("failed: gate: pruned test mAP@0.5")


def test_prune_without_a_prune_section_is_a_user_error(run_copy, capsys):
    code = main(["prune", str(SMOKE), "prune.drop_heads=[]", "prune.rule=none", "--out", str(run_copy)])
    assert code == 2 and "prune: nothing to do" in capsys.readouterr().err


def test_fine_tuning_with_distillation_is_another_result_that_later_stages_tell_apart(run_folder, tmp_path, capsys):
    out = tmp_path / "run"
    for stage in ("data", "train"):
        shutil.copytree(run_folder / stage, out / stage)
    assert main(["prune", str(SMOKE), "prune.distill=1.0", "--out", str(out)]) == 0
    made = recipes.load(out / "prune" / "recipe.yaml", [], SCHEMAS)
    assert made.prune.distill == 1.0
    ours, plain = (folder / "prune" / "model.weights" for folder in (out, run_folder))
    assert ours.read_bytes() != plain.read_bytes(), "the teacher's term changed the fine-tuned weights"
    assert main(["eval", str(SMOKE), "prune.distill=1.0", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["eval", str(SMOKE), "--out", str(out)]) == 2
    assert "was made with prune.distill=1.0, the recipe now says 0.0" in capsys.readouterr().err
