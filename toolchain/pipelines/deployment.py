"""quantize, export and verify: the deployment stages, written once for every network family.

    quantize  the trained model (the pruned one where the recipe prunes) in dynamic fixed
              point: the integer graph, calibrated on training data        -> <out>/quantize/
    export    the graph as the files the hardware loads (memory images, headers, the
              manifest, test vectors)                                      -> <out>/export/
    verify    the graph rebuilt from those files alone, run bit-true beside the float
              model on the test split or --data DIR; then the gate        -> <out>/verify[-DIR]/

A family (a pipeline module) plugs in a `Family` adapter: how its model becomes a graph,
which files it writes beside the hardware files, and how a run of the graph is scored.
What is the same for every family is here once: the provenance checks and records, the
staged export folder (nothing half-written), the manifest and reading the files back, and
the gate, which compares the delivered figure (accuracy, mAP@0.5, ...) with the float
model's and exits 1 when it falls.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple, Protocol

from toolchain import artifacts, gate, provenance
from toolchain.errors import RunFailure
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.messages import say


class Quantized(NamedTuple):
    graph: IntegerGraph
    metrics: dict
    line: str                   # what the CLI prints after "quantize: "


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
        """The model as an integer graph, calibrated."""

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
    result = family.quantize(recipe, out)
    result.graph.save(folder)
    family.stages.record(folder, "quantize", recipe, result.metrics, inputs, ("graph.json", "graph.npz"))
    return f"quantize: {result.line} -> {folder}"


def export(family: Family, recipe, out: Path) -> str:
    inputs = _required(family, recipe, out, "quantize")
    graph = IntegerGraph.load(out / "quantize")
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
    """The three CLI commands of a family, bound to its adapter."""
    return {"quantize": functools.partial(quantize, family), "export": functools.partial(export, family),
            "verify": functools.partial(verify, family)}
