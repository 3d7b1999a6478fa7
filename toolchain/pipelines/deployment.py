"""quantize, qat, export and verify: the deployment stages, written once for every network family.

    quantize  the trained model (the pruned one where the recipe prunes) in dynamic fixed
              point: the integer graph, calibrated on training data        -> <out>/quantize/
    qat       that graph's weights and biases fine-tuned in its own arithmetic
              (`train/qat.py`), where the recipe asks (qat.epochs)          -> <out>/qat/
    export    the graph (qat's where the recipe fine-tunes, else quantize's) as the files
              the hardware loads (memory images, headers, the manifest, test
              vectors)                                                      -> <out>/export/
    verify    the graph rebuilt from those files alone, run bit-true beside the float
              model on the test split or --data DIR; then the gate        -> <out>/verify[-DIR]/

A family (a pipeline module) plugs in a `Family` adapter: how its model becomes a graph,
which files it writes beside the hardware files, how a run of the graph is scored, and
(for a family with trained weights) what one fine-tuning batch is and its loss.
What is the same for every family is here once: the provenance checks and records, the
staged export folder (nothing half-written), the manifest and reading the files back, and
the gate, which compares the delivered figure (accuracy, mAP@0.5, ...) with the float
model's and exits 1 when it falls.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple, Protocol

from toolchain import artifacts, gate, plots, provenance
from toolchain.errors import RunFailure, UserError
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.messages import say
from toolchain.train import checkpoint, qat as qat_loop


class Quantized(NamedTuple):
    graph: IntegerGraph
    metrics: dict
    line: str                   # what the CLI prints after "quantize: "
    files: dict = {}            # file name -> writer(path): what the family writes beside the graph


class Exported(NamedTuple):
    manifest: dict
    metrics: dict               # besides the file list
    line: str                   # what the CLI prints after "export: N files"


class Gate(NamedTuple):
    """The delivered figure, its float reference and the recipe's limits on them."""
    name: str                   # "deployed accuracy", "deployed mAP@0.5"
    value: float
    reference: float
    minimum: float
    minimum_key: str            # the recipe key of `minimum`, named in the failure
    max_drop: float
    max_drop_key: str = "gate.max_drop"


class Scored(NamedTuple):
    report: dict                # metrics.json of verify (the gate's result is added here)
    suffix: str                 # "" for the test split, provenance.data_suffix(DIR) for --data DIR
    gate: Gate
    failure: str | None         # a family's own reason to fail beyond the figure (an RTL mismatch)
    line: str                   # what the CLI prints after "verify: "


class Family(Protocol):
    stages: provenance.Stages   # the family's stage table (keys and earlier stages)

    def model_stage(self, recipe) -> str:
        """The stage whose model is deployed: train, or prune where the recipe prunes."""

    def quantize(self, recipe, out: Path) -> Quantized:
        """The model as an integer graph, calibrated (and the `Quantized.files` beside it, named in
        the adapter's `quantize_files` where it has any: checked replaceable before the stage
        starts, and those an earlier run left and this one did not write removed)."""

    def qat_task(self, recipe, out: Path, graph: IntegerGraph):
        """What fine-tuning `graph` trains on and is scored by (a `train.qat.QatTask`); only the
        families with a `qat:` recipe section have it."""

    def export(self, recipe, out: Path, graph: IntegerGraph, folder: Path) -> Exported:
        """Write every export file into `folder` (a staging folder) and return the manifest."""

    def read_export(self, recipe, folder: Path) -> IntegerGraph:
        """The graph rebuilt from the export files alone (the recipe's verify.source)."""

    def score(self, recipe, out: Path, graph: IntegerGraph, folder_of, data_dir: Path | None) -> Scored:
        """Run the graph bit-true and the float model on the evaluation images; plots go into
        `folder_of(suffix)`."""


def _required(family: Family, recipe, out: Path, *stages: str, data_dir: Path | None = None) -> dict:
    return family.stages.require(out, recipe, *provenance.data_stages(recipe, data_dir), family.model_stage(recipe),
                                 *stages)


def quantize(family: Family, recipe, out: Path) -> str:
    folder = out / "quantize"
    inputs = _required(family, recipe, out)
    family.stages.writable(folder, "graph.json", "graph.npz", *getattr(family, "quantize_files", ()))
    result = family.quantize(recipe, out)
    result.graph.save(folder)
    for name, write in result.files.items():
        write(folder / name)
    for name in set(getattr(family, "quantize_files", ())) - set(result.files):
        if (folder / name).is_file() and artifacts.owned(folder / name):
            (folder / name).unlink()         # an earlier run's, which would describe another graph
    family.stages.record(folder, "quantize", recipe, result.metrics, inputs, ("graph.json", "graph.npz"))
    return f"quantize: {result.line} -> {folder}"


def fine_tunes(recipe) -> bool:
    """Whether the recipe fine-tunes the quantized graph (then export writes qat's)."""
    return bool(getattr(recipe, "qat", None) and recipe.qat.epochs)


def qat(family: Family, recipe, out: Path) -> str:
    if not fine_tunes(recipe):
        raise UserError(f"{recipe.name}: qat.epochs is 0, so there is nothing to fine-tune; set qat.epochs "
                        f"(for example qat.epochs=5)")
    folder = out / "qat"
    inputs = _required(family, recipe, out, "quantize")
    family.stages.writable(folder, "graph.json", "graph.npz", "curves.png")
    graph = IntegerGraph.load(out / "quantize")
    task = family.qat_task(recipe, out, graph)
    q = recipe.qat
    settings = qat_loop.QatSettings(q.epochs, q.lr, q.batch_size, q.checkpoint_every)
    result = qat_loop.fine_tune(graph, task, settings, recipe.seed, folder / "last.pt",
                                qat_digest(recipe, inputs["quantize"]))
    exact = qat_loop.check_exact(result.graph, task)
    figures = {"quantize": task.test(graph), "qat": task.test(result.graph)}
    result.graph.save(folder)
    plots.qat_curves(result.history, result.best_epoch, task.figure, folder / "curves.png")
    metrics = {"figure": task.figure, "val": {"quantize": result.history["val"][0],
                                              "qat": result.history["val"][result.best_epoch]},
               "test": figures, "best_epoch": result.best_epoch, "epochs": q.epochs,
               "resumed_from": result.resumed_from, "seconds": round(result.seconds, 2),
               "formats_changed": _formats_changed(graph, result.graph), "words_equal_to_training_forward": exact,
               "history": result.history}
    family.stages.record(folder, "qat", recipe, metrics, inputs, ("graph.json", "graph.npz"))
    kept = (f"epoch {result.best_epoch} of {q.epochs}" if result.best_epoch
            else f"quantize's graph (no epoch of {q.epochs} scored better on validation)")
    resumed = f", resumed at epoch {result.resumed_from}" if result.resumed_from else ""
    changed = metrics["formats_changed"]
    formats = f"formats of {', '.join(changed)} changed" if changed else "formats unchanged"
    return (f"qat: test {task.figure} {figures['quantize']:.4f} -> {figures['qat']:.4f}, validation "
            f"{metrics['val']['quantize']:.4f} -> {metrics['val']['qat']:.4f}; kept {kept}{resumed}; {formats}; "
            f"{exact['samples']} test samples' words equal to the training forward pass -> {folder}")


def qat_digest(recipe, quantized: str) -> str:
    """What decides a qat run, so that a checkpoint of other settings is not resumed: the graph
    (`quantized`, quantize's fingerprint, whose record holds the keys it was made from), the seed
    and the qat keys but checkpoint_every."""
    return checkpoint.digest(recipe.seed, {k: v for k, v in recipe.qat.to_dict().items() if k != "checkpoint_every"},
                             quantized)


def _formats_changed(before: IntegerGraph, after: IntegerGraph) -> list[str]:
    """The tensors and params whose format fine-tuning changed: none, since it never re-fits one."""
    return sorted(name for group in ("tensors", "params") for name, item in getattr(before, group).items()
                  if str(getattr(after, group)[name].format) != str(item.format))


def deployed_stage(recipe) -> str:
    """The stage whose graph export writes."""
    return "qat" if fine_tunes(recipe) else "quantize"


def export(family: Family, recipe, out: Path) -> str:
    stage = deployed_stage(recipe)
    inputs = _required(family, recipe, out, *dict.fromkeys(("quantize", stage)))
    graph = IntegerGraph.load(out / stage)
    folder = out / "export"
    with artifacts.staged_folder(folder) as tmp:
        result = family.export(recipe, out, graph, tmp)
    metrics = {"files": result.manifest["files"], **result.metrics}
    family.stages.record(folder, "export", recipe, metrics, inputs, ("manifest.json",))
    return f"export: {len(result.manifest['files'])} files, {result.line} -> {folder}"


def verify(family: Family, recipe, out: Path, data_dir: Path | None = None) -> str:
    inputs = _required(family, recipe, out, "export", data_dir=data_dir)
    graph = family.read_export(recipe, out / "export")
    scored = family.score(recipe, out, graph, lambda suffix: out / f"verify{suffix}", data_dir)
    g = scored.gate
    failure = gate.check_metric(g.name, g.value, "float", g.reference, g.minimum, g.minimum_key, g.max_drop,
                                g.max_drop_key)
    failure = scored.failure or failure
    report = scored.report
    report["gate"] = {"passed": failure is None, "reason": failure, **recipe.gate.to_dict()}
    folder = out / f"verify{scored.suffix}"
    family.stages.record(folder, "verify", recipe, report, inputs)
    line = f"verify: {scored.line} -> {folder}"
    if failure:
        say(line)
        raise RunFailure(f"gate: {failure}")
    return line + "; gate passed"


def commands(family: Family) -> dict:
    """The CLI commands of a family, bound to its adapter: quantize, qat where it has a qat task,
    export and verify."""
    found = {"quantize": functools.partial(quantize, family)}
    if hasattr(family, "qat_task"):
        found["qat"] = functools.partial(qat, family)
    return found | {"export": functools.partial(export, family), "verify": functools.partial(verify, family)}
