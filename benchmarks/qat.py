"""Quantization-aware fine-tuning against post-training quantization, through the CLI as a user runs it.

    python benchmarks/qat.py --recipe recipes/tydet-cpu.yaml --out RUN [--data SHIFTED] \\
        [--train-seconds S] [--config NAME "key=value ..."]... [--epochs N]

Needs a run folder that `toolchain run RECIPE --out RUN` made (data, train, and prune where
the recipe prunes). For each config (a name and its recipe overrides; the defaults below
are the issue's TYDET settings, or the MLP's 4- and 3-bit ROMs for a chain-code recipe) it
copies the run's data and model stages into RUN/benchmarks/qat-NAME/ and runs there:

    toolchain quantize, export, verify, verify --data SHIFTED     post-training quantization
    toolchain qat (qat.epochs=N), export, verify, verify --data   the fine-tuned graph

and prints, per config, the float and deployed figure (accuracy, or mAP@0.5) on the test
split and on SHIFTED, before and after, qat's own test figure (verify's must equal it), the
epoch kept and the qat wall time, over --train-seconds (the train + prune time `toolchain
run` printed) where given. A config with `quantize.search.budget=B` also prints the bits the
word-length search chose per layer and the block-RAM bits before and after, e.g.

    --config search "quantize.search.budget=0.005"
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from stage_copies import fresh_copy
from toolchain import recipe as recipes
from toolchain.pipelines import SCHEMAS
from toolchain.provenance import data_suffix

DETECTOR = {
    "all-8": "quantize.kinds.head.activation_bits=8",
    "w6-m6": "quantize.default.weight_bits=6 quantize.default.activation_bits=6",
    "w4-m8": "quantize.default.weight_bits=4",
}
CHAINCODE = {"rom-4": "hardware.rom1_bits=4 hardware.rom2_bits=4", "rom-3": "hardware.rom1_bits=3 hardware.rom2_bits=3"}


def toolchain(*args) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)], capture_output=True, text=True)
    for line in done.stdout.splitlines() + done.stderr.splitlines():      # not the progress bars
        if line.startswith(("qat:", "verify:", "quantize:", "failed:", "error:")) and "/it" not in line:
            print("    " + line[:400], flush=True)
    if done.returncode not in (0, 1):        # 1: a gate failed, which a narrow config may do
        raise SystemExit(f"toolchain {' '.join(map(str, args))} exited {done.returncode}")
    return time.perf_counter() - started


def figures(folder: Path, task: str) -> tuple[float, float]:
    """(float, deployed) of a verify folder."""
    m = json.loads((folder / "metrics.json").read_text())
    if task == "detector":
        return m["float"]["map50"], m["deployed"]["map50"]
    return m["float_accuracy"], m["deployed_accuracy"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/tydet-cpu.yaml")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--data", type=Path, help="a second evaluation folder (the shifted scenes)")
    parser.add_argument("--epochs", type=int, default=None, help="qat.epochs (default: 2 detector, 20 MLP)")
    parser.add_argument("--train-seconds", type=float, default=None)
    parser.add_argument("--config", nargs=2, action="append", metavar=("NAME", "OVERRIDES"))
    parser.add_argument("--extra", default="", help="overrides for every step (e.g. qat.lr=0.0002)")
    args = parser.parse_args()
    task = recipes.load(args.recipe, [], SCHEMAS).task
    configs = dict(args.config) if args.config else (DETECTOR if task == "detector" else CHAINCODE)
    epochs = args.epochs or (2 if task == "detector" else 20)
    rows = []
    for name, overrides in configs.items():
        print(f"{name}: {overrides}", flush=True)
        folder = fresh_copy(args.out, f"qat-{name}")
        given = [*overrides.split(), *args.extra.split(), f"qat.epochs={epochs}"]
        post = [*given[:-1], "qat.epochs=0"]
        row = {"config": name}
        for label, steps in (("ptq", [("quantize", post), ("export", post)]), ("qat", [("qat", given),
                                                                                      ("export", given)])):
            for command, keys in steps:
                seconds = toolchain(command, args.recipe, *keys, "--out", folder)
                if command == "qat":
                    row["qat_seconds"] = seconds
            keys = steps[-1][1]
            toolchain("verify", args.recipe, *keys, "--out", folder)
            row[f"{label}_test"] = figures(folder / "verify", task)
            if args.data:
                toolchain("verify", args.recipe, *keys, "--out", folder, "--data", args.data)
                row[f"{label}_shifted"] = figures(folder / f"verify{data_suffix(args.data)}", task)
        searched = json.loads((folder / "quantize" / "metrics.json").read_text()).get("search")
        if searched:
            row["search"] = searched
        qat = json.loads((folder / "qat" / "metrics.json").read_text())
        row |= {"qat_own_test": qat["test"]["qat"], "kept": qat["best_epoch"], "stage_seconds": qat["seconds"]}
        assert row["qat_own_test"] == row["qat_test"][1], "verify's deployed figure is not qat's"
        rows.append(row)
    print(f"\n{'config':8s} {'float test':>10s} {'PTQ':>7s} {'QAT':>7s}  {'float shifted':>13s} {'PTQ':>7s} "
          f"{'QAT':>7s}  kept  qat s")
    for row in rows:
        f, p = row["ptq_test"]
        q = row["qat_test"][1]
        text = f"{row['config']:8s} {f:10.4f} {p - f:+7.4f} {q - f:+7.4f}"
        if "ptq_shifted" in row:
            fs, ps = row["ptq_shifted"]
            text += f"  {fs:13.4f} {ps - fs:+7.4f} {row['qat_shifted'][1] - fs:+7.4f}"
        text += f"  {row['kept']:4d}  {row['stage_seconds']:.0f}"
        if args.train_seconds:
            text += f" ({row['stage_seconds'] / args.train_seconds:.2f} of training)"
        print(text)
    for row in rows:
        if "search" in row:
            searched = row["search"]
            before, after = searched["bits_before"], searched["bits_after"]
            print(f"\n{row['config']}: word-length search at budget {searched['budget']} on {searched['images']} val "
                  f"images ({len(searched['trials'])} trials): weights {before['weight_bits']:,} -> "
                  f"{after['weight_bits']:,} bits ({after['weight_bits'] / before['weight_bits']:.3f}), feature maps "
                  f"{before['activation_bits']:,} -> {after['activation_bits']:,} bits per image "
                  f"({after['activation_bits'] / before['activation_bits']:.3f})")
            print(f"  {'layer':8s} {'weights':>8s} {'bits':>6s} {'map words':>10s} {'bits':>6s}")
            for layer in searched["layers"]:
                b, a = layer["before"], layer["after"]
                print(f"  {layer['layer']:8s} {layer['weight_words']:8,d} {b['weight_bits']:>2d}->{a['weight_bits']:<2d} "
                      f"{layer['map_words']:10,d} {b['activation_bits']:>2d}->{a['activation_bits']:<2d}")


if __name__ == "__main__":
    main()
