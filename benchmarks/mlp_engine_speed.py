"""Speed of the bit-true engine on the MLP core, beside float PyTorch on the same samples.

    python benchmarks/mlp_engine_speed.py [--out exports/chaincode-mlp] [--samples 4000000]

Uses the quantized graph of a run folder when there is one (toolchain run
recipes/chaincode-mlp.yaml makes it), otherwise quantizes a freshly initialised 16-32-4
network. Samples are random 5-bit code vectors. Before timing, the engine's answers on the
first 20,000 samples are checked against the same graph run in int64 arithmetic, so the
figure is for bit-exact results. The engine keeps only the class codes (and the saturation
counts), as a classifying run needs; float PyTorch returns the argmax. Both engines use every
core torch is given.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import mlp_core
from toolchain.models.mlp import MLP, build
from toolchain.train import checkpoint


def load(out: Path) -> tuple[IntegerGraph, MLP, str]:
    if (out / "quantize" / "graph.json").exists():
        saved = checkpoint.load(out / "train" / "model.pt")
        model = MLP.from_arch(saved["arch"])
        model.load_state_dict(saved["model"])
        return IntegerGraph.load(out / "quantize"), model.eval(), str(out)
    model = build({"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"},
                  "nguyen_widrow", 0)
    hw = SimpleNamespace(input_bits=5, rom1_bits=12, bias1_bits=16, acc1_bits=24, lut_address_bits=8, lut_bits=8,
                         rom2_bits=8, bias2_bits=16, acc2_bits=24)
    q = SimpleNamespace(norm="l2", rounding="half_up", overflow="saturate", tensors={})
    codes = np.random.default_rng(0).integers(0, 32, (5000, 16))
    return mlp_core.build_graph(model, codes, hw, q, ["square", "circle", "rectangle", "triangle"]), model.eval(), \
        "a fresh 16-32-4 network"


def int64_reference(graph: IntegerGraph, codes: np.ndarray) -> np.ndarray:
    """The same graph with every op computing in int64, no float kernels."""
    keep = engine.exact_dtype
    engine.exact_dtype = lambda bound: torch.int64
    try:
        return engine.run(graph, {"codes": codes}).words("class")
    finally:
        engine.exact_dtype = keep


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("exports/chaincode-mlp"))
    parser.add_argument("--samples", type=int, default=4_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    graph, model, source = load(args.out)
    codes = np.random.default_rng(1).integers(0, 32, (args.samples, graph.tensors["codes"].shape[0]))
    fast = engine.run(graph, {"codes": codes[:20000]}).words("class")
    assert np.array_equal(fast, int64_reference(graph, codes[:20000])), "engine is not bit-exact"

    engine_s = best_of(args.repeats, lambda: engine.run(graph, {"codes": codes}, keep=["class"]))
    as_float = torch.from_numpy(codes).float()

    def float_forward():
        with torch.no_grad():
            for start in range(0, len(as_float), 1 << 15):
                model(as_float[start:start + (1 << 15)]).argmax(1)

    float_s = best_of(args.repeats, float_forward)
    print(f"graph: {source}; {args.samples:,} samples; torch threads {torch.get_num_threads()}")
    print(f"bit-true engine : {args.samples / engine_s / 1e6:6.2f} M samples/s  ({engine_s:.3f} s)")
    print(f"float PyTorch   : {args.samples / float_s / 1e6:6.2f} M samples/s  ({float_s:.3f} s)")
    print(f"engine / float  : {float_s / engine_s:.2f}")


if __name__ == "__main__":
    main()
