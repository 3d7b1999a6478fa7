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
    python benchmarks/detector_train_cpu.py train.epochs=8  # a shorter run: any override of the recipe

The networks and the training settings are those of recipes/yolov3-tiny-cpu.yaml, built by
the pipeline's own `build_model` (the stock width is the same recipe with model.width=1.0
and the cfg's anchors); only the data folder is the benchmark's. Datasets are rendered once into --data (default datasets/detector-bench, about a minute)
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

from toolchain import recipe as recipes  # noqa: E402
from toolchain.data.bin_scenes import CLASSES, write_dataset  # noqa: E402
from toolchain.data.detection_batches import DetectionImages  # noqa: E402
from toolchain.data.yolo_labels import read_yolo  # noqa: E402
from toolchain.data.image_folder import split_counts  # noqa: E402
from toolchain.models.darknet import DarknetModel, count_parameters  # noqa: E402
from toolchain.models.darknet_cfg import darknet_bflops  # noqa: E402
from toolchain.evaluation.detector import evaluate_images, predict_images  # noqa: E402
from toolchain.pipelines import SCHEMAS  # noqa: E402
from toolchain.pipelines.detector import build_model  # noqa: E402
from toolchain.train.detector import detector_settings, train_detector  # noqa: E402
from toolchain.train.detector_settings import DetectorSettings  # noqa: E402

CPU_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "yolov3-tiny-cpu.yaml"
SHIFTED_IMAGES = 300        # scenes of the `shifted` style, for the generalisation figure


def cpu_recipe(*overrides: str):
    """The CPU recipe as the CLI reads it, with `key.sub=value` overrides (`model.width=1.0`: stock width)."""
    return recipes.load(CPU_RECIPE, list(overrides), SCHEMAS)


def recipe_model(recipe, train: list) -> DarknetModel:
    """The recipe's network for these training images, built as `toolchain train` builds it."""
    return build_model(recipe, list(CLASSES), train)[0]


def datasets(root: Path, recipe, seed: int) -> dict:
    """train / val / test (lab) and test (shifted) samples, rendered on first use."""
    lab, shifted = root / "lab", root / "shifted"
    scenes = recipe.data.scenes
    counts, width, height = tuple(split_counts(scenes.count, scenes.split).values()), scenes.width, scenes.height
    if not (lab / "data.yaml").exists():
        write_dataset(lab, sum(counts), counts, seed, width, height, "lab", 0)
    if not (shifted / "data.yaml").exists():
        write_dataset(shifted, SHIFTED_IMAGES, (0, 0, 1), seed + 1, width, height, "shifted", 0)
    return {"train": read_yolo(lab, "train")[0], "val": read_yolo(lab, "val")[0], "test": read_yolo(lab, "test")[0],
            "shifted": read_yolo(shifted, "test")[0]}


def load_average() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def train_speed(model: DarknetModel, samples: list, steps: int = 12, batch_size: int = 16, amp: str = "auto") -> float:
    """Images/s of full training steps, second epoch (the first builds oneDNN's kernels)."""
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
    report = evaluate_images(model, DetectionImages(samples, size, size), list(CLASSES)).report
    return {"map50": round(report["map50"], 4), "map50_95": round(report["map50_95"], 4),
            "ap50": {name: round(report["per_class"][name]["ap50"], 4) for name in CLASSES}}


def speed_figures(data: dict, recipe) -> dict:
    """Stock width at the recipe's size, batch 16, and the recipe's network (untrained: speed only)."""
    figures = {"load_before": load_average()}
    stock_recipe = cpu_recipe("model.width=1.0", "model.anchors=cfg")

    def stock():
        return recipe_model(stock_recipe, data["train"])

    def mine():
        return recipe_model(recipe, data["train"])

    figures["train_img_s_stock_b16"] = train_speed(stock(), data["train"])
    figures["train_img_s_recipe_b16"] = train_speed(mine(), data["train"])
    figures["train_img_s_stock_b16_bf16"] = train_speed(stock(), data["train"], amp="bf16")
    figures["train_img_s_recipe_b16_bf16"] = train_speed(mine(), data["train"], amp="bf16")
    size, batch = recipe.model.size, data["test"][:16]
    figures["forward_img_s_stock_b16"] = forward_speed(stock(), DetectionImages(batch, size, size))
    figures["forward_img_s_recipe_b16"] = forward_speed(mine(), DetectionImages(batch, size, size))
    figures["load_after"] = load_average()
    return figures


def train_recipe(data: dict, recipe, out: Path) -> dict:
    model = recipe_model(recipe, data["train"])
    settings = detector_settings(recipe.train.to_dict())
    figures = {"params": count_parameters(model), "bflops": round(darknet_bflops(model.sections), 3),
               "load_before": load_average()}
    started = time.perf_counter()
    fit = train_detector(model, data["train"], data["val"], settings, recipe.seed, out / "detector.pt",
                         f"bench-{json.dumps(recipe.to_dict(), sort_keys=True, default=str)}")
    figures["train_wall_s"] = round(time.perf_counter() - started, 1)
    figures["train_step_s"] = round(fit.train_seconds, 1)
    figures["train_img_s"] = round(fit.images_per_second, 1)
    figures["resumed_from"] = fit.resumed_from
    figures["best_epoch"], figures["val_map50_history"] = fit.best_epoch, fit.history["val_map50"]
    figures["loss_history"] = [round(v, 2) for v in fit.history["loss"]]
    figures["load_after"] = load_average()
    size = recipe.model.size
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
    parser.add_argument("overrides", nargs="*", metavar="key.sub=value",
                        help="overrides of recipes/yolov3-tiny-cpu.yaml, e.g. train.epochs=8")
    args = parser.parse_args()
    recipe = cpu_recipe(*args.overrides)
    torch.set_num_threads(recipe.train.threads or len(os.sched_getaffinity(0)))
    data = datasets(args.data, recipe, seed=1)
    print(f"recipe: {CPU_RECIPE} {' '.join(args.overrides)}", flush=True)
    if args.only != "train":
        print(json.dumps({"speed": speed_figures(data, recipe)}, indent=1), flush=True)
    if args.only != "speed":
        args.out.mkdir(parents=True, exist_ok=True)
        print(json.dumps({"train": train_recipe(data, recipe, args.out)}, indent=1), flush=True)


if __name__ == "__main__":
    main()
