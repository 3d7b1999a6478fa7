"""The float MLP as ONNX, for tools that run or convert ONNX models (and as a test oracle).

Input `codes` (float32, N x inputs: the integer codes as they go on the bus), output
`scores` (N x classes); the input scaling (code - levels/2) / (levels/2) is part of the graph.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import onnx
import torch

from toolchain import artifacts
from toolchain.models.mlp import MLP


def export_mlp(model: MLP, path: Path) -> None:
    model = model.eval()
    example = torch.zeros(1, model.inputs)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # the TorchScript exporter's deprecation notice
        torch.onnx.export(model, (example,), buffer, input_names=["codes"], output_names=["scores"],
                          dynamic_axes={"codes": {0: "n"}, "scores": {0: "n"}}, opset_version=13, dynamo=False)
    proto = onnx.load_from_string(buffer.getvalue())
    onnx.checker.check_model(proto)
    artifacts.write_bytes(path, buffer.getvalue())
