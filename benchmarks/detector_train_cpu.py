"""YOLOv3-tiny on CPU: training throughput, inference speed and accuracy of the CPU recipe.

What it measures, on synthetic bin-picking scenes (`toolchain.data.bin_scenes`, seed 001):
  - training images/s of the full step (batch making with augmentation, forward, loss,
    backward, SGD update) for the stock-width YOLOv3-tiny at 256 x 256, batch 16, and for
    the CPU recipe, in float32 and with bf16 autocast (`amp: bf16`, AMX on recent Xeons);
    float inference images/s (forward alone; and batching + forward + decode + NMS);
  - the CPU recipe trained from scratch: wall time, then mAP@0.5 (Darknet rules) and
    mAP@0.5:0.95 (COCO rules) on the lab test split and on `shifted` scenes.

    python benchmarks/detector_train_cpu.py                 # everything, 15-20 minutes on 2 cores
    python benchmarks/detector_train_cpu.py --only speed    # throughput figures only, about 1 minute
    python benchmarks/detector_train_cpu.py --epochs 8      # a shorter training run

Datasets are rendered once into --data (default datasets/detector-bench, about a minute)
and reused; training resumes from --out if stopped. Throughput depends on what else runs
on the machine; the load average is printed with each figure.
"""

from __future__ import annotations

import os

# Before torch starts OpenMP (libgomp): a waiting thread spins 10^4 rounds, not 3 * 10^5,
# before it sleeps. On 2 shared cores a spinning thread burns the time slice its partner
# needs, and a step ran 5x slower whenever another process was busy; on an idle machine
# the shorter spin costs nothing measurable.
os.environ.setdefault("GOMP_SPINCOUNT", "10000")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from toolchain.data.anchors import dataset_anchors, set_anchors  # noqa: E402
from toolchain.data.bin_scenes import CLASSES, write_dataset  # noqa: E402
from toolchain.data.detection_batches import DetectionImages  # noqa: E402
from toolchain.data.detection_formats import read_yolo  # noqa: E402
from toolchain.metrics.detection import evaluate  # noqa: E402
from toolchain.models.darknet import DarknetModel, count_parameters  # noqa: E402
from toolchain.models.darknet_cfg import (  # noqa: E402
    darknet_bflops, read_cfg, scale_width, set_classes, set_input_size,
)
from toolchain.models.yolo_postprocess import predict_images, truths_in_pixels  # noqa: E402
from toolchain.train.detector import DetectorSettings, init_head_priors, train_detector  # noqa: E402

STOCK = Path(__file__).resolve().parents[1].parent / "shared/reference/darknet-yolov3-tiny.cfg"
if not STOCK.exists():
    STOCK = Path("/work/shared/reference/darknet-yolov3-tiny.cfg")

# The CPU recipe: the stock cfg with the bin-scene classes, a smaller input, half width and
# anchors from k-means on the training boxes; heads start at the data's prior.
RECIPE = dict(size=256, width=0.5, anchors="kmeans", train_images=1600, val_images=100, test_images=300,
              shifted_images=300, render=256)
TRAIN = DetectorSettings(epochs=24, batch_size=16, optimizer="sgd", lr=0.02, momentum=0.9, weight_decay=5e-4,
                         warmup_epochs=2, warmup="linear", schedule="cosine", final_lr=0.02, grad_clip=10.0,
                         ema=0.0, eval_every=6, checkpoint_every=4)


def cfg(size: int, width: float, anchors_from: list | None = None) -> list:
    """The stock cfg for the bin-scene classes at `size`, `width`; k-means anchors of `anchors_from` boxes."""
    sections = set_input_size(set_classes(read_cfg(STOCK), len(CLASSES)), size, size)
    if width != 1:
        sections = scale_width(sections, width)
    if anchors_from:
        sections = set_anchors(sections, dataset_anchors(anchors_from, 6, size, size, seed=0))
    return sections


def datasets(root: Path, recipe: dict, seed: int) -> dict:
    """train / val / test (lab) and test (shifted) samples, rendered on first use."""
    lab, shifted = root / "lab", root / "shifted"
    n_lab = recipe["train_images"] + recipe["val_images"] + recipe["test_images"]
    if not (lab / "data.yaml").exists():
        fractions = (recipe["train_images"], recipe["val_images"], recipe["test_images"])
        write_dataset(lab, n_lab, fractions, seed, recipe["render"], recipe["render"], "lab", 0)
    if not (shifted / "data.yaml").exists():
        write_dataset(shifted, recipe["shifted_images"], (0, 0, 1), seed + 1, recipe["render"], recipe["render"],
                      "shifted", 0)
    return {"train": read_yolo(lab, "train")[0], "val": read_yolo(lab, "val")[0], "test": read_yolo(lab, "test")[0],
            "shifted": read_yolo(shifted, "test")[0]}


def load_average() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def train_speed(sections: list, samples: list, steps: int = 12, batch_size: int = 16, amp: str = "auto") -> float:
    """Images/s of full training steps, second epoch (the first builds oneDNN's kernels)."""
    torch.manual_seed(0)
    model = DarknetModel(sections)
    settings = DetectorSettings(epochs=2, batch_size=batch_size, warmup_epochs=0.5, checkpoint_every=10, amp=amp)
    path = Path("/tmp/detector-speed.pt")
    path.unlink(missing_ok=True)
    fit = train_detector(model, samples[:steps * batch_size], [], settings, 0, path, f"speed-{time.time()}")
    path.unlink(missing_ok=True)
    return round(fit.history["images_per_second"][-1], 1)


@torch.inference_mode()
def forward_speed(model: DarknetModel, images: DetectionImages, batch_size: int = 16) -> float:
    model.eval().to(memory_format=torch.channels_last)
    batch, _ = images.batch(range(batch_size))
    model(batch)
    started = time.perf_counter()
    for _ in range(3):
        model(batch)
    return round(3 * batch_size / (time.perf_counter() - started), 1)


def predict_speed(model: DarknetModel, images: DetectionImages, batch_size: int = 16) -> float:
    """Images/s of batching, forward, decode, NMS and un-letterboxing (score floor 0.005)."""
    predict_images(model, images, batch_size)
    started = time.perf_counter()
    predict_images(model, images, batch_size)
    return round(len(images) / (time.perf_counter() - started), 1)


def scores(model: DarknetModel, samples: list, size: int) -> dict:
    images = DetectionImages(samples, size, size)
    report = evaluate(predict_images(model, images), truths_in_pixels(images), len(CLASSES), list(CLASSES))
    return {"map50": round(report["map50"], 4), "map50_95": round(report["map50_95"], 4),
            "ap50": {name: round(report["per_class"][name]["ap50"], 4) for name in CLASSES}}


def speed_figures(data: dict, recipe: dict) -> dict:
    """Stock width at 256, batch 16, and the recipe's network (untrained: speed only)."""
    figures = {"load_before": load_average()}
    stock, mine = cfg(256, 1.0), cfg(recipe["size"], recipe["width"], data["train"])
    figures["train_img_s_stock_256_b16"] = train_speed(stock, data["train"])
    figures["train_img_s_recipe_b16"] = train_speed(mine, data["train"])
    figures["train_img_s_stock_256_b16_bf16"] = train_speed(stock, data["train"], amp="bf16")
    figures["train_img_s_recipe_b16_bf16"] = train_speed(mine, data["train"], amp="bf16")
    size, batch = recipe["size"], data["test"][:16]
    figures["forward_img_s_stock_256_b16"] = forward_speed(DarknetModel(stock), DetectionImages(batch, 256, 256))
    figures["forward_img_s_recipe_b16"] = forward_speed(DarknetModel(mine), DetectionImages(batch, size, size))
    figures["load_after"] = load_average()
    return figures


def train_recipe(data: dict, recipe: dict, settings: DetectorSettings, out: Path) -> dict:
    sections = cfg(recipe["size"], recipe["width"], data["train"])
    torch.manual_seed(0)
    model = DarknetModel(sections)
    init_head_priors(model, sum(len(s.classes) for s in data["train"]) / len(data["train"]))
    figures = {"params": count_parameters(model), "bflops": round(darknet_bflops(sections), 3),
               "load_before": load_average()}
    started = time.perf_counter()
    fit = train_detector(model, data["train"], data["val"], settings, 0, out / "detector.pt",
                         f"bench-{json.dumps(recipe, sort_keys=True)}-{settings}")
    figures["train_wall_s"] = round(time.perf_counter() - started, 1)
    figures["train_step_s"] = round(fit.train_seconds, 1)
    figures["train_img_s"] = round(fit.images_per_second, 1)
    figures["resumed_from"] = fit.resumed_from
    figures["best_epoch"], figures["val_map50_history"] = fit.best_epoch, fit.history["val_map50"]
    figures["loss_history"] = [round(v, 2) for v in fit.history["loss"]]
    figures["load_after"] = load_average()
    size = recipe["size"]
    figures["forward_img_s_b16"] = forward_speed(model, DetectionImages(data["test"][:16], size, size))
    figures["predict_img_s_b16"] = predict_speed(model, DetectionImages(data["test"], size, size))
    figures["lab_test"] = scores(model, data["test"], size)
    figures["shifted"] = scores(model, data["shifted"], size)
    (out / "recipe.cfg").write_text(model.cfg_text())
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("datasets/detector-bench"))
    parser.add_argument("--out", type=Path, default=Path("/tmp/detector-bench"))
    parser.add_argument("--only", choices=("speed", "train"), default=None)
    parser.add_argument("--epochs", type=int, default=TRAIN.epochs)
    parser.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads or len(os.sched_getaffinity(0)))
    data = datasets(args.data, RECIPE, seed=1)
    print(f"recipe: {RECIPE}", flush=True)
    if args.only != "train":
        print(json.dumps({"speed": speed_figures(data, RECIPE)}, indent=1), flush=True)
    if args.only != "speed":
        settings = DetectorSettings(**{**TRAIN.__dict__, "epochs": args.epochs, "threads": args.threads})
        print(f"settings: {settings}", flush=True)
        print(json.dumps({"train": train_recipe(data, RECIPE, settings, args.out)}, indent=1), flush=True)


if __name__ == "__main__":
    main()
