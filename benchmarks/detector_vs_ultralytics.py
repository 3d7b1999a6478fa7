"""Our Darknet YOLOv3-tiny CPU recipe against Ultralytics' yolov3-tiny, side by side, on 2 CPU cores.

What it measures, on one rendered set of synthetic bin-picking scenes (`toolchain.data.bin_scenes`,
style `lab`, seed 1, 256 x 256; 800 train / 100 val / 300 test by default):
  1. training throughput, images/s of full training steps (batch making with augmentation,
     forward, loss, backward, update) at 256 x 256, batch 16: ours for the CPU recipe and
     for the stock-width cfg (`detector_train_cpu.train_speed`, second of 2 epochs on 192
     images); Ultralytics' `yolov3-tiny.yaml` (anchor-free, 12.1M parameters) from the
     wall time of its training loop in the second of 2 epochs on 192 images, `val=False`,
     with the thread and dataloader-worker counts it chose;
  2. equal wall time: ours trains with the CPU recipe (24 epochs, fixed), taking T seconds;
     Ultralytics then trains from scratch with `time=T/3600` hours (it re-plans its epochs
     and LR schedule to fit), defaults otherwise;
  3. both models on the same test split with OUR evaluator (`metrics.detection.evaluate`:
     mAP@0.5 by Darknet's rules, mAP@[.5:.95] by COCO's), boxes gathered the same way for
     both: every class above score 0.005, class-wise NMS at IoU 0.45 (Darknet's `detector
     map`), no cap on boxes per image. Ultralytics' own mAP50 (val split at the end of
     training; test split at its val defaults, conf 0.001, IoU 0.7) is printed for reference.

    python benchmarks/detector_vs_ultralytics.py            # the full comparison, about 25 minutes
                                                             # plus any wait for a quiet machine
    python benchmarks/detector_vs_ultralytics.py --images 24 8 8 --size 64 --epochs 1 \\
        --out /tmp/bench-tiny --max-load 99                  # a smoke test, about a minute

Ultralytics runs in its own venv (--ultralytics-python, default /work/ultra-venv) through
`benchmarks/ultralytics_side.py`, offline (`YOLO_OFFLINE=1`, a private `YOLO_CONFIG_DIR`
under /tmp holding DejaVuSans as its Arial.ttf), unpatched: as a user runs it. The machine
is shared, so before each timed phase the script waits until the 1-minute load average is
below --max-load (0.6) and prints the load average at the start and end of the phase.
Everything lands in --out (default exports/bench-ultralytics): data/, the Ultralytics runs
and logs, figures.json and table.txt.
"""

from __future__ import annotations

import os

# As in detector_train_cpu.py, before torch starts OpenMP: short spin-waits, so that on 2 shared
# cores a waiting thread does not burn the slice its partner needs. Ours only: the Ultralytics
# process gets the environment a user has (the variable is removed for it).
os.environ.setdefault("GOMP_SPINCOUNT", "10000")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detector_train_cpu import cpu_recipe, recipe_model, scores, train_speed  # noqa: E402

from toolchain.data.bin_scenes import CLASSES, write_dataset  # noqa: E402
from toolchain.data.detection_batches import DetectionImages  # noqa: E402
from toolchain.data.yolo_labels import read_yolo  # noqa: E402
from toolchain.metrics.detection import evaluate  # noqa: E402
from toolchain.models.darknet import count_parameters  # noqa: E402
from toolchain.evaluation.detector import truths_in_pixels  # noqa: E402
from toolchain.train.detector import detector_settings, train_detector  # noqa: E402

HERE = Path(__file__).resolve().parent
SIDE_SCRIPT = HERE / "ultralytics_side.py"
FONT = Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")
CONFIG_DIR = Path("/tmp/bench-ultralytics-config")   # YOLO_CONFIG_DIR: settings.json and the font
SPEED_STEPS, BATCH = 12, 16          # the speed runs: 12 steps of 16 = 192 images per epoch, both sides
CONF, NMS_IOU = 0.005, 0.45          # Darknet's `detector map` gathering, for both models
SEED = 1


# ---------------------------------------------------------------- the shared machine

def load_text() -> str:
    return "%.2f %.2f %.2f" % os.getloadavg()


def wait_until_quiet(max_load: float, poll_s: float = 30.0) -> float:
    """Block until the 1-minute load average is below `max_load`; return the seconds waited."""
    started = time.perf_counter()
    while os.getloadavg()[0] >= max_load:
        print(f"  waiting for a quiet machine: load average {load_text()} (need the 1-minute figure "
              f"< {max_load}), next look in {poll_s:.0f} s", flush=True)
        time.sleep(poll_s)
    return round(time.perf_counter() - started)


def timed_phase(name: str, max_load: float, run):
    """run() once the machine is quiet; its result and the load averages around it."""
    waited = wait_until_quiet(max_load)
    loads = {"waited_s": waited, "load_start": load_text()}
    print(f"[{time.strftime('%H:%M:%S')}] {name}: load average {loads['load_start']}", flush=True)
    result = run()
    loads["load_end"] = load_text()
    print(f"[{time.strftime('%H:%M:%S')}] {name} done: load average {loads['load_end']}", flush=True)
    return result, loads


# ---------------------------------------------------------------- data

def render(root: Path, counts: tuple, size: int) -> dict:
    """train / val / test samples of one lab-style dataset, rendered unless already there at these counts."""
    card_path = root / "data.yaml"
    wanted = dict(zip(("train", "val", "test"), counts))
    card = yaml.safe_load(card_path.read_text()) if card_path.exists() else {}
    if card.get("images") != wanted or card.get("size") != [size, size]:
        print(f"rendering {sum(counts)} scenes ({wanted}) at {size} px into {root}", flush=True)
        write_dataset(root, sum(counts), counts, SEED, size, size, "lab", 0)
    return {split: read_yolo(root, split)[0] for split in wanted}


def ultralytics_data_yaml(data_root: Path, path: Path) -> Path:
    """A data YAML with only the keys Ultralytics reads, `path` absolute so no DATASETS_DIR lookup."""
    path.write_text(yaml.safe_dump({"path": str(data_root.resolve()), "train": "images/train", "val": "images/val",
                                    "test": "images/test", "names": dict(enumerate(CLASSES))}, sort_keys=False))
    return path


# ---------------------------------------------------------------- the Ultralytics side

def ultralytics_env() -> dict:
    """Offline, its own settings dir with a local font, and no thread settings of ours."""
    font = CONFIG_DIR / "Ultralytics" / "Arial.ttf"     # check_font() looks in USER_CONFIG_DIR first
    font.parent.mkdir(parents=True, exist_ok=True)
    if not font.exists():
        shutil.copyfile(FONT, font)
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_NUM_THREADS")}
    env.update(YOLO_OFFLINE="1", YOLO_CONFIG_DIR=str(CONFIG_DIR))
    return env


def run_ultralytics(args, job: str, *options) -> dict:
    """One job of ultralytics_side.py in the Ultralytics venv; its JSON. Output goes to a log file."""
    out_json, log = args.out / f"ultralytics-{job}.json", args.out / f"ultralytics-{job}.log"
    command = [str(args.ultralytics_python), str(SIDE_SCRIPT), job, "--data", str(args.ultralytics_yaml),
               "--out", str(out_json), "--project", str((args.out / "ultralytics-runs").resolve()),
               "--imgsz", str(args.size), "--batch", str(BATCH), "--workers", str(args.workers), *map(str, options)]
    with log.open("w") as sink:
        done = subprocess.run(command, env=ultralytics_env(), stdout=sink, stderr=subprocess.STDOUT, cwd=HERE)
    if done.returncode:
        tail = log.read_text(errors="replace")[-3000:]
        raise SystemExit(f"ultralytics {job} failed (exit {done.returncode}); end of {log}:\n{tail}")
    return json.loads(out_json.read_text())


def their_scores(boxes: dict, samples: list, size: int) -> dict:
    """Our evaluator on Ultralytics' boxes (keyed by resolved image path), truths as for our model."""
    images = DetectionImages(samples, size, size)
    found = [np.asarray(boxes[str(s.image)], np.float64).reshape(-1, 6) for s in samples]
    report = evaluate(found, truths_in_pixels(images), len(CLASSES), list(CLASSES))
    return {"map50": round(report["map50"], 4), "map50_95": round(report["map50_95"], 4),
            "ap50": {name: round(report["per_class"][name]["ap50"], 4) for name in CLASSES}}


# ---------------------------------------------------------------- our side

def our_recipe(size: int, epochs: int | None = None, *overrides: str):
    """The CPU recipe at this input size (and epoch count)."""
    return cpu_recipe(f"model.size={size}", *([f"train.epochs={epochs}"] if epochs else []), *overrides)


def our_speeds(data: dict, size: int) -> dict:
    stock = our_recipe(size, None, "model.width=1.0", "model.anchors=cfg")
    return {"recipe": train_speed(recipe_model(our_recipe(size), data["train"]), data["train"], SPEED_STEPS, BATCH),
            "stock": train_speed(recipe_model(stock, data["train"]), data["train"], SPEED_STEPS, BATCH),
            "threads": torch.get_num_threads()}


def train_ours(data: dict, recipe, checkpoint_path: Path) -> tuple:
    """The CPU recipe from scratch (as detector_train_cpu.train_recipe): model and figures."""
    model = recipe_model(recipe, data["train"])
    settings = detector_settings(recipe.train.to_dict())
    checkpoint_path.unlink(missing_ok=True)      # a resumed run would not time the whole training
    started = time.perf_counter()
    fit = train_detector(model, data["train"], data["val"], settings, recipe.seed, checkpoint_path,
                         f"vs-ultralytics-{settings}-{time.time()}")
    wall = time.perf_counter() - started
    return model, {"train_wall_s": round(wall, 1), "train_step_s": round(fit.train_seconds, 1),
                   "images_per_second": round(fit.images_per_second, 1), "epochs": fit.epochs_run,
                   "images_seen": fit.epochs_run * (len(data["train"]) // settings.batch_size) * settings.batch_size,
                   "best_epoch": fit.best_epoch, "val_map50_history": fit.history["val_map50"],
                   "threads": torch.get_num_threads()}


# ---------------------------------------------------------------- the table

def ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if b else "-"


def table(f: dict) -> str:
    ours, theirs, speed = f["ours_train"], f["ultralytics_train"], f["speed"]
    rows = [
        ("", "ours: CPU recipe", "ours: stock width", "Ultralytics v3-tiny", "recipe / Ultr."),
        ("parameters", f"{f['params']['recipe']:,}", f"{f['params']['stock']:,}", f"{f['params']['ultralytics']:,}",
         ratio(f["params"]["recipe"], f["params"]["ultralytics"])),
        (f"speed run: train img/s ({f['size']} px, b{BATCH})", f"{speed['recipe']:.1f}", f"{speed['stock']:.1f}",
         f"{speed['ultralytics']:.1f}", ratio(speed["recipe"], speed["ultralytics"])),
        ("  stock width / Ultralytics", "", ratio(speed["stock"], speed["ultralytics"]), "", ""),
        ("threads (torch) / loader workers", f"{speed['threads']} / 0 (in-process)", "same",
         f"{speed['ultralytics_threads']} / {speed['ultralytics_workers']}", ""),
        ("timed training: wall time (s)", f"{ours['train_wall_s']:.0f}", "-", f"{theirs['train_wall_s']:.0f}",
         ratio(ours["train_wall_s"], theirs["train_wall_s"])),
        ("  of it outside training loops (val, saving)", f"{ours['train_wall_s'] - ours['train_step_s']:.0f}", "-",
         f"{theirs['train_wall_s'] - theirs['loop_s']:.0f}", ""),
        ("  budget rule", f"{ours['epochs']} epochs (fixed)", "-", f"time={theirs['time_hours']:.4f} h", ""),
        ("  epochs run / images trained on", f"{ours['epochs']} / {ours['images_seen']}", "-",
         f"{len(theirs['epochs'])} / {sum(e['images'] for e in theirs['epochs'])}", ""),
        ("  train img/s over the run (loops only)", f"{ours['images_per_second']:.1f}", "-",
         f"{theirs['images_per_second']:.1f}", ratio(ours["images_per_second"], theirs["images_per_second"])),
        ("test mAP@0.5 (our evaluator)", f"{f['ours_test']['map50']:.4f}", "-", f"{f['ultralytics_test']['map50']:.4f}",
         f"{f['ours_test']['map50'] - f['ultralytics_test']['map50']:+.4f}"),
        ("test mAP@[.5:.95] (our evaluator)", f"{f['ours_test']['map50_95']:.4f}", "-",
         f"{f['ultralytics_test']['map50_95']:.4f}",
         f"{f['ours_test']['map50_95'] - f['ultralytics_test']['map50_95']:+.4f}"),
        ("Ultralytics' own mAP50: val (end) / test", "-", "-",
         f"{theirs['final_val_map50']:.4f} / {f['ultralytics_predict']['own_test_map50']:.4f}", ""),
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "-" * len(lines[0]))
    lines += ["", "load average (1, 5, 15 min) at start -> end of each timed phase:"]
    for name, loads in f["loads"].items():
        lines.append(f"  {name:<24} {loads['load_start']}  ->  {loads['load_end']}   (waited {loads['waited_s']} s)")
    return "\n".join(lines)


def verdict(f: dict) -> str:
    speed_ratio = f["speed"]["recipe"] / f["speed"]["ultralytics"]
    better = f["ours_test"]["map50"] > f["ultralytics_test"]["map50"]
    return (f"target: >= 1.5x images/s -> {speed_ratio:.2f}x ({'met' if speed_ratio >= 1.5 else 'NOT met'}); "
            f"higher mAP@0.5 in the same wall time -> {'met' if better else 'NOT met'}")


# ---------------------------------------------------------------- main

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("exports/bench-ultralytics"))
    parser.add_argument("--images", type=int, nargs=3, default=(800, 100, 300), metavar=("TRAIN", "VAL", "TEST"))
    parser.add_argument("--size", type=int, default=256, help="render and network size, both sides")
    parser.add_argument("--epochs", type=int, default=None, help="our CPU recipe's fixed epochs (default: the recipe's)")
    parser.add_argument("--workers", type=int, default=2,
                        help="Ultralytics dataloader workers (2: what its default of 8 becomes on 2 cores)")
    parser.add_argument("--max-load", type=float, default=0.6, help="1-minute load average to wait for")
    parser.add_argument("--ultralytics-python", type=Path, default=Path("/work/ultra-venv/bin/python"))
    args = parser.parse_args()
    args.out = args.out.resolve()       # the Ultralytics side runs in another folder
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(len(os.sched_getaffinity(0)))
    data = render(args.out / "data", tuple(args.images), args.size)
    args.ultralytics_yaml = ultralytics_data_yaml(args.out / "data", args.out / "ultralytics-data.yaml")
    speed_images = min(SPEED_STEPS * BATCH, len(data["train"]))
    figures = {"size": args.size, "images": dict(zip(("train", "val", "test"), args.images)), "loads": {},
               "conf": CONF, "nms_iou": NMS_IOU, "ultralytics_workers_asked": args.workers}

    ours_speed, figures["loads"]["speed: ours"] = timed_phase("speed: ours (recipe, stock)", args.max_load,
                                                              lambda: our_speeds(data, args.size))
    their_speed, figures["loads"]["speed: Ultralytics"] = timed_phase(
        "speed: Ultralytics", args.max_load, lambda: run_ultralytics(args, "speed", "--images", speed_images))
    figures["speed"] = {**ours_speed, "ultralytics": their_speed["images_per_second"],
                        "ultralytics_threads": their_speed["threads"], "ultralytics_workers": their_speed["workers"],
                        "ultralytics_epochs": their_speed["epochs"]}
    print(json.dumps({"speed": figures["speed"]}), flush=True)

    recipe = our_recipe(args.size, args.epochs)
    print(f"our settings: {detector_settings(recipe.train.to_dict())}", flush=True)
    (model, figures["ours_train"]), figures["loads"]["train: ours"] = timed_phase(
        "train: ours (CPU recipe)", args.max_load,
        lambda: train_ours(data, recipe, args.out / "ours-detector.pt"))
    print(json.dumps({"ours_train": figures["ours_train"]}), flush=True)
    hours = figures["ours_train"]["train_wall_s"] / 3600
    figures["ultralytics_train"], figures["loads"]["train: Ultralytics"] = timed_phase(
        f"train: Ultralytics, time={hours:.4f} h", args.max_load,
        lambda: run_ultralytics(args, "train", "--hours", f"{hours:.6f}"))
    print(json.dumps({"ultralytics_train": figures["ultralytics_train"]}), flush=True)

    stock = recipe_model(our_recipe(args.size, None, "model.width=1.0", "model.anchors=cfg"), data["train"])
    figures["params"] = {"recipe": count_parameters(model), "stock": count_parameters(stock),
                         "ultralytics": figures["ultralytics_train"]["params"]}
    figures["ours_test"] = scores(model, data["test"], args.size)
    predicted = run_ultralytics(args, "predict", "--weights", figures["ultralytics_train"]["best"],
                                "--images-dir", (args.out / "data" / "images" / "test").resolve(),
                                "--conf", CONF, "--iou", NMS_IOU)
    figures["ultralytics_test"] = their_scores(predicted.pop("boxes"), data["test"], args.size)
    figures["ultralytics_predict"] = predicted
    (args.out / "figures.json").write_text(json.dumps(figures, indent=1))
    text = table(figures) + "\n\n" + verdict(figures)
    (args.out / "table.txt").write_text(text + "\n")
    print("\n" + text, flush=True)


if __name__ == "__main__":
    main()
