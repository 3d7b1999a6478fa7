"""The YOLOv3-tiny detector pipeline of seed 001, one function per CLI command.

    data   render bin-picking scenes, convert Labelme/COCO (--convert SRC),
           or check a YOLO folder (data.path)                             -> <out>/data/
    train  the Darknet cfg, edited (classes, size, width, anchors), trained;
           the result also as Darknet cfg + .weights and ONNX           -> <out>/train/
    anchors  k-means anchors for the training boxes (model.anchors: kmeans uses them)
                                                                         -> <out>/anchors/
    eval   mAP@0.5 (Darknet's rules), COCO mAP@[.5:.95], per class, PR curves,
           on the test split or on a YOLO folder (--data DIR)            -> <out>/eval[-DIR]/
    run    data + train + eval

Every stage of the network reads and writes the one model description: the Darknet cfg
(`toolchain/models/darknet_cfg.py`) with its weights.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from toolchain import artifacts, plots
from toolchain.data import anchors as anchor_fit
from toolchain.data import bin_scenes, detection_formats
from toolchain.data.bin_scenes import SPLITS
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.image_folder import split_order
from toolchain.errors import UserError
from toolchain.metrics.detection import without_curves
from toolchain.models import darknet, darknet_cfg
from toolchain.models.yolo_postprocess import evaluate_images
from toolchain.pipelines.detector_schema import SCHEMA
from toolchain.pipelines.timing import timed
from toolchain.train import checkpoint
from toolchain.train.device import checked_device
from toolchain.train.detector import init_head_priors, train_detector

__all__ = ["SCHEMA", "COMMANDS"]


def dataset_root(recipe, out: Path) -> Path:
    return Path(recipe.data.path) if recipe.data.path else out / "data" / "dataset"


def _relative_to_recipe(recipe, path: str) -> Path:
    path = Path(path)
    return path if path.is_absolute() else recipe.source.parent / path


def _read_split(root: Path, split: str, workers: int, required: bool = True, problems: list | None = None) -> list:
    """One split's labelled images; every skipped image is printed (and added to `problems`)."""
    try:
        samples, found = detection_formats.read_yolo(root, split, workers=workers)
    except UserError:
        if required:
            raise
        return []
    for line in found:
        print(f"skipped {line}")
    if problems is not None:
        problems += found
    return samples


def data(recipe, out: Path, convert: Path | None = None) -> str:
    folder = out / "data"
    problems: list[str] = []
    if convert is not None:
        card = _convert(recipe, Path(convert), folder / "dataset", problems)
    elif recipe.data.path:
        root = Path(recipe.data.path)
        counts = {split: len(_read_split(root, split, recipe.workers, split == "train", problems))
                  for split in SPLITS}
        card = {"source": str(root), "names": detection_formats.yolo_names(root), "images": counts}
    else:
        s = recipe.data.scenes
        card = bin_scenes.write_dataset(folder / "dataset", s.count, s.split, recipe.seed, s.width, s.height,
                                        s.style, recipe.workers)
    artifacts.record_stage(folder, recipe, {"card": card, "skipped": len(problems), "problems": problems})
    root = folder / "dataset" if (convert is not None or not recipe.data.path) else Path(recipe.data.path)
    names = detection_formats.yolo_names(root)
    skipped = f", {len(problems)} images skipped (listed above)" if problems else ""
    return f"data: YOLO dataset of {len(names)} classes ({', '.join(names)}) at {root}{skipped}"


def _convert(recipe, source: Path, target: Path, problems: list) -> dict:
    """Labelme folder or COCO JSON -> a YOLO dataset, split by data.scenes.split."""
    if source.is_file() and source.suffix == ".json":
        names = detection_formats.coco_names(source)
        samples, found = detection_formats.read_coco(source, source.parent, names, workers=recipe.workers)
    elif source.is_dir():
        names = detection_formats.labelme_names(source)
        samples, found = detection_formats.read_labelme(source, names, workers=recipe.workers)
    else:
        raise UserError(f"{source}: --convert takes a Labelme folder or a COCO .json file")
    for line in found:
        print(f"skipped {line}")
    problems += found
    if not samples:
        raise UserError(f"{source}: no usable labelled image to convert")
    # Shuffled, then cut by the rule rendered datasets follow (split_counts), so one split
    # setting gives the same counts for converted and rendered data.
    order = np.random.default_rng(recipe.seed).permutation(len(samples))
    parts = split_order(order, recipe.data.scenes.split)
    return detection_formats.convert_to_yolo({k: [samples[i] for i in v] for k, v in parts.items()}, names, target,
                                             source=str(source))


def build_model(recipe, names: list[str], train_samples: list) -> tuple[darknet.DarknetModel, dict]:
    """The recipe's cfg edited for this dataset: classes, input size, width, anchors."""
    sections = darknet_cfg.read_cfg(_relative_to_recipe(recipe, recipe.model.cfg))
    size = recipe.model.size
    if size % 32:
        raise UserError(f"model.size: {size} is not a multiple of 32 (YOLOv3-tiny downsamples by 32)")
    sections = darknet_cfg.set_classes(sections, len(names))
    sections = darknet_cfg.set_input_size(sections, size, size)
    if recipe.model.width != 1.0:
        sections = darknet_cfg.scale_width(sections, recipe.model.width)
    info = {}
    if recipe.model.anchors == "kmeans":
        count = len(darknet_cfg.yolo_heads(sections)[0].all_anchors)
        fitted = anchor_fit.dataset_anchors(train_samples, count, size, size, recipe.seed)
        sections = anchor_fit.set_anchors(sections, fitted)
        info["anchors"] = {"sizes": fitted.as_cfg_values(0), "mean_iou": fitted.mean_iou}
    torch.manual_seed(recipe.seed)
    model = darknet.DarknetModel(sections)
    if recipe.model.weights:
        info["weights"] = str(darknet.read_darknet_weights(model, _relative_to_recipe(recipe, recipe.model.weights)))
    else:
        objects = sum(len(s.classes) for s in train_samples) / max(len(train_samples), 1)
        init_head_priors(model, objects)
        info["objects_per_image"] = objects
    return model, info


def train(recipe, out: Path) -> str:
    folder = out / "train"
    checked_device(recipe.device)
    root = dataset_root(recipe, out)
    names = detection_formats.yolo_names(root)
    train_samples = _read_split(root, "train", recipe.workers)
    val_samples = _read_split(root, "val", recipe.workers, required=False)
    if not train_samples:
        raise UserError(f"{root}: the train split has no usable image")
    model, info = build_model(recipe, names, train_samples)
    run_digest = checkpoint.digest({k: recipe.to_dict()[k] for k in ("seed", "model", "data", "train")},
                                   [str(s.image) for s in train_samples])
    fit = train_detector(model, train_samples, val_samples, recipe.train.to_dict(), recipe.seed, folder / "last.pt",
                         run_digest, recipe.device)
    model = model.cpu().eval()
    artifacts.write_text(folder / "model.cfg", model.cfg_text())
    darknet.write_darknet_weights(model, folder / "model.weights")
    darknet.export_onnx(model, folder / "model.onnx")
    plots.detector_losses(fit.history, folder / "losses.png")
    metrics = {"epochs": fit.epochs_run, "best_epoch": fit.best_epoch, "best_val_map50": fit.best_map50,
               "images_per_second": fit.images_per_second, "train_seconds": fit.train_seconds,
               "resumed_from": fit.resumed_from, "parameters": darknet.count_parameters(model),
               "bflops": darknet_cfg.darknet_bflops(model.sections), "images": {"train": len(train_samples),
                                                                                 "val": len(val_samples)},
               "history": fit.history, **info}
    artifacts.record_stage(folder, recipe, metrics)
    val = f", val mAP50 {fit.best_map50:.4f} (epoch {fit.best_epoch})" if fit.best_map50 is not None else ""
    return (f"train: {fit.epochs_run} epochs on {len(train_samples)} images, {fit.images_per_second:.1f} images/s, "
            f"{fit.train_seconds / 60:.1f} min{val}; {metrics['parameters']:,} parameters, "
            f"{metrics['bflops']:.3f} BFLOPs -> {folder}")


def anchors(recipe, out: Path) -> str:
    """K-means anchors for the training boxes at the network size, beside the cfg's own."""
    root = dataset_root(recipe, out)
    samples = _read_split(root, "train", recipe.workers)
    size = recipe.model.size
    sections = darknet_cfg.set_input_size(darknet_cfg.read_cfg(_relative_to_recipe(recipe, recipe.model.cfg)), size, size)
    count = len(darknet_cfg.yolo_heads(sections)[0].all_anchors)
    shapes = anchor_fit.box_shapes(samples, size, size)
    fitted = anchor_fit.kmeans_anchors(shapes, count, recipe.seed)
    stock = np.asarray(darknet_cfg.yolo_heads(sections)[0].all_anchors, float).reshape(-1, 2)
    stock_iou = anchor_fit.mean_iou(shapes, stock)
    line = "anchors = " + ",  ".join(f"{w:g},{h:g}" for w, h in np.round(fitted.sizes).reshape(-1, 2))
    metrics = {"boxes": int(len(shapes)), "size": size, "anchors": fitted.as_cfg_values(0),
               "mean_iou": fitted.mean_iou, "cfg_anchors_mean_iou": stock_iou, "cfg_line": line}
    artifacts.record_stage(out / "anchors", recipe, metrics)
    print(line)
    return (f"anchors: {count} k-means anchors for {len(shapes)} training boxes at {size} px: mean IoU "
            f"{fitted.mean_iou:.3f} (the cfg's: {stock_iou:.3f}) -> {out / 'anchors'}")


def load_model(recipe, out: Path) -> tuple[darknet.DarknetModel, list[str]]:
    """The trained model from its Darknet files (model.cfg + model.weights, float32 as trained)
    and its class names from the data.yaml of the dataset it was trained on."""
    folder = out / "train"
    if not (folder / "model.cfg").exists() or not (folder / "model.weights").exists():
        raise UserError(f"{folder}: no trained model here (model.cfg, model.weights); run `toolchain train` "
                        f"with the same recipe and --out first")
    model = darknet.DarknetModel(darknet_cfg.read_cfg(folder / "model.cfg"))
    darknet.read_darknet_weights(model, folder / "model.weights")
    names = detection_formats.yolo_names(dataset_root(recipe, out))
    if len(names) != model.yolo_heads[0].classes:
        raise UserError(f"{dataset_root(recipe, out)}: {len(names)} classes, but the model in {folder} has "
                        f"{model.yolo_heads[0].classes}; evaluate with the dataset it was trained on")
    return model.eval(), names


def evaluate(recipe, out: Path, data_dir: Path | None = None) -> str:
    model, names = load_model(recipe, out)
    if data_dir is not None:
        root = Path(data_dir)
        split = next((s for s in ("test", "val", "train") if _has_split(root, s)), "test")
        folder, what = out / f"eval-{root.resolve().name}", f"{root} ({split})"
        if detection_formats.yolo_names(root) != names:
            raise UserError(f"{root}: its classes {detection_formats.yolo_names(root)} are not the model's {names}")
    else:
        root, split = dataset_root(recipe, out), "test"
        folder, what = out / "eval", "test split"
    samples = _read_split(root, split, recipe.workers)
    images = DetectionImages(samples, model.net_width, model.net_height)
    report, found, truths = evaluate_images(model, images, names, recipe.eval.conf, recipe.eval.nms_iou,
                                            recipe.eval.threshold, recipe.device)
    plots.pr_curves(report, folder / "pr_curves.png", f"{what}: mAP@0.5 {report['map50']:.3f}")
    plots.detection_examples(samples[:recipe.eval.draw], found, truths, names, folder / "examples.jpg",
                             recipe.eval.threshold)
    metrics = {"data": what, "images": len(samples), **without_curves(report)}
    artifacts.record_stage(folder, recipe, metrics)
    return (f"eval: {what} mAP@0.5 {report['map50']:.4f}, mAP@[.5:.95] {report['map50_95']:.4f}, "
            f"precision {report['precision'] or 0:.3f} recall {report['recall'] or 0:.3f} at "
            f"{recipe.eval.threshold} on {len(samples)} images -> {folder}")


def _has_split(root: Path, split: str) -> bool:
    try:
        detection_formats.read_yolo(root, split, check_images=False)
        return True
    except UserError:
        return False


def run(recipe, out: Path) -> str:
    for stage in ([] if recipe.data.path else [data]) + [train]:
        print(timed(stage, recipe, out))
    return evaluate(recipe, out)


COMMANDS = {"data": data, "anchors": anchors, "train": train, "eval": evaluate, "run": run}
