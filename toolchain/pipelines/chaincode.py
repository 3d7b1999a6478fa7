"""The chain-code MLP pipeline of seed 000, one function per CLI command.

    data      render the wooden-piece scenes (or check the user's folder)  -> <out>/data/
    train     pre-process, split 60/20/20, back-propagation, early stopping -> <out>/train/
    eval      the float network on the test split or on --data DIR        -> <out>/eval[-DIR]/
    quantize  dynamic fixed point into the MLP core's integer graph       -> <out>/quantize/
    qat       its weights fine-tuned through the ROMs, where qat.epochs asks -> <out>/qat/
    export    ROM images, C/VHDL headers, ONNX, test vectors, manifest    -> <out>/export/
    verify    the exported files run bit-true; accuracy and the gate      -> <out>/verify[-DIR]/
    run       all of them in order

quantize, qat, export and verify are the shared deployment stages (`pipelines/deployment.py`);
`Deployment` below is this family's adapter to them.

Each stage writes its resolved recipe, metrics.json and stage.json (the keys and earlier
results it was made from, `STAGES`) into its folder and returns the one line the CLI prints;
a stage that reads an earlier stage's results first checks that they fit its recipe.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import torch

from toolchain import plots, provenance
from toolchain.data import image_folder, wooden_pieces
from toolchain.errors import UserError, require_measured
from toolchain.export import coverage_vectors, hardware_files, onnx_mlp, test_vectors, verilog_core
from toolchain.features.dataset_codes import Encoded, encode
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import mlp_core, rtl_simulation
from toolchain.messages import say
from toolchain.metrics.classification import MISS, classification_report
from toolchain.models.mlp import MLP, build
from toolchain.parallel import ordered_map
from toolchain.pipelines import deployment
from toolchain.pipelines.chaincode_schema import SCHEMA
from toolchain.pipelines import family_commands
from toolchain.train import checkpoint
from toolchain.train.device import checked_device
from toolchain.train.classifier import fit, loss_fn
from toolchain.train.qat import QatTask

__all__ = ["SCHEMA", "COMMANDS"]

# The recipe keys that decide each stage's result (each includes those of the stages it reads).
_DATA = ("seed", "data.path", "data.classes", "data.scenes")
_TRAIN = _DATA + ("data.split", "features", "model", "train")
_QUANTIZE = _TRAIN + ("hardware", "quantize")
_QAT = _QUANTIZE + ("qat",)
STAGES = provenance.Stages({
    "data": _DATA, "train": _TRAIN, "eval": _TRAIN, "quantize": _QUANTIZE, "qat": _QAT,
    "export": _QAT + ("export",), "verify": _QAT + ("export", "verify", "gate"),
}, ignored=("train.checkpoint_every", "qat.checkpoint_every"))


dataset_root = functools.partial(family_commands.dataset_root, rendered="images")


def data(recipe, out: Path) -> str:
    folder = out / "data"
    outputs = ()
    if recipe.data.path:
        found = image_folder.scan(Path(recipe.data.path), recipe.data.classes)
        check = functools.partial(image_folder.image_problem, max_pixels=recipe.limits.image_pixels)
        images = ordered_map(check, found.paths, recipe.workers, "check images")
        unreadable = [problem for problem in images if problem]
        metrics = {"source": str(found.root), "images": len(found.paths) - len(unreadable),
                   "per_class": _count(found.labels, recipe.data.classes), "unreadable": len(unreadable),
                   "problems": unreadable + found.ignored}
        for line in unreadable + found.ignored:
            say(f"skipped {line}")
    else:
        scenes = recipe.data.scenes
        card = wooden_pieces.write_dataset(folder / "images", recipe.data.classes, scenes.per_class, recipe.seed,
                                           scenes.width, scenes.height, scenes.target, scenes.distractors,
                                           scenes.style, recipe.workers)
        metrics = {"source": str(folder / "images"), "images": card["images_per_class"] * len(card["classes"]),
                   "per_class": {c: scenes.per_class for c in recipe.data.classes}, "unreadable": 0, "card": card}
        outputs = provenance.dataset_records(folder, "images")
    STAGES.record(folder, "data", recipe, metrics, {}, outputs)
    return (f"data: {metrics['images']} images in {len(recipe.data.classes)} classes at {metrics['source']}"
            + (f" ({metrics['unreadable']} unreadable, skipped)" if metrics["unreadable"] else ""))


def _count(labels, classes) -> dict:
    counts = np.bincount(np.asarray(labels, int), minlength=len(classes))
    return {name: int(counts[i]) for i, name in enumerate(classes)}


def train(recipe, out: Path) -> str:
    folder = out / "train"
    checked_device(recipe.device)
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe))
    STAGES.writable(folder, "model.pt", "curves.png", "confusion.png")   # last.pt is checked as a checkpoint
    found = image_folder.scan(dataset_root(recipe, out), recipe.data.classes)
    split = image_folder.split_indices(found.labels, recipe.data.split, recipe.seed)
    _check_split(found, split, recipe)
    extra = np.zeros(len(found.paths), np.int64)
    extra[split["train"]] = recipe.train.origin_shifts
    encoded = encode(found.paths, found.labels, recipe, extra)
    tensors = {}
    for name, index in split.items():
        usable = index[encoded.found[index]]
        codes, labels = [encoded.codes[usable]], [encoded.labels[usable]]
        if name == "train" and recipe.train.origin_shifts:
            codes += [encoded.extra[i] for i in usable]
            labels += [np.full(recipe.train.origin_shifts, encoded.labels[i]) for i in usable]
        tensors[name] = (torch.from_numpy(np.concatenate(codes)), torch.from_numpy(np.concatenate(labels)))
    if len(tensors["train"][0]) == 0:
        raise UserError(f"{found.root}: no training image has an object of the target colour "
                        f"(check features.colour against the images)")

    torch.manual_seed(recipe.seed)
    model = build(architecture(recipe), recipe.model.init, recipe.seed)
    run_digest = checkpoint.digest(_training_inputs(recipe), [str(p) for p in found.paths])
    result = fit(model, tensors, recipe.train, recipe.seed, folder / "last.pt", run_digest, recipe.device)
    model.cpu()
    checkpoint.save(folder / "model.pt", {
        "arch": model.arch(), "model": model.state_dict(), "classes": list(recipe.data.classes),
        "features": recipe.features.to_dict(), "digest": run_digest,
    })

    test = split["test"]
    report = _report(model, encoded, test, recipe)
    report.update({
        "split_accuracy": {name: _report(model, encoded, index, recipe)["accuracy"] for name, index in split.items()},
        "epochs": result.epochs_run, "best_epoch": result.best_epoch, "stop_reason": result.stop_reason,
        "resumed_from": result.resumed_from,
        "preprocessing": {"images": len(found.paths), "misses": len(encoded.misses),
                          "skipped_unreadable": len(encoded.unreadable)},
        "history": result.history,
    })
    plots.training_curves(result.history, result.best_epoch, recipe.train.loss, folder / "curves.png")
    plots.confusion_matrix(report["confusion"], recipe.data.classes,
                           f"test split: accuracy {report['accuracy']:.3f}", folder / "confusion.png")
    STAGES.record(folder, "train", recipe, report, inputs, ("model.pt",), provenance.user_folders(recipe))
    resumed = f", resumed at epoch {result.resumed_from}" if result.resumed_from else ""
    return (f"train: test accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']}), "
            f"MSE {report['mse']:.4f}, best epoch {result.best_epoch} of {result.epochs_run} "
            f"({result.stop_reason}){resumed} -> {folder}")


def _check_split(found: image_folder.ImageFolder, split: dict, recipe) -> None:
    """Every split must hold images of every class, or its figures mean nothing (NaN, then a crash at export)."""
    labels = np.asarray(found.labels)
    for name, index in split.items():
        empty = [c for i, c in enumerate(recipe.data.classes) if not np.any(labels[index] == i)]
        if empty:
            raise UserError(f"{found.root}: data.split {list(recipe.data.split)} leaves the {name} split without "
                            f"images of {', '.join(empty)}; add images or change data.split")


def architecture(recipe) -> dict:
    """The MLP the recipe describes: parts inputs, one output per class."""
    return {"kind": "mlp", "inputs": recipe.features.parts, "hidden": recipe.model.hidden,
            "outputs": len(recipe.data.classes), "levels": recipe.features.levels,
            "activation": recipe.model.activation}


def _training_inputs(recipe) -> dict:
    """What decides the trained weights (not the device or the worker count)."""
    values = recipe.to_dict()
    return {k: values[k] for k in ("seed", "data", "features", "model", "train")}


@torch.no_grad()
def _report(model: MLP, encoded: Encoded, index: np.ndarray, recipe, classes=None) -> dict:
    classes = classes or list(recipe.data.classes)
    index = index[encoded.readable[index]]
    found = index[encoded.found[index]]
    predictions = np.full(len(index), MISS, np.int64)
    mse = None                          # no code vector at all: every image a miss, no output to compare
    if len(found):
        outputs = model(torch.from_numpy(encoded.codes[found]))
        predictions[encoded.found[index]] = outputs.argmax(1).numpy()
        mse = float(loss_fn("mse", outputs, torch.from_numpy(encoded.labels[found])))
    report = classification_report(encoded.labels[index], predictions, classes)
    report["mse"] = mse
    return report


@torch.no_grad()
def float_classes(model: MLP, codes: np.ndarray) -> np.ndarray:
    """The float network's class per code vector (argmax; the first of equal scores)."""
    return model(torch.from_numpy(codes)).argmax(1).numpy()


def load_model(out: Path, recipe) -> tuple[MLP, dict]:
    """The trained network, its file checked; `STAGES.require(out, recipe, "train")` has checked
    that it fits the recipe."""
    return checkpoint.load_trained_mlp(out / "train" / "model.pt")


def encoded_split(recipe, out: Path, classes: list[str], split: str) -> Encoded:
    """One split (train, val or test) of the recipe's dataset, pre-processed; what is left out is printed."""
    found = image_folder.scan(dataset_root(recipe, out), classes)
    _print_ignored(found)
    index = image_folder.split_indices(found.labels, recipe.data.split, recipe.seed)[split]
    return encode([found.paths[i] for i in index], [found.labels[i] for i in index], recipe)


def encoded_folder(recipe, folder: Path, classes: list[str]) -> Encoded:
    """Every image of an image folder (one sub-folder per class), pre-processed; what is left out is printed."""
    found = image_folder.scan(Path(folder), classes)
    _print_ignored(found)
    return encode(found.paths, found.labels, recipe)


def _print_ignored(found: image_folder.ImageFolder) -> None:
    for line in found.ignored:
        say(f"skipped {line}")


def _evaluation_set(recipe, out: Path, classes: list[str], data_dir: Path | None):
    """The test split of the dataset, or every image of `data_dir`: (encoded, folder suffix, what)."""
    if data_dir is not None:
        return encoded_folder(recipe, data_dir, classes), provenance.data_suffix(data_dir), str(data_dir)
    return encoded_split(recipe, out, classes, "test"), "", "test split"


def _preprocessing(encoded) -> dict:
    """Scored images (misses count as errors) and skipped ones (unreadable: reported, not scored)."""
    return {"images": int(encoded.readable.sum()), "misses": len(encoded.misses),
            "skipped_unreadable": len(encoded.unreadable), "missed": encoded.misses[:50],
            "skipped": encoded.unreadable[:50]}


def _require_images(encoded, what: str) -> None:
    require_measured(int(encoded.readable.sum()), f"{what}: no image could be read"
                     + (f" ({len(encoded.unreadable)} unreadable, skipped)" if encoded.unreadable else ""))


def _skipped(encoded) -> str:
    return f", {len(encoded.unreadable)} unreadable skipped" if encoded.unreadable else ""


def evaluate(recipe, out: Path, data_dir: Path | None = None) -> str:
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe, data_dir), "train")
    model, saved = load_model(out, recipe)
    classes = saved["classes"]
    encoded, suffix, what = _evaluation_set(recipe, out, classes, data_dir)
    _require_images(encoded, what)
    folder = out / f"eval{suffix}"
    report = _report(model, encoded, np.arange(len(encoded.paths)), recipe, classes)
    report.update({"data": what, "preprocessing": _preprocessing(encoded)})
    plots.confusion_matrix(report["confusion"], classes, f"{what}: accuracy {report['accuracy']:.3f}",
                           folder / "confusion.png")
    STAGES.record(folder, "eval", recipe, report, inputs)
    return (f"eval: {what} accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']}, "
            f"{report['misses']} misses{_skipped(encoded)}), MSE "
            f"{'n/a' if report['mse'] is None else format(report['mse'], '.4f')} -> {folder}")


class Deployment:
    """The chain-code MLP's adapter to the deployment stages (`pipelines/deployment.py`)."""

    stages = STAGES

    def model_stage(self, recipe) -> str:
        return "train"

    def quantize(self, recipe, out: Path) -> deployment.Quantized:
        """Dynamic fixed point of the trained MLP into the core's integer graph (calibrated on train)."""
        model, saved = load_model(out, recipe)
        encoded = encoded_split(recipe, out, saved["classes"], "train")
        codes = encoded.codes[encoded.found]
        if not len(codes):
            raise UserError(f"{dataset_root(recipe, out)}: no training image gives codes to calibrate on")
        graph = mlp_core.build_graph(model, codes, recipe.hardware, recipe.quantize, saved["classes"])
        deployed = engine.run(graph, {"codes": codes})
        floating = float_classes(model, codes)
        agreement = float((deployed.words("class") == floating).mean())
        cycles = graph.meta["cycles"]
        metrics = {
            "formats": {name: str(t.format) for name, t in graph.tensors.items()}
                       | {name: str(p.format) for name, p in graph.params.items()},
            "cycles": cycles, "latency_us": cycles["total"] / recipe.hardware.clock_mhz,
            "calibration": {"samples": int(len(codes)), "agreement_with_float": agreement,
                            "saturated": deployed.saturated},
        }
        f = metrics["formats"]
        line = (f"ROM1 {f['rom1']}, ROM2 {f['rom2']}, ROM3 address {f['address']} -> {f['h']}; "
                f"{cycles['total']} cycles ({metrics['latency_us']:.2f} us at {recipe.hardware.clock_mhz:g} MHz); "
                f"train-split agreement with float {agreement:.4f}")
        return deployment.Quantized(graph, metrics, line)

    def qat_task(self, recipe, out: Path, graph: IntegerGraph):
        """Cross-entropy on the output accumulators' real values (the ROM sigmoid looked up forward,
        its slope between neighbouring words back); scored by deployed accuracy on val, then by
        the deployed words' cross-entropy there (the tie-break where accuracy is already 1)."""
        classes = graph.meta["classes"]
        splits = {}
        for name in ("train", "val", "test"):
            encoded = encoded_split(recipe, out, classes, name)
            splits[name] = (encoded.codes[encoded.found], torch.from_numpy(encoded.labels[encoded.found]),
                            int(encoded.readable.sum()))
        for name, (codes, _, _) in splits.items():
            if name != "test" and not len(codes):
                raise UserError(f"{dataset_root(recipe, out)}: no {name} image gives a code vector, and qat needs "
                                f"{'training samples to fine-tune on' if name == 'train' else 'val samples to choose its epoch by'}")
        step = graph.tensors["acc2"].format.step
        codes, labels, _ = splits["train"]

        def loss(words, targets):
            return torch.nn.functional.cross_entropy(words["acc2"] * step, targets)

        def accuracy(tuned, split):     # as verify counts it: an image without a code vector is a miss
            x, y, scored = splits[split]
            return float((engine.run(tuned, {"codes": x}).words("class") == y.numpy()).sum() / max(scored, 1))

        def score(tuned):
            x, y, _ = splits["val"]
            logits = torch.from_numpy(engine.run(tuned, {"codes": x}, keep=["acc2"]).words("acc2") * step)
            return accuracy(tuned, "val"), -float(torch.nn.functional.cross_entropy(logits, y))

        return QatTask(count=len(codes), batch=lambda indices, epoch: ({"codes": codes[indices]}, labels[indices]),
                       until=frozenset({"acc2"}), loss=loss, score=score, figure="accuracy",
                       test=lambda tuned: accuracy(tuned, "test"), test_inputs=lambda: [{"codes": splits["test"][0]}])

    def export(self, recipe, out: Path, graph: IntegerGraph, folder: Path) -> deployment.Exported:
        """ROM images, headers, the float ONNX model, test vectors and the Verilog core."""
        model, saved = load_model(out, recipe)
        onnx_mlp.export_mlp(model, folder / "mlp.onnx")
        extra = {"mlp.onnx": "the float network as ONNX (input codes, output class scores)"}
        coverage = None
        if recipe.export.test_vectors or recipe.export.coverage_vectors:
            encoded, _, _ = _evaluation_set(recipe, out, saved["classes"], None)
            samples = encoded.codes[encoded.found][:recipe.export.test_vectors]
            # Test-split samples first, then vectors that make each usual hardware mistake visible.
            codes, coverage = coverage_vectors.choose(graph, samples, recipe.seed, recipe.export.coverage_vectors)
            expected = engine.run(graph, {"codes": codes}).words("class")
            extra |= test_vectors.write(folder, codes, expected, graph.tensors["class"].format.bits)
        if recipe.export.rtl:
            extra |= verilog_core.write(graph, folder, recipe.name, recipe.export.layout)  # <name>_core.v, _tb.v
        manifest = hardware_files.write(graph, folder, f"{recipe.name}_core", recipe.export.layout,
                                        recipe.export.formats, recipe.to_dict(), extra)
        metrics = {"layout": recipe.export.layout,
                   "roms": {name: {k: rom[k] for k in ("depth", "width", "format", "layout")}
                            for name, rom in manifest["roms"].items()},
                   "coverage": coverage}
        line = f"{recipe.export.layout} layout"
        if coverage:
            line += (f"; {coverage['vectors']} test vectors ({coverage['samples']} test-split), "
                     f"{sum(isinstance(v, int) for v in coverage['mutants'].values())} of "
                     f"{len(coverage['mutants']) - sum(isinstance(v, str) for v in coverage['mutants'].values())} "
                     f"hardware mistakes caught, {coverage['exact_ties']} exact ties")
        return deployment.Exported(manifest, metrics, line)

    def read_export(self, recipe, folder: Path) -> IntegerGraph:
        rtl = recipe.verify.source == "rtl"
        if rtl and not rtl_simulation.available():
            raise UserError(rtl_simulation.MISSING)
        return hardware_files.read(folder, "mem" if rtl else recipe.verify.source)

    def score(self, recipe, out: Path, graph: IntegerGraph, folder_of, data_dir: Path | None) -> deployment.Scored:
        """The exported graph's classes (or the simulated Verilog core's) beside the float network's."""
        model, saved = load_model(out, recipe)
        classes = graph.meta["classes"]
        encoded, suffix, what = _evaluation_set(recipe, out, classes, data_dir)
        _require_images(encoded, what)
        scored = encoded.readable
        found = encoded.found
        deployed = np.full(len(encoded.paths), MISS, np.int64)
        floating = np.full(len(encoded.paths), MISS, np.int64)
        simulated, saturated = None, {}
        if found.any():                 # else every image is a miss: nothing to run
            run_ = engine.run(graph, {"codes": encoded.codes[found]})
            deployed[found], saturated = run_.words("class"), run_.saturated
            simulated = (_simulate_rtl(graph, out / "export", encoded.codes[found], deployed[found])
                         if recipe.verify.source == "rtl" else None)
            if simulated:
                deployed[found] = simulated.answers
            floating[found] = float_classes(model, encoded.codes[found])
        deployed_report = classification_report(encoded.labels[scored], deployed[scored], classes)
        float_report = classification_report(encoded.labels[scored], floating[scored], classes)
        agreement = float((deployed[found] == floating[found]).mean()) if found.any() else 0.0
        report = {
            "data": what, "source": recipe.verify.source,
            "float_accuracy": float_report["accuracy"], "deployed_accuracy": deployed_report["accuracy"],
            "difference": deployed_report["accuracy"] - float_report["accuracy"], "agreement": agreement,
            "per_class": deployed_report["per_class"], "confusion": deployed_report["confusion"],
            "float_per_class": float_report["per_class"], "classes": classes,
            "saturated": saturated, "count": deployed_report["count"], "preprocessing": _preprocessing(encoded),
        }
        failure = None
        if simulated:
            report["rtl"] = {"samples": int(found.sum()), "mismatches_with_engine": simulated.mismatches,
                             "cycles": simulated.cycles, "cycles_promised": graph.meta["cycles"]["total"]}
            if simulated.mismatches or simulated.cycles != graph.meta["cycles"]["total"]:
                failure = (f"the Verilog core answered {simulated.mismatches} samples unlike the engine, in "
                           f"{simulated.cycles} clocks (promised {graph.meta['cycles']['total']})")
        plots.confusion_matrix(report["confusion"], classes, f"deployed, {what}: accuracy "
                               f"{report['deployed_accuracy']:.3f}", folder_of(suffix) / "confusion.png")
        figure = deployment.Gate("deployed accuracy", report["deployed_accuracy"], report["float_accuracy"],
                                 recipe.gate.min_deployed_accuracy, "gate.min_deployed_accuracy", recipe.gate.max_drop)
        line = (f"{what} deployed accuracy {report['deployed_accuracy']:.4f} (float "
                f"{report['float_accuracy']:.4f}, difference {report['difference']:+.4f}), agreement "
                f"{agreement:.4f}, {sum(saturated.values())} saturations{_skipped(encoded)}, "
                + (f"simulated in Icarus Verilog in {simulated.seconds:.1f} s ({simulated.mismatches} mismatches "
                   f"with the engine, {simulated.cycles} clocks per sample)" if simulated
                   else f"read from {recipe.verify.source}"))
        return deployment.Scored(report, suffix, figure, failure, line)


def _simulate_rtl(graph: IntegerGraph, export_folder: Path, codes: np.ndarray, expected: np.ndarray):
    """The exported Verilog core in Icarus Verilog on these codes, checked against the engine's classes."""
    if not len(codes):
        raise UserError("verify.source: rtl: no image gave a code vector, so there is nothing to simulate")
    hardware_files.check_unchanged(export_folder, (".v",))     # simulate only what export wrote
    with tempfile.TemporaryDirectory(prefix="toolchain-rtl-") as work:
        work = Path(work)
        test_vectors.write(work, codes, expected, graph.tensors["class"].format.bits)
        return rtl_simulation.simulate(export_folder, work / "vectors_in.mem", work / "vectors_out.mem", len(codes),
                                       work / "sim")


DEPLOYMENT = Deployment()
COMMANDS = family_commands.commands({"data": data, "train": train, "eval": evaluate,
                                     **deployment.commands(DEPLOYMENT)})
