"""The accelerator's estimated cost of YOLOv3-tiny and TYDET, direct and with Winograd.

    python benchmarks/accelerator_cost.py [--run exports/yolov3-tiny-cpu] [--run exports/tydet-cpu]

Prints, for Darknet's stock yolov3-tiny.cfg at 416 x 416 (80 classes, random weights: the
cost depends on the shapes only) and for each run folder given (its deployed model: the
pruned one where the recipe prunes), the multiplications per image, the weight bits and the
estimated frames per second at seed 001's 150 MHz, with every conv direct and with the
3x3 stride-1 convs in Winograd F(2x2, 3x3) and each conv + 2x2 pool fused, on the recipe's
8 x 8 multiplier array moving 8 bytes per clock (`toolchain/hw/accelerator_cost.py`). The
paper measured 1.07 FPS for YOLOv3-tiny and 2.11 for TYDET on its ZYNQ at 150 MHz, the
processor side included; the model here bounds what the fabric can reach, so compare the
ratios.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from toolchain import recipe as recipes
from toolchain.hw import accelerator_cost, darknet_accelerator
from toolchain.models import darknet_cfg
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_deployment import calibration_words
from toolchain.pipelines.detector_folder import load_model

ROOT = Path(__file__).resolve().parents[1]
STOCK_CFG = ROOT.parent / "shared" / "reference" / "darknet-yolov3-tiny.cfg"
FORMS = {"direct": [], "winograd + fused pools": ["quantize.default.conv=winograd", "quantize.default.pool=fused"]}


def costs(model, calibration, recipe_path: str) -> dict:
    rows = {}
    for name, overrides in FORMS.items():
        recipe = recipes.load(recipe_path, overrides, SCHEMAS)
        graph, _ = darknet_accelerator.build_graph(model, calibration, recipe.quantize)
        layers = accelerator_cost.layer_costs(graph, tuple(recipe.export.tiles), recipe.export.bytes_per_cycle)
        rows[name] = accelerator_cost.summary(layers, recipe.export.clock_mhz)
    return rows


def report(what: str, rows: dict) -> None:
    for name, total in rows.items():
        print(f"  {what:<34} {name:<24} {total['multiplications'] / 1e6:8.1f} M mult  "
              f"{total['weight_bits'] / 8e6:6.2f} MB weights  {total['cycles']:>11,} cycles  "
              f"{total['fps']:7.1f} FPS at {total['clock_mhz']:g} MHz")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="append", type=Path, default=[], help="a run folder (with its recipe name)")
    parser.add_argument("--recipe", action="append", default=[], help="the recipe of each --run, in order")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import randomised            # random weights with real BN statistics, as the tests use

    stock = randomised(darknet_cfg.read_cfg(STOCK_CFG))
    images = np.random.default_rng(0).integers(0, 256, (2, 3, stock.net_height, stock.net_width), dtype=np.uint8)
    results = {"stock yolov3-tiny 416 (80 classes)": costs(stock, images, str(ROOT / "recipes" / "yolov3-tiny.yaml"))}
    for run, recipe_path in zip(args.run, args.recipe):
        recipe = recipes.load(recipe_path, [], SCHEMAS)
        model, _ = load_model(recipe, run)
        results[f"{Path(recipe_path).stem} ({run.name})"] = costs(model, calibration_words(recipe, run, model)[:4],
                                                                 recipe_path)
    for what, rows in results.items():
        report(what, rows)
    first = next(iter(results.values()))
    for what, rows in list(results.items())[1:]:
        print(f"  {what}: {rows['direct']['fps'] / first['direct']['fps']:.2f}x the stock model's FPS direct, "
              f"{rows['winograd + fused pools']['fps'] / first['direct']['fps']:.2f}x with Winograd and fused pools "
              f"(the paper: 2.11 / 1.07 = {2.11 / 1.07:.2f}x)")


if __name__ == "__main__":
    main()
