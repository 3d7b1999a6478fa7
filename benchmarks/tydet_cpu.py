"""TYDET (seed 001) on a 2-core CPU: the compressed detector beside the CPU recipe it comes from.

    python benchmarks/tydet_cpu.py             # both recipes end to end (about 45 minutes on 2 cores)
    python benchmarks/tydet_cpu.py --rules     # also the three channel rules at one parameter budget
    python benchmarks/tydet_cpu.py --stock     # only Darknet's stock width at 256 (about two hours)
    python benchmarks/tydet_cpu.py --stock --variant layer-distill   # one way of fine-tuning it

It runs `toolchain run recipes/tydet-cpu.yaml` (data, train with sparsity, prune, eval) and
`toolchain run recipes/yolov3-tiny-cpu.yaml` into run folders under --out (a folder whose
stage records already fit is reused, so a second call only prints), scores both models on
300 `shifted` scenes (rendered once into --data, as benchmarks/detector_train_cpu.py does),
and prints: wall time of the TYDET run, parameters and BFLOPs with their share of the CPU
recipe's, test mAP@0.5 and mAP@[.5:.95] of the trained, degraded, pruned and fine-tuned
models, the shifted-scene mAP of both, and the head contribution table (the paper's Table 1).

--rules prunes the TYDET run's degraded model by each rule at the parameter count that the
recipe's rule reached (the percentile of `gamma` and `a` found by bisection; `ab` gives what
its thresholds give), and reports test mAP@0.5 before and after `prune.epochs` of fine-tuning.

--stock trains the TYDET recipe at Darknet's own width (model.width=1, 8.7 M parameters at 256,
16 epochs with the recipe's sparsity: `STOCK`) once, then for each way of pruning it
(`STOCK_VARIANTS`: one |a| percentile over the whole network or one per layer, fine-tuned on
the labels alone or with distillation from the unpruned model, `prune.distill`) finds by
bisection the percentile that leaves at most a quarter of the parameters, prunes by it with 16
epochs of fine-tuning in a run folder of its own (`stock-<variant>`, the trained stage copied; a copy that no longer
matches stock/ is refused, never deleted),
and prints the parameter share and test mAP@0.5 before and after.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from toolchain import recipe as recipes
from toolchain.compress import bn_prune
from toolchain.compress.degrade import degrade
from toolchain.data.bin_scenes import write_dataset
from toolchain.errors import UserError
from toolchain.models import darknet
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector import fine_tune_settings, map_scores
from toolchain.pipelines.detector_folder import STAGES, dataset_root, load_model, read_split
from toolchain.train.checkpoint import digest
from toolchain.train.detector import train_detector
from toolchain.provenance import data_suffix

ROOT = Path(__file__).resolve().parents[1]
TYDET, CPU = ROOT / "recipes" / "tydet-cpu.yaml", ROOT / "recipes" / "yolov3-tiny-cpu.yaml"
SHIFTED_IMAGES = 300
STOCK = ["model.width=1.0", "train.epochs=16", "prune.epochs=16"]
STOCK_VARIANTS = {                 # prune keys of each way of cutting the stock width to a quarter
    "global": ["prune.scope=global"],             # the order they run in without --variant
    "global-distill": ["prune.scope=global", "prune.distill=1.0"],
    "layer-distill": ["prune.scope=layer", "prune.distill=1.0"],
    "layer": ["prune.scope=layer"],
}
STOCK_SHARE = 0.25             # at least 75% fewer parameters


def toolchain(*args, check: bool = True) -> float:
    """Run one toolchain command as a user would; its wall time in seconds."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)], check=check)
    return time.perf_counter() - started


def shifted_scenes(data: Path) -> Path:
    folder = data / "shifted"
    if not (folder / "data.yaml").exists():
        write_dataset(folder, SHIFTED_IMAGES, (0, 0, 1), 1, 256, 256, "shifted", 0)
    return folder


def run_once(recipe: Path, out: Path) -> float | None:
    """`toolchain run` of the recipe into `out`, unless its eval is already there (then None)."""
    if (out / "eval" / "stage.json").exists():
        return None
    return toolchain("run", recipe, "--out", out)


def same_budget_rules(out: Path) -> list[dict]:
    """Each rule at the parameter count the recipe's own rule reached, before and after fine-tuning."""
    recipe = recipes.load(TYDET, [], SCHEMAS)
    p = recipe.prune
    trained, names = load_model(recipe, out, "train")
    made = json.loads((out / "prune" / "metrics.json").read_text())
    degraded = degrade(trained, made["dropped_heads"]) if made["dropped_heads"] else trained
    root = dataset_root(recipe, out)
    train, val, test = (read_split(recipe, root, s) for s in ("train", "val", "test"))
    budget = made["parameters"]["pruned"]
    guards = {"min_channels": p.min_channels, "multiple": p.multiple}
    rows = []
    for rule in ("ab", "gamma", "a"):
        if rule == "ab":
            pruned, _ = bn_prune.prune(degraded, "ab", threshold_area=p.area, b_limit=p.b_limit, **guards)
        else:
            percentile = percentile_for(degraded, rule, budget, scope=p.scope, **guards)
            pruned, _ = bn_prune.prune(degraded, rule, percentile=percentile, scope=p.scope, **guards)
        before = map_scores(recipe, pruned, test, names)["map50"]
        train_detector(pruned, train, val, fine_tune_settings(recipe), recipe.seed, out / f"rules-{rule}.pt",
                       digest(rule, budget, fine_tune_settings(recipe)), recipe.device, teacher=degraded)
        after = map_scores(recipe, pruned.cpu().eval(), test, names)["map50"]
        rows.append({"rule": rule, "parameters": darknet.count_parameters(pruned), "map50_pruned": before,
                     "map50_fine_tuned": after})
    return rows


def percentile_for(model, rule: str, budget: int, **options) -> float:
    """The smallest percentile (of 12 bisection steps) whose pruned model has at most `budget` parameters."""
    low, high = 0.0, 99.0
    for _ in range(12):
        middle = (low + high) / 2
        pruned, _ = bn_prune.prune(model, rule, percentile=middle, **options)
        low, high = (middle, high) if darknet.count_parameters(pruned) > budget else (low, middle)
    return high


def stock_width(out: Path, variants: list[str]) -> dict:
    """Darknet's width at 256: trained with sparsity once, then pruned to a quarter of its
    parameters and fine-tuned in each of `variants` (STOCK_VARIANTS' names)."""
    trained_at = out / "stock"
    if not (trained_at / "train" / "stage.json").exists():
        toolchain("data", TYDET, *STOCK, "--out", trained_at)
        toolchain("train", TYDET, *STOCK, "--out", trained_at)
    rows = {}
    for name in variants:
        started = time.perf_counter()
        keys = STOCK + STOCK_VARIANTS[name]
        recipe = recipes.load(TYDET, keys, SCHEMAS)
        trained, _ = load_model(recipe, trained_at, "train")
        budget = int(darknet.count_parameters(trained) * STOCK_SHARE)
        p = recipe.prune
        percentile = percentile_for(trained, p.rule, budget, scope=p.scope, min_channels=p.min_channels,
                                    multiple=p.multiple)
        keys.append(f"prune.percentile={percentile:.4f}")
        folder = out / f"stock-{name}"
        for stage in ("data", "train"):
            copied = folder / stage
            if not copied.exists():
                shutil.copytree(trained_at / stage, copied)
            elif not (copied / "stage.json").is_file() or \
                    (copied / "stage.json").read_bytes() != (trained_at / stage / "stage.json").read_bytes():
                # never deleted here: it may hold someone's files, or a run worth keeping
                raise UserError(f"{copied}: not a copy of {trained_at / stage} (stock/ was trained again, or the "
                                f"folder is not ours); remove {folder} or choose another --out")
        try:
            STAGES.require(folder, recipes.load(TYDET, keys, SCHEMAS), "prune")
        except UserError:
            # the recipe's gate (at most 0.03 below the trained model) may fail: that is a figure too
            toolchain("prune", TYDET, *keys, "--out", folder, check=False)
        made = json.loads((folder / "prune" / "metrics.json").read_text())
        rows[name] = {"keys": STOCK_VARIANTS[name], "seconds": time.perf_counter() - started,
                      "percentile": percentile, "parameters": made["parameters"],
                      "parameter_share": made["parameters"]["pruned"] / made["parameters"]["trained"],
                      "bflops": made["bflops"], "test": made["test"],
                      "fine_tune_minutes": sum(made["fine_tune"]["history"]["seconds"]) / 60,
                      "best_epoch": made["fine_tune"]["best_epoch"], "gate": made["gate"]}
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "exports" / "bench-tydet")
    parser.add_argument("--data", type=Path, default=ROOT / "datasets" / "detector-bench")
    parser.add_argument("--rules", action="store_true", help="also the three rules at one parameter budget")
    parser.add_argument("--stock", action="store_true", help="only the stock-width pruning benchmark")
    parser.add_argument("--variant", action="append", choices=sorted(STOCK_VARIANTS),
                        help="with --stock: only this way of pruning it (repeatable; default all)")
    args = parser.parse_args()
    if args.stock:
        try:
            print(json.dumps(stock_width(args.out, args.variant or list(STOCK_VARIANTS)), indent=1))
        except UserError as exc:
            sys.exit(f"tydet_cpu.py: error: {exc}")
        return
    tydet, cpu = args.out / "tydet", args.out / "cpu"
    seconds = run_once(TYDET, tydet)
    run_once(CPU, cpu)
    shifted = shifted_scenes(args.data)
    for recipe, folder in ((TYDET, tydet), (CPU, cpu)):
        if not (folder / f"eval{data_suffix(shifted)}" / "stage.json").exists():
            toolchain("eval", recipe, "--out", folder, "--data", shifted)
    prune = json.loads((tydet / "prune" / "metrics.json").read_text())
    base = json.loads((cpu / "train" / "metrics.json").read_text())
    figures = {
        "tydet_run_seconds": seconds,
        "parameters": prune["parameters"], "bflops": prune["bflops"],
        "cpu_recipe": {"parameters": base["parameters"], "bflops": base["bflops"]},
        "parameter_share": prune["parameters"]["pruned"] / base["parameters"],
        "bflops_share": prune["bflops"]["pruned"] / base["bflops"],
        "test": prune["test"],
        "cpu_recipe_test": json.loads((cpu / "eval" / "metrics.json").read_text())["map50"],
        "shifted": {name: json.loads((folder / f"eval{data_suffix(shifted)}" / "metrics.json").read_text())["map50"]
                    for name, folder in (("tydet", tydet), ("cpu_recipe", cpu))},
        "heads": prune["heads"], "channels": prune["channels"],
    }
    if args.rules:
        figures["rules"] = same_budget_rules(tydet)
    print(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
