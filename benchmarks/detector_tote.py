"""The detector on a scene style it was never tuned to: the held-out `tote` renderer.

    python benchmarks/detector_tote.py --out /tmp/tote                 # render, train, score (about 35 min on 2 cores)
    python benchmarks/detector_tote.py --out /tmp/tote --cpu-run RUN   # also score a CPU recipe run on it

`data/tote_scenes.py` was written apart from the training renderer and is never used to choose
a setting (see its docstring for what it draws). This script renders 2,000 tote scenes at
256 x 256 (1,600 / 200 / 200, seed 7) into --out/data as a YOLO folder, then trains on it as a
user would, with `recipes/yolov3-tiny-user.yaml data.path=<that folder>` (`toolchain train`,
then `toolchain eval`), and prints the training wall time, test mAP@0.5 and mAP@[.5:.95], the
best epoch, the epochs run and planned, and why training stopped.

With --cpu-run (the --out folder of a finished `toolchain run recipes/yolov3-tiny-cpu.yaml`,
trained on the lab scenes only) it also scores that model on the tote test split without
training on it (`toolchain eval --data`), and deployed (bit-true from its exported files,
`toolchain verify --data`) when the run has its export. A stage whose output is there already
is not run again, so a second call only prints.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from toolchain.data.bin_scenes import write_dataset
from toolchain.errors import UserError
from toolchain.provenance import data_suffix

ROOT = Path(__file__).resolve().parents[1]
USER, CPU = ROOT / "recipes" / "yolov3-tiny-user.yaml", ROOT / "recipes" / "yolov3-tiny-cpu.yaml"
IMAGES, SPLIT, SEED, SIZE = 2000, (0.8, 0.1, 0.1), 7, 256


def toolchain(*args) -> float:
    """Run one toolchain command as a user would; its wall time in seconds. A refusal (say, a run
    folder made with another recipe) ends the script with the command's own message above."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)])
    if done.returncode:
        sys.exit(f"benchmarks/detector_tote.py: `toolchain {args[0]}` exited {done.returncode} (see above); "
                 f"remove its --out folder to start it again")
    return time.perf_counter() - started


def tote_data(folder: Path) -> Path:
    if not (folder / "data.yaml").exists():
        write_dataset(folder, IMAGES, SPLIT, SEED, SIZE, SIZE, "tote", 0)
    return folder


def train_on_tote(data: Path, out: Path) -> dict:
    override = f"data.path={data}"
    seconds = None
    if not (out / "train" / "stage.json").exists():
        seconds = toolchain("train", USER, override, "--out", out)
    if not (out / "eval" / "stage.json").exists():
        toolchain("eval", USER, override, "--out", out)
    trained = json.loads((out / "train" / "metrics.json").read_text())
    scored = json.loads((out / "eval" / "metrics.json").read_text())
    return {"train_wall_s": None if seconds is None else round(seconds),
            "train_seconds": round(trained["train_seconds"]),
            "map50": round(scored["map50"], 4), "map50_95": round(scored["map50_95"], 4),
            "best_epoch": trained["best_epoch"], "epochs": trained["epochs"],
            "epochs_planned": trained["epochs_planned"], "stop_reason": trained["stop_reason"]}


def cpu_model_on_tote(data: Path, run: Path) -> dict:
    suffix = data_suffix(data)
    if not (run / f"eval{suffix}" / "stage.json").exists():
        toolchain("eval", CPU, "--out", run, "--data", data)
    found = {"float_map50": round(json.loads((run / f"eval{suffix}" / "metrics.json").read_text())["map50"], 4)}
    if (run / "export" / "stage.json").exists():
        if not (run / f"verify{suffix}" / "stage.json").exists():
            subprocess.run([sys.executable, "-m", "toolchain", "verify", CPU, "--out", run, "--data", data])
        verified = run / f"verify{suffix}" / "metrics.json"
        if verified.exists():
            found["deployed_map50"] = round(json.loads(verified.read_text())["deployed"]["map50"], 4)
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the rendered data and the run")
    parser.add_argument("--cpu-run", type=Path, help="a finished run of recipes/yolov3-tiny-cpu.yaml to score on it")
    args = parser.parse_args()
    try:
        data = tote_data(args.out / "data")
    except UserError as exc:                # a foreign --out, say: one line, the folder untouched
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    figures = {"trained_on_tote": train_on_tote(data, args.out / "user")}
    if args.cpu_run:
        figures["cpu_recipe_on_tote"] = cpu_model_on_tote(data, args.cpu_run)
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
