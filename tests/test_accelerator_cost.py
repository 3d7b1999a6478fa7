"""The accelerator's cost table (toolchain/hw/accelerator_cost.py), against hand counts.

One 3x3 conv (3 -> 5 channels on 6 x 6, pad 1) with its leaky, then a 2x2 pool, on an array
of 4 x 2 multipliers moving 4 bytes per clock, counted by hand for the direct and the
Winograd form; and the export stage's metrics carry the table for a real detector.
"""

import json

import numpy as np
import pytest

from toolchain.cli import main
from toolchain.fixedpoint import winograd
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.hw import accelerator_cost
from conftest import smoke_recipe


def graph(form: str) -> IntegerGraph:
    weight = Param(Fixed(8, 6), np.ones((5, 3, 3, 3), np.int64))
    attrs = {"stride": 1, "pad": [1, 1, 1, 1]}
    params = {"w": weight, "b": Param(Fixed(16, 10), np.zeros(5, np.int64))}
    roles = {"weight": "w", "bias": "b"}
    if form == "winograd":
        attrs |= {"algorithm": "winograd", **winograd.bounds(weight.words, 128, 128)}
        params["u"] = Param(Fixed(attrs["u_bits"], 6), winograd.transform_weights(weight.words))
        roles["transformed"] = "u"
    tensors = {"x": Tensor(Fixed(8, 4), (3, 6, 6)), "acc": Tensor(Fixed(32, 10), (5, 6, 6)),
               "y": Tensor(Fixed(8, 4), (5, 6, 6)), "p": Tensor(Fixed(8, 4), (5, 3, 3))}
    ops = [Op("conv", "conv2d", ["x"], "acc", roles, attrs),
           Op("act", "leaky", ["acc"], "y", attrs={"multiplier": 13, "shift": 7}),
           Op("pool", "maxpool", ["y"], "p", attrs={"size": 2, "stride": 2, "pad": [0, 0, 0, 0]})]
    g = IntegerGraph(["x"], ["p"], tensors, params, ops)
    assert g.check() is None
    return g


@pytest.mark.parametrize("form, mults, weight_words, weight_bits, compute, memory", [
    # direct: 5 x 3 x 9 x 36 products; 2 x 2 channel tiles of 9 x 36 clocks; 108 + 135 + 180 bytes
    ("direct", 4860, 135, 1080, 1296, 106),
    # winograd: 16 products per 2x2 tile, 3 x 3 tiles; U' is 16 words of 12 bits (2 bytes) per kernel
    ("winograd", 2160, 240, 2880, 576, 192),
])
def test_a_conv_and_a_pool_counted_by_hand(form, mults, weight_words, weight_bits, compute, memory):
    rows = accelerator_cost.layer_costs(graph(form), (4, 2), 4.0)
    conv, pool = rows
    assert (conv["multiplications"], conv["direct_multiplications"]) == (mults, 4860)
    assert (conv["weight_words"], conv["weight_bits"]) == (weight_words, weight_bits)
    assert (conv["compute_cycles"], conv["memory_cycles"], conv["cycles"]) == (compute, memory, max(compute, memory))
    assert pool["kind"] == "maxpool" and pool["cycles"] == 57 and pool["out_words"] == 45      # (180 + 45) / 4
    total = accelerator_cost.summary(rows, 100.0)
    assert total["cycles"] == max(compute, memory) + 57
    assert total["fps"] == pytest.approx(100e6 / total["cycles"])
    assert total["winograd_saving"] == pytest.approx(4860 / mults)


def test_export_writes_the_cost_table(smoke_runs, smoke_copy):
    run = smoke_runs("yolov3-tiny")
    cost = json.loads((run / "export" / "metrics.json").read_text())["cost"]
    convs = [row for row in cost["layers"] if row["kind"] == "conv2d"]
    assert len(convs) == 13 and all(row["form"] == "direct" for row in convs)
    assert cost["total"]["multiplications"] == sum(row["multiplications"] for row in convs)
    assert "FPS at 150 MHz" in smoke_runs.printed("yolov3-tiny")
    out, recipe = smoke_copy("yolov3-tiny"), str(smoke_recipe("yolov3-tiny"))
    assert main(["quantize", recipe, "quantize.default.conv=winograd", "--out", str(out)]) == 0
    assert main(["export", recipe, "quantize.default.conv=winograd", "--out", str(out)]) == 0
    fast = json.loads((out / "export" / "metrics.json").read_text())["cost"]["total"]
    assert fast["direct_multiplications"] == cost["total"]["multiplications"] > fast["multiplications"]
    assert fast["fps"] > cost["total"]["fps"]
