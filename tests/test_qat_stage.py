"""The qat stage: fine-tuning the quantized graph in its own arithmetic, exported as it was trained.

What this proves (`pipelines/deployment.qat`, `train/qat.py`): on the chain-code smoke run at
3-bit ROM words, where post-training quantization loses most of the accuracy, `toolchain qat`
wins it back; the graph it writes gives on the test split exactly the words of the
fine-tuning forward pass; export writes that graph, and verify's deployed accuracy is qat's
test accuracy to every digit. The same recipe gives the same bytes again; a run stopped
after an epoch resumes to the very values of an unstopped one; the kept epoch is the best on
validation, quantize's own graph included; the user's mistakes are one line, exit 2 (no
epochs asked for, a family without trained weights, a qat result older than the recipe).
On the TYDET smoke run, direct and Winograd + fused, export writes qat's graph and verify's
deployed mAP is qat's test figure.
"""

import json

import numpy as np
import pytest
import torch
from conftest import error_lines, random_core, run_cli, run_fixtures, smoke_recipe

from toolchain import recipe as recipes
from toolchain.errors import RunFailure, UserError
from toolchain.export import hardware_files
from toolchain.fixedpoint import engine, graph_training
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.pipelines import SCHEMAS, deployment, family_commands, pipeline
from toolchain.train import checkpoint, qat as qat_loop

run_folder, run_copy = run_fixtures("chaincode")
# 3-bit ROM words, 20 short epochs (120 training images); the gate is not what is tested here
NARROW = ["hardware.rom1_bits=3", "hardware.rom2_bits=3", "qat.epochs=20", "qat.batch_size=16",
          "gate.min_deployed_accuracy=0", "gate.max_drop=1"]


def metrics(folder):
    return json.loads((folder / "metrics.json").read_text())


@pytest.mark.slow
def test_qat_wins_back_narrow_rom_words_and_verify_reports_its_figure_exactly(run_copy, capsys):
    recipe = smoke_recipe("chaincode")
    for command in ("quantize", "qat", "export", "verify"):
        code, out, err = run_cli(capsys, command, recipe, *NARROW, "--out", run_copy)
        assert code == 0, err
    qat = metrics(run_copy / "qat")
    assert qat["test"]["qat"] > qat["test"]["quantize"] + 0.1          # 3-bit ROMs: PTQ loses a lot here
    assert qat["val"]["qat"] >= qat["val"]["quantize"]
    assert qat["words_equal_to_training_forward"]["samples"] > 0
    assert metrics(run_copy / "verify")["deployed_accuracy"] == qat["test"]["qat"]
    assert (run_copy / "qat" / "curves.png").stat().st_size > 0

    # the exported graph is qat's, not quantize's
    tuned = IntegerGraph.load(run_copy / "qat")
    assert not np.array_equal(tuned.params["rom1"].words, IntegerGraph.load(run_copy / "quantize").params["rom1"].words)
    exported = hardware_files.read(run_copy / "export", "coe")
    for name in ("rom1", "bias1", "rom2", "bias2"):
        assert np.array_equal(exported.params[name].words, tuned.params[name].words), name

    # its words on the test split are those of the fine-tuning forward pass, checked here again
    loaded = recipes.load(recipe, NARROW, SCHEMAS)
    test = pipeline("chaincode").encoded_split(loaded, run_copy, tuned.meta["classes"], "test")
    codes = test.codes[test.found]
    words = graph_training.forward(tuned, {"codes": codes}, graph_training.trainable_values(tuned))
    deployed = engine.run(tuned, {"codes": codes})
    for name, tensor in words.items():
        assert np.array_equal(tensor.detach().numpy(), deployed.words(name)), name

    # the same recipe again: the same bytes
    first = (run_copy / "qat" / "graph.npz").read_bytes()
    code, _, err = run_cli(capsys, "qat", recipe, *NARROW, "--out", run_copy)
    assert code == 0, err
    assert (run_copy / "qat" / "graph.npz").read_bytes() == first

    # a qat result made with other settings is refused by export, naming the stage to re-run
    code, _, err = run_cli(capsys, "export", recipe, *NARROW, "qat.epochs=21", "--out", run_copy)
    assert code == 2
    assert any(line.endswith("qat.epochs=20, the recipe now says 21") for line in error_lines(err)), err


def test_qat_without_epochs_and_on_the_sorter_is_one_line_exit_2(run_folder, capsys):
    code, _, err = run_cli(capsys, "qat", smoke_recipe("chaincode"), "--out", run_folder)
    assert code == 2 and error_lines(err) == [
        "error: chaincode-mlp-smoke: qat.epochs is 0, so there is nothing to fine-tune; set qat.epochs "
        "(for example qat.epochs=5)"]
    code, _, err = run_cli(capsys, "qat", smoke_recipe("fruit"), "--out", run_folder)
    assert code == 2 and "has no qat command" in err and len(error_lines(err)) == 1


def test_run_takes_qat_between_quantize_and_export_only_where_the_recipe_fine_tunes():
    for task in ("chaincode", "detector"):
        names = list(pipeline(task).COMMANDS)
        assert names.index("quantize") + 1 == names.index("qat") == names.index("export") - 1
    assert "qat" not in pipeline("fruit_sorter").COMMANDS

    taken = []
    stages = {name: (lambda name: lambda recipe, out: taken.append(name) or name)(name)
              for name in ("data", "train", "quantize", "qat", "export", "verify")}
    run = family_commands.commands(stages)["run"]

    class Recipe:
        class data:
            path = None

        class qat:
            epochs = 0

    run(Recipe, None)
    assert taken == ["data", "train", "quantize", "export", "verify"]
    taken.clear()
    Recipe.qat.epochs = 2
    run(Recipe, None)
    assert taken == ["data", "train", "quantize", "qat", "export", "verify"]


def test_a_checkpoint_is_resumed_across_checkpoint_every_and_not_across_other_qat_settings():
    load = lambda *keys: recipes.load(smoke_recipe("chaincode"), ["qat.epochs=5", *keys], SCHEMAS)
    digest = deployment.qat_digest(load(), "f" * 16)
    assert deployment.qat_digest(load("qat.checkpoint_every=3"), "f" * 16) == digest
    for other in (["qat.lr=0.01"], ["qat.epochs=6"], ["qat.batch_size=8"], ["seed=1"]):
        assert deployment.qat_digest(load(*other), "f" * 16) != digest, other
    assert deployment.qat_digest(load(), "e" * 16) != digest          # another quantize result


# ---- the loop itself, on a random MLP core --------------------------------------------------

def core_task(graph, rng):
    codes = rng.integers(0, 1 << graph.tensors["codes"].format.bits, (96, graph.tensors["codes"].shape[0]))
    labels = torch.as_tensor(rng.integers(0, graph.tensors["acc2"].shape[0], 96))
    step = 2.0 ** -graph.tensors["acc2"].format.exp
    scored = []

    def score(tuned):
        scored.append(tuned)
        return (float((engine.run(tuned, {"codes": codes[64:]}).words("class") == labels[64:].numpy()).mean()),)

    task = qat_loop.QatTask(count=64, batch=lambda i, epoch: ({"codes": codes[i]}, labels[i]),
                            until=frozenset({"acc2"}),
                            loss=lambda words, y: torch.nn.functional.cross_entropy(words["acc2"] * step, y),
                            score=score, figure="accuracy", test=lambda tuned: 0.0, test_inputs=lambda: [])
    return task, scored


def test_a_stopped_fine_tuning_resumes_to_the_values_of_one_never_stopped(tmp_path):
    graph = random_core(np.random.default_rng(11))
    settings = qat_loop.QatSettings(epochs=4, lr=0.05, batch_size=16, checkpoint_every=1)
    whole = qat_loop.fine_tune(graph, core_task(graph, np.random.default_rng(1))[0], settings, 5,
                               tmp_path / "whole.pt", "d")

    task, scored = core_task(graph, np.random.default_rng(1))

    def stop_after_two(tuned):           # a second Ctrl-C during epoch 3's scoring: nothing more saved
        if len(scored) == 3:
            raise KeyboardInterrupt
        return task.score(tuned)

    stopping = qat_loop.QatTask(**{**task.__dict__, "score": stop_after_two})
    with pytest.raises(RunFailure, match="epoch 2"):
        qat_loop.fine_tune(graph, stopping, settings, 5, tmp_path / "stopped.pt", "d")
    resumed = qat_loop.fine_tune(graph, core_task(graph, np.random.default_rng(1))[0], settings, 5,
                                 tmp_path / "stopped.pt", "d")
    assert resumed.resumed_from == 2
    assert resumed.history == whole.history and resumed.best_epoch == whole.best_epoch
    for name in ("rom1", "bias1", "rom2", "bias2"):
        assert np.array_equal(resumed.graph.params[name].words, whole.graph.params[name].words), name


def test_a_damaged_checkpoint_is_one_line_saying_to_delete_it(tmp_path):
    graph = random_core(np.random.default_rng(11))
    settings = qat_loop.QatSettings(epochs=3, lr=0.05, batch_size=16, checkpoint_every=1)
    task, _ = core_task(graph, np.random.default_rng(1))
    qat_loop.fine_tune(graph, task, settings, 5, tmp_path / "c.pt", "d")
    saved = torch.load(tmp_path / "c.pt", weights_only=True)
    saved["finished"], saved["epoch"], saved["best_epoch"] = False, 1, 0     # as if stopped after epoch 1 ...
    saved["history"] = {name: values[:2] for name, values in saved["history"].items()}
    good = dict(saved)
    saved["values"] = {**saved["values"], "rom1": saved["values"]["rom1"][:1]}     # ... with a cut tensor
    checkpoint.save(tmp_path / "c.pt", saved)             # as the toolchain writes one (so it owns it)
    with pytest.raises(UserError) as refused:
        qat_loop.fine_tune(graph, task, settings, 5, tmp_path / "c.pt", "d")
    line = str(refused.value)
    assert line.startswith(f"{tmp_path / 'c.pt'}: not a usable checkpoint of this run (values['rom1'] is ")
    assert line.endswith("; delete it to start afresh") and "\n" not in line
    checkpoint.save(tmp_path / "c.pt", good)               # the same file whole resumes
    assert qat_loop.fine_tune(graph, task, settings, 5, tmp_path / "c.pt", "d").resumed_from == 1


def test_the_kept_graph_is_the_best_on_validation_with_quantizes_own_graph_taking_part(tmp_path):
    graph = random_core(np.random.default_rng(4))
    task, scored = core_task(graph, np.random.default_rng(2))
    result = qat_loop.fine_tune(graph, task, qat_loop.QatSettings(3, 0.05, 16, 1), 0, tmp_path / "c.pt", "d")
    figures = result.history["val"]
    assert result.history["epoch"] == [0, 1, 2, 3] and result.history["loss"][0] is None
    assert result.best_epoch == int(np.argmax(figures))          # the first of equal figures
    best = scored[result.best_epoch]
    for name, param in best.params.items():
        assert np.array_equal(result.graph.params[name].words, param.words), name
    assert all(str(result.graph.params[n].format) == str(graph.params[n].format) for n in graph.params)

    # where no epoch beats quantize's graph on validation, quantize's graph is what comes back
    never = qat_loop.QatTask(**{**task.__dict__, "score": lambda tuned: (0.0,) if tuned is not graph else (1.0,)})
    kept = qat_loop.fine_tune(graph, never, qat_loop.QatSettings(2, 0.05, 16, 1), 0, tmp_path / "n.pt", "d")
    assert kept.best_epoch == 0
    for name, param in graph.params.items():
        assert np.array_equal(kept.graph.params[name].words, param.words), name


tydet_folder, tydet_copy = run_fixtures("tydet")


@pytest.mark.slow
@pytest.mark.parametrize("form", [[], ["quantize.default.conv=winograd", "quantize.default.pool=fused"]],
                         ids=["direct", "winograd-fused"])
def test_the_detectors_qat_graph_is_what_verify_scores(tydet_copy, capsys, form):
    recipe = smoke_recipe("tydet")
    tuned = ["qat.epochs=1", "quantize.kinds.head.activation_bits=8", *form]
    for command in ("quantize", "qat", "export", "verify"):
        code, out, err = run_cli(capsys, command, recipe, *tuned, "--out", tydet_copy)
        assert code == 0, err
    qat = metrics(tydet_copy / "qat")
    assert qat["figure"] == "mAP@0.5" and qat["words_equal_to_training_forward"]["samples"] == 8
    assert len(qat["history"]["loss"]) == 2 and qat["history"]["loss"][1] > 0
    assert metrics(tydet_copy / "verify")["deployed"]["map50"] == qat["test"]["qat"]
    exported, tuned_graph = hardware_files.read(tydet_copy / "export", "bin"), IntegerGraph.load(tydet_copy / "qat")
    assert any(op.kind == "conv_pool" for op in tuned_graph.ops) == bool(form)
    for name, param in tuned_graph.params.items():
        assert np.array_equal(exported.params[name].words, param.words), name
