"""The integer graph: the single description of a quantized network.

The quantize stage writes it, the exporter turns its parameters into ROM images, and the
bit-true engine runs it; `verify` rebuilds the same graph from the exported files. It is a
list of ops in execution order over named tensors, every tensor and every parameter with
its own `Fixed` format (word length, exponent, rounding, overflow). What each op computes,
exactly, is stated in its own module of `fixedpoint/ops/` (one per kind, found by name in
`ops.REGISTRY`):

    offset, dense, requantize, lut, argmax, argmin       the MLP core's vectors
    conv2d, leaky, maxpool, upsample, concat, conv_pool  the CNN's (C, H, W) feature maps
    interval_votes, interval_distance                    the threshold classifier's features

`check` verifies what holds for every op (tensors exist, are written before they are read,
parameters are present and their words in range), then asks the op's own spec for its
attributes, the output tensor's shape and the format rules.

On disk: `graph.json` (tensors, ops, parameter formats, where it came from) beside
`graph.npz` (the parameter words).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolchain import artifacts
from toolchain.errors import UserError
from toolchain.fixedpoint.format import Fixed

VERSION = 1


@dataclass
class Tensor:
    format: Fixed
    shape: tuple            # per sample, without the batch axis


@dataclass
class Param:
    format: Fixed
    words: np.ndarray       # int64


@dataclass
class Op:
    name: str
    kind: str
    inputs: list[str]
    output: str
    params: dict[str, str] = field(default_factory=dict)   # role (weight, bias, table) -> parameter name
    attrs: dict = field(default_factory=dict)


@dataclass
class IntegerGraph:
    inputs: list[str]
    outputs: list[str]
    tensors: dict[str, Tensor]
    params: dict[str, Param]
    ops: list[Op]
    meta: dict = field(default_factory=dict)

    def param(self, op: Op, role: str) -> Param:
        return self.params[op.params[role]]

    # -- disk form ---------------------------------------------------------------------
    def describe(self) -> dict:
        """Everything but the parameter words, as JSON-ready data."""
        return {
            "version": VERSION,
            "inputs": self.inputs,
            "outputs": self.outputs,
            "tensors": {name: {"format": str(t.format), "shape": list(t.shape)} for name, t in self.tensors.items()},
            "params": {name: {"format": str(p.format), "shape": list(p.words.shape)} for name, p in self.params.items()},
            "ops": [{"name": op.name, "op": op.kind, "inputs": op.inputs, "output": op.output,
                     "params": op.params, "attrs": op.attrs} for op in self.ops],
            "meta": self.meta,
        }

    def save(self, folder: Path) -> None:
        folder = Path(folder)
        artifacts.write_json(folder / "graph.json", self.describe())
        artifacts.write_with(folder / "graph.npz",
                             lambda tmp: np.savez(tmp, **{name: p.words for name, p in self.params.items()}))

    @classmethod
    def from_description(cls, data: dict, words: dict[str, np.ndarray], source: str) -> "IntegerGraph":
        """Rebuild a graph from `describe()` output and parameter words; check it hangs together."""
        try:
            if data.get("version") != VERSION:
                raise ValueError(f"graph version {data.get('version')!r}, this toolchain reads {VERSION}")
            tensors = {n: Tensor(Fixed.parse(t["format"]), tuple(t["shape"])) for n, t in data["tensors"].items()}
            params = {}
            for name, p in data["params"].items():
                if name not in words:
                    raise ValueError(f"parameter {name} has no words")
                array = np.asarray(words[name])
                if array.dtype.kind not in "iub":
                    raise ValueError(f"parameter {name} holds {array.dtype} words, not integers")
                array = array.astype(np.int64)
                if list(array.shape) != list(p["shape"]):
                    raise ValueError(f"parameter {name} has shape {list(array.shape)}, expected {p['shape']}")
                params[name] = Param(Fixed.parse(p["format"]), array)
            ops = [Op(o["name"], o["op"], list(o["inputs"]), o["output"], dict(o.get("params", {})),
                      dict(o.get("attrs", {}))) for o in data["ops"]]
            graph = cls(list(data["inputs"]), list(data["outputs"]), tensors, params, ops, dict(data.get("meta", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{source}: not a valid integer graph: {exc}") from None
        problem = graph.check()
        if problem:
            raise UserError(f"{source}: not a valid integer graph: {problem}")
        return graph

    @classmethod
    def load(cls, folder: Path) -> "IntegerGraph":
        folder = Path(folder)
        data = artifacts.read_json(folder / "graph.json")
        words = artifacts.read_arrays(folder / "graph.npz")
        for name, array in words.items():
            if array.dtype.kind not in "iub":
                raise UserError(f"{folder / 'graph.npz'}: parameter {name} holds {array.dtype} words, not integers")
        return cls.from_description(data, words, str(folder / "graph.json"))

    def check(self) -> str | None:
        """The first inconsistency (unknown op, missing tensor, word out of range; the op's own:
        bad attributes, an output shape its inputs do not give, a format rule broken), or None."""
        from toolchain.fixedpoint.ops import REGISTRY     # the ops import torch, the graph does not
        known = set(self.inputs)
        for name in self.inputs:
            if name not in self.tensors:
                return f"input {name} has no tensor entry"
        for op in self.ops:
            if op.kind not in REGISTRY:
                return f"op {op.name}: unknown op {op.kind!r}"
            for name in op.inputs:
                if name not in known:
                    return f"op {op.name} reads {name} before anything writes it"
            if op.output not in self.tensors:
                return f"op {op.name} writes {op.output}, which has no tensor entry"
            for role, pname in op.params.items():
                if pname not in self.params:
                    return f"op {op.name}: parameter {pname} ({role}) is missing"
            problem = REGISTRY[op.kind].check(self, op)
            if problem:
                return problem
            known.add(op.output)
        for name, p in self.params.items():
            if p.words.size and (p.words.min() < p.format.min_int or p.words.max() > p.format.max_int):
                return f"parameter {name} holds words outside {p.format}"
        missing = [name for name in self.outputs if name not in known]
        return f"outputs {missing} are never written" if missing else None

