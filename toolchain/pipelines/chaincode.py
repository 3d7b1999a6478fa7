"""The chain-code MLP pipeline of seed 000, one function per CLI command.

    data   render the wooden-piece scenes (or check the user's folder)  -> <out>/data/
    train  pre-process, split 60/20/20, back-propagation, early stopping -> <out>/train/
    eval   the trained network on the test split or on --data DIR        -> <out>/eval[-DIR]/
    run    data + train + eval

Each stage writes its resolved recipe and metrics.json into its folder and returns the
one line the CLI prints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from toolchain import artifacts, plots
from toolchain.data import image_folder, wooden_pieces
from toolchain.errors import UserError
from toolchain.features.shape_encoder import encode_file
from toolchain.metrics.classification import MISS, classification_report
from toolchain.models.mlp import MLP, build
from toolchain.parallel import ordered_map
from toolchain.pipelines.chaincode_schema import SCHEMA
from toolchain.train import checkpoint
from toolchain.train.classifier import fit, loss_fn

__all__ = ["SCHEMA", "COMMANDS"]


def dataset_root(recipe, out: Path) -> Path:
    return Path(recipe.data.path) if recipe.data.path else out / "data" / "images"


def data(recipe, out: Path) -> str:
    folder = out / "data"
    if recipe.data.path:
        found = image_folder.scan(Path(recipe.data.path), recipe.data.classes)
        images = ordered_map(image_folder.image_problem, found.paths, recipe.workers, "check images")
        unreadable = [problem for problem in images if problem]
        metrics = {"source": str(found.root), "images": len(found.paths) - len(unreadable),
                   "per_class": _count(found.labels, recipe.data.classes), "unreadable": len(unreadable),
                   "problems": unreadable + found.ignored}
        for line in unreadable + found.ignored:
            print(f"skipped {line}")
    else:
        scenes = recipe.data.scenes
        card = wooden_pieces.write_dataset(folder / "images", recipe.data.classes, scenes.per_class, recipe.seed,
                                           scenes.width, scenes.height, scenes.target, scenes.distractors,
                                           scenes.style, recipe.workers)
        metrics = {"source": str(folder / "images"), "images": card["images_per_class"] * len(card["classes"]),
                   "per_class": {c: scenes.per_class for c in recipe.data.classes}, "unreadable": 0, "card": card}
    artifacts.record_stage(folder, recipe, metrics)
    return (f"data: {metrics['images']} images in {len(recipe.data.classes)} classes at {metrics['source']}"
            + (f" ({metrics['unreadable']} unreadable, skipped)" if metrics["unreadable"] else ""))


def _count(labels, classes) -> dict:
    counts = np.bincount(np.asarray(labels, int), minlength=len(classes))
    return {name: int(counts[i]) for i, name in enumerate(classes)}


class Encoded:
    """A dataset run through the pre-processing: codes per image, or why there are none."""

    def __init__(self, paths, labels, results):
        self.paths, self.labels = list(paths), np.asarray(labels, np.int64)
        self.codes = np.zeros((len(self.paths), 0), np.int64)
        self.found = np.array([r[0] is not None for r in results], bool)
        self.misses = [f"{p}: {r[1]}" for p, r in zip(self.paths, results) if r[0] is None and not r[2]]
        self.unreadable = [r[1] for r in results if r[2]]
        if self.found.any():
            width = len(next(r[0] for r in results if r[0] is not None))
            self.codes = np.zeros((len(self.paths), width), np.int64)
            self.codes[self.found] = np.stack([r[0] for r in results if r[0] is not None])


def encode(paths, labels, recipe) -> Encoded:
    settings = recipe.features.to_dict()
    results = ordered_map(encode_file, [(p, settings) for p in paths], recipe.workers, "pre-process")
    encoded = Encoded(paths, labels, results)
    for problem in encoded.unreadable:
        print(f"skipped {problem}")
    return encoded


def train(recipe, out: Path) -> str:
    folder = out / "train"
    found = image_folder.scan(dataset_root(recipe, out), recipe.data.classes)
    encoded = encode(found.paths, found.labels, recipe)
    split = image_folder.split_indices(found.labels, recipe.data.split, recipe.seed)
    tensors = {}
    for name, index in split.items():
        usable = index[encoded.found[index]]
        tensors[name] = (torch.from_numpy(encoded.codes[usable]), torch.from_numpy(encoded.labels[usable]))
    if len(tensors["train"][0]) == 0:
        raise UserError(f"{found.root}: no training image has an object of the target colour "
                        f"(check features.colour against the images)")

    arch = {"kind": "mlp", "inputs": recipe.features.parts, "hidden": recipe.model.hidden,
            "outputs": len(recipe.data.classes), "levels": recipe.features.levels,
            "activation": recipe.model.activation}
    torch.manual_seed(recipe.seed)
    model = build(arch, recipe.model.init, recipe.seed)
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
        "epochs": result.epochs_run, "best_epoch": result.best_epoch, "resumed_from": result.resumed_from,
        "preprocessing": {"images": len(found.paths), "misses": len(encoded.misses), "unreadable": len(encoded.unreadable)},
        "history": result.history,
    })
    plots.training_curves(result.history, result.best_epoch, recipe.train.loss, folder / "curves.png")
    plots.confusion_matrix(report["confusion"], recipe.data.classes,
                           f"test split: accuracy {report['accuracy']:.3f}", folder / "confusion.png")
    artifacts.record_stage(folder, recipe, report)
    resumed = f", resumed at epoch {result.resumed_from}" if result.resumed_from else ""
    return (f"train: test accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']}), "
            f"MSE {report['mse']:.4f}, best epoch {result.best_epoch} of {result.epochs_run}{resumed} -> {folder}")


def _training_inputs(recipe) -> dict:
    """What decides the trained weights (not the device or the worker count)."""
    values = recipe.to_dict()
    return {k: values[k] for k in ("seed", "data", "features", "model", "train")}


@torch.no_grad()
def _report(model: MLP, encoded: Encoded, index: np.ndarray, recipe, classes=None) -> dict:
    classes = classes or list(recipe.data.classes)
    found = index[encoded.found[index]]
    predictions = np.full(len(index), MISS, np.int64)
    mse = float("nan")
    if len(found):
        outputs = model(torch.from_numpy(encoded.codes[found]))
        predictions[encoded.found[index]] = outputs.argmax(1).numpy()
        mse = float(loss_fn("mse", outputs, torch.from_numpy(encoded.labels[found])))
    report = classification_report(encoded.labels[index], predictions, classes)
    report["mse"] = mse
    return report


def load_model(out: Path, recipe) -> tuple[MLP, dict]:
    saved = checkpoint.load(out / "train" / "model.pt")
    model = MLP.from_arch(saved["arch"])
    model.load_state_dict(saved["model"])
    model.eval()
    trained = saved["features"]
    changed = [k for k in ("parts", "levels", "encoding") if trained[k] != recipe.features[k]]
    if changed:
        raise UserError(f"{out / 'train' / 'model.pt'}: trained with features "
                        + ", ".join(f"{k}={trained[k]}" for k in changed)
                        + "; the recipe now says " + ", ".join(f"{k}={recipe.features[k]}" for k in changed))
    return model, saved


def evaluate(recipe, out: Path, data_dir: Path | None = None) -> str:
    model, saved = load_model(out, recipe)
    classes = saved["classes"]
    if data_dir is not None:
        found = image_folder.scan(Path(data_dir), classes)
        index = np.arange(len(found.paths))
        folder = out / f"eval-{Path(data_dir).resolve().name}"
        what = str(data_dir)
    else:
        found = image_folder.scan(dataset_root(recipe, out), classes)
        index = image_folder.split_indices(found.labels, recipe.data.split, recipe.seed)["test"]
        folder, what = out / "eval", "test split"
    for line in found.ignored:
        print(f"skipped {line}")
    encoded = encode([found.paths[i] for i in index], [found.labels[i] for i in index], recipe)
    report = _report(model, encoded, np.arange(len(index)), recipe, classes)
    report.update({"data": what, "preprocessing": {"images": len(index), "misses": len(encoded.misses),
                                                    "unreadable": len(encoded.unreadable)},
                   "missed": encoded.misses[:50]})
    plots.confusion_matrix(report["confusion"], classes, f"{what}: accuracy {report['accuracy']:.3f}",
                           folder / "confusion.png")
    artifacts.record_stage(folder, recipe, report)
    return (f"eval: {what} accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']}, "
            f"{report['misses']} misses), MSE {report['mse']:.4f} -> {folder}")


def run(recipe, out: Path) -> str:
    if not recipe.data.path:
        print(data(recipe, out))
    print(train(recipe, out))
    return evaluate(recipe, out)


COMMANDS = {"data": data, "train": train, "eval": evaluate, "run": run}
