"""The YOLOv3-tiny detector pipeline of seed 001, one function per CLI command.

    data   render bin-picking scenes, convert Labelme/COCO (--convert SRC),
           or check a YOLO folder (data.path)                             -> <out>/data/
    train  the Darknet cfg, edited (classes, size, width, anchors), trained;
           the result also as Darknet cfg + .weights and ONNX           -> <out>/train/
    anchors  k-means anchors for the training boxes (model.anchors: kmeans uses them)
                                                                         -> <out>/anchors/
    prune  seed 001's TYDET: head contributions, drop heads, prune channels by the
           BN layers' a and b, fine-tune; the smaller Darknet model     -> <out>/prune/
    eval   mAP@0.5 (Darknet's rules), COCO mAP@[.5:.95], per class, PR curves, of the
           pruned model if the recipe prunes, on the test split or --data DIR
                                                                         -> <out>/eval[-DIR]/
    quantize  the eval'd model in the accelerator's dynamic fixed point   -> <out>/quantize/
    qat       that graph fine-tuned in its own arithmetic (qat.epochs)     -> <out>/qat/
    export    weights.bin + index, block-RAM images, C header, vectors     -> <out>/export/
    verify    bit-true mAP from the exported files, SQNR per layer, gate   -> <out>/verify[-DIR]/
    run    data + train (+ prune) + eval + quantize (+ qat) + export + verify

quantize, qat, export and verify are the shared deployment stages (`pipelines/deployment.py`),
through this family's adapter (`pipelines/detector_deployment.py`).

Every stage of the network reads and writes the one model description: the Darknet cfg
(`toolchain/models/darknet_cfg.py`) with its weights. Each stage records the keys and earlier
results it was made from (`STAGES`, in pipelines/detector_folder.py; see
toolchain/provenance.py) and checks those it reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from toolchain import artifacts, gate, plots, provenance, run_lock
from toolchain.compress import bn_prune
from toolchain.compress.degrade import degrade
from toolchain.data import anchors as anchor_fit
from toolchain.data import bin_scenes, coco_labels, labelme_labels, yolo_labels, yolo_writer
from toolchain.data.bin_scenes import SPLITS
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.image_folder import split_order
from toolchain.errors import RunFailure, UserError
from toolchain.messages import say
from toolchain.metrics.detection import without_curves
from toolchain.models import darknet, darknet_cfg
from toolchain.evaluation.detector import evaluate_images, head_contributions
from toolchain.pipelines import deployment, family_commands
from toolchain.pipelines.detector_deployment import DEPLOYMENT
from toolchain.pipelines.detector_folder import (STAGES, dataset_root, evaluation_set, images_of, load_model,
                                                model_limits, model_stage, prunes, read_split)
from toolchain.pipelines.detector_schema import SCHEMA
from toolchain.train import checkpoint
from toolchain.train.device import checked_device
from toolchain.train.detector import detector_settings, init_head_priors, train_detector

__all__ = ["SCHEMA", "COMMANDS"]

_MODEL_FILES = ("model.cfg", "model.weights", "model.onnx")   # last.pt is checked as a checkpoint first


def _relative_to_recipe(recipe, path: str) -> Path:
    path = Path(path)
    return path if path.is_absolute() else recipe.source.parent / path


def data(recipe, out: Path, convert: Path | None = None) -> str:
    folder = out / "data"
    problems: list[str] = []
    outputs = ()
    if convert is not None:
        card = _convert(recipe, Path(convert), folder / "dataset", problems)
        outputs = provenance.dataset_records(folder, "dataset")
    elif recipe.data.path:
        root = Path(recipe.data.path)
        counts = {split: len(read_split(recipe, root, split, split == "train", problems))
                  for split in SPLITS}
        card = {"source": str(root), "names": yolo_labels.yolo_names(root), "images": counts}
    else:
        s = recipe.data.scenes
        card = bin_scenes.write_dataset(folder / "dataset", s.count, s.split, recipe.seed, s.width, s.height,
                                        s.style, recipe.workers)
        outputs = provenance.dataset_records(folder, "dataset")
    STAGES.record(folder, "data", recipe, {"card": card, "skipped": len(problems), "problems": problems}, {},
                  outputs)
    root = folder / "dataset" if (convert is not None or not recipe.data.path) else Path(recipe.data.path)
    names = yolo_labels.yolo_names(root)
    skipped = f", {len(problems)} images skipped (listed above)" if problems else ""
    return f"data: YOLO dataset of {len(names)} classes ({', '.join(names)}) at {root}{skipped}"


def _convert(recipe, source: Path, target: Path, problems: list) -> dict:
    """Labelme folder or COCO JSON -> a YOLO dataset, split by data.scenes.split."""
    if source.is_file() and source.suffix == ".json":
        names = coco_labels.coco_names(source)
        samples, found = coco_labels.read_coco(source, source.parent, names, workers=recipe.workers,
                                               max_pixels=recipe.limits.image_pixels)
    elif source.is_dir():
        names = labelme_labels.labelme_names(source)
        samples, found = labelme_labels.read_labelme(source, names, workers=recipe.workers,
                                                     max_pixels=recipe.limits.image_pixels)
    else:
        raise UserError(f"{source}: --convert takes a Labelme folder or a COCO .json file")
    for line in found:
        say(f"skipped {line}")
    problems += found
    if not samples:
        raise UserError(f"{source}: no usable labelled image to convert")
    # Shuffled, then cut by the rule rendered datasets follow (split_counts), so one split
    # setting gives the same counts for converted and rendered data.
    order = np.random.default_rng(recipe.seed).permutation(len(samples))
    parts = split_order(order, recipe.data.scenes.split)
    return yolo_writer.convert_to_yolo({k: [samples[i] for i in v] for k, v in parts.items()}, names, target,
                                       source=str(source))


def _recipe_cfg(recipe) -> list:
    """The recipe's Darknet cfg, which must describe a detector (at least one [yolo] layer)."""
    path = _relative_to_recipe(recipe, recipe.model.cfg)
    sections = darknet_cfg.read_cfg(path)
    if not darknet_cfg.yolo_heads(sections):
        raise UserError(f"{path}: no [yolo] layer; model.cfg must describe a YOLO detector")
    return sections


def anchor_source(recipe) -> str:
    """Where the model's anchors come from: model.anchors, with "auto" the k-means fit for a
    user's folder (its boxes are not the cfg's COCO shapes) and the cfg's for the rendered scenes."""
    if recipe.model.anchors == "auto":
        return "kmeans" if recipe.data.path else "cfg"
    return recipe.model.anchors


def build_model(recipe, names: list[str], train_samples: list) -> tuple[darknet.DarknetModel, dict]:
    """The recipe's cfg edited for this dataset: classes, input size, width, anchors."""
    sections = _recipe_cfg(recipe)
    size = recipe.model.size
    if size % 32:
        raise UserError(f"model.size: {size} is not a multiple of 32 (YOLOv3-tiny downsamples by 32)")
    sections = darknet_cfg.set_classes(sections, len(names))
    sections = darknet_cfg.set_input_size(sections, size, size)
    if recipe.model.width != 1.0:
        sections = darknet_cfg.scale_width(sections, recipe.model.width)
    info = {}
    if anchor_source(recipe) == "kmeans":
        count = len(darknet_cfg.yolo_heads(sections)[0].all_anchors)
        fitted = anchor_fit.dataset_anchors(train_samples, count, size, size, recipe.seed)
        sections = darknet_cfg.set_anchors(sections, fitted.as_cfg_values())
        info["anchors"] = {"sizes": fitted.as_cfg_values(0), "mean_iou": fitted.mean_iou}
    torch.manual_seed(recipe.seed)
    model = darknet.DarknetModel(sections, **model_limits(recipe))
    loaded = 0
    if recipe.model.weights:
        # Darknet's published backbones (yolov3-tiny.conv.15) hold only the first layers.
        path = _relative_to_recipe(recipe, recipe.model.weights)
        loaded = darknet.read_darknet_weights(model, path, partial=True).layers
        info["weights"] = {"file": str(path), "layers": loaded}
    if loaded < len(model.layers):          # the heads start untrained: give them Darknet-like priors
        objects = sum(len(s.classes) for s in train_samples) / max(len(train_samples), 1)
        init_head_priors(model, objects)
        info["objects_per_image"] = objects
    return model, info


def train(recipe, out: Path) -> str:
    folder = out / "train"
    checked_device(recipe.device)
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe))
    STAGES.writable(folder, *_MODEL_FILES, "losses.png", "augment.jpg")
    root = dataset_root(recipe, out)
    names = yolo_labels.yolo_names(root)
    train_samples = read_split(recipe, root, "train")
    val_samples = read_split(recipe, root, "val", required=False)
    if not train_samples:
        raise UserError(f"{root}: the train split has no usable image")
    model, info = build_model(recipe, names, train_samples)
    run_digest = checkpoint.digest({k: recipe.to_dict()[k] for k in ("seed", "model", "data", "train")},
                                   [str(s.image) for s in train_samples])
    _show_augmentation(recipe, model, train_samples, folder / "augment.jpg")
    fit = train_detector(model, train_samples, val_samples, recipe.train.to_dict(), recipe.seed, folder / "last.pt",
                         run_digest, recipe.device)
    if not run_lock.main_process():         # under torchrun, rank 0 alone writes the run's files
        return "train: done on this rank"
    model = model.cpu().eval()
    _write_model(model, folder)
    plots.detector_losses(fit.history, folder / "losses.png")
    metrics = {"epochs": fit.epochs_run, "epochs_planned": fit.epochs_planned, "stop_reason": fit.stop_reason,
               "best_epoch": fit.best_epoch, "best_val_map50": fit.best_map50,
               "images_per_second": fit.images_per_second, "train_seconds": fit.train_seconds,
               "resumed_from": fit.resumed_from, "parameters": darknet.count_parameters(model),
               "bflops": darknet_cfg.darknet_bflops(model.sections), "images": {"train": len(train_samples),
                                                                                 "val": len(val_samples)},
               "history": fit.history, **info}
    STAGES.record(folder, "train", recipe, metrics, inputs, ("model.cfg", "model.weights"),
                  provenance.user_folders(recipe))
    val = f", val mAP50 {fit.best_map50:.4f} (epoch {fit.best_epoch})" if fit.best_map50 is not None else ""
    return (f"train: {fit.epochs_run} of {fit.epochs_planned} epochs ({fit.stop_reason}) on {len(train_samples)} "
            f"images, {fit.images_per_second:.1f} images/s, "
            f"{fit.train_seconds / 60:.1f} min{val}; {metrics['parameters']:,} parameters, "
            f"{metrics['bflops']:.3f} BFLOPs -> {folder}")


AUGMENT_SHOWN = 8          # training images drawn in augment.jpg


def _show_augmentation(recipe, model: darknet.DarknetModel, samples: list, path: Path) -> None:
    """augment.jpg before training: the first training images as epoch 0 augments them (the
    draws training makes, from the seed, the epoch and the image), boxes drawn, at network size."""
    if not run_lock.main_process():
        return
    shown = DetectionImages(samples[:AUGMENT_SHOWN], model.net_width, model.net_height,
                            detector_settings(recipe.train.to_dict()).augment(), recipe.seed,
                            max_pixels=recipe.limits.image_pixels)
    drawn = [shown[i] for i in range(len(shown))]
    plots.augmented_batch([image for image, _ in drawn], [labels for _, labels in drawn], path)


def _write_model(model: darknet.DarknetModel, folder: Path) -> None:
    """The model as Darknet files (what later stages and Darknet itself read) and as ONNX."""
    artifacts.write_text(folder / "model.cfg", model.cfg_text())
    darknet.write_darknet_weights(model, folder / "model.weights")
    darknet.export_onnx(model, folder / "model.onnx")


def prune(recipe, out: Path) -> str:
    """Seed 001's TYDET: drop the heads that do not contribute, prune channels by the BN layers, fine-tune."""
    if not prunes(recipe):
        raise UserError(f"{recipe.source}: prune: nothing to do; set prune.drop_heads, prune.auto_drop_below "
                        f"or prune.rule")
    folder = out / "prune"
    checked_device(recipe.device)
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe), "train")
    STAGES.writable(folder, *_MODEL_FILES, "thresholds.png", "channels.png")
    trained, names = load_model(recipe, out, "train")
    root = dataset_root(recipe, out)
    train_samples, test_samples = read_split(recipe, root, "train"), read_split(recipe, root, "test")
    val_samples = read_split(recipe, root, "val", required=False) or train_samples
    p = recipe.prune
    table = head_contributions(trained, images_of(recipe, val_samples, trained), names, recipe.eval.conf,
                               recipe.eval.nms_iou, recipe.eval.threshold, recipe.device)
    for row in table:
        say(f"  heads {'+'.join(map(str, row.heads))} ({row.grid}): val mAP@0.5 {row.map50:.4f}"
            + (f", removing it costs {row.drop_map50:+.4f}" if row.drop_map50 is not None else ""))
    dropped = sorted(p.drop_heads)
    if p.auto_drop_below is not None:
        cheap = [row for row in table[:-1] if row.drop_map50 < p.auto_drop_below]
        if len(cheap) == len(table) - 1:        # never all: the head that finds most alone stays
            cheap.remove(max(cheap, key=lambda row: row.map50))
        dropped = sorted(row.heads[0] for row in cheap)
    degraded = degrade(trained, dropped, **model_limits(recipe)) if dropped else trained
    pruned, channels = degraded, None
    if p.rule != "none":
        options = {"threshold_area": p.area, "b_limit": p.b_limit} if p.rule == "ab" else {"percentile": p.percentile,
                                                                                              "scope": p.scope}
        pruned, channels = bn_prune.prune(degraded, p.rule, min_channels=p.min_channels, multiple=p.multiple,
                                          **options)
    stages = {"trained": trained, "degraded": degraded, "pruned": pruned}
    scores = {name: map_scores(recipe, model, test_samples, names) for name, model in stages.items()}
    few = val_samples[:4]
    border = bn_prune.border_effect(degraded, pruned, images_of(recipe, few, pruned).batch(range(len(few)))[0]) \
        if channels else None

    fit = None
    if p.epochs:
        run_digest = checkpoint.digest({k: recipe.to_dict()[k] for k in ("seed", "model", "data", "train", "prune")},
                                       [str(s.image) for s in train_samples])
        fit = train_detector(pruned, train_samples, val_samples, fine_tune_settings(recipe), recipe.seed,
                             folder / "last.pt", run_digest, recipe.device, teacher=degraded)
    if not run_lock.main_process():
        return "prune: done on this rank"
    pruned = pruned.cpu().eval()
    _write_model(pruned, folder)
    scores["fine_tuned"] = map_scores(recipe, pruned, test_samples, names) if fit else scores["pruned"]
    if channels:
        plots.prune_thresholds(channels["layers"], p.rule, folder / "thresholds.png")
        plots.channels_per_layer(channels["layers"], folder / "channels.png")
    metrics = {
        "heads": [row._asdict() for row in table], "dropped_heads": dropped,
        "parameters": {name: darknet.count_parameters(m) for name, m in stages.items()},
        "bflops": {name: darknet_cfg.darknet_bflops(m.sections) for name, m in stages.items()},
        "test": scores, "border_effect": border,
        "channels": {str(i): {"before": layer["before"], "after": layer["after"]}
                     for i, layer in (channels or {"layers": {}})["layers"].items()},
        "fine_tune": {"epochs": fit.epochs_run, "epochs_planned": fit.epochs_planned, "stop_reason": fit.stop_reason,
                      "best_epoch": fit.best_epoch, "resumed_from": fit.resumed_from,
                      "history": fit.history} if fit else None,
    }
    failure = gate.check_metric("pruned test mAP@0.5", scores["fine_tuned"]["map50"], "the trained model",
                                scores["trained"]["map50"], recipe.gate.min_map50, "gate.min_map50",
                                recipe.gate.max_drop)
    metrics["gate"] = {"passed": failure is None, "reason": failure, **recipe.gate.to_dict()}
    STAGES.record(folder, "prune", recipe, metrics, inputs, ("model.cfg", "model.weights"))
    share = metrics["parameters"]["pruned"] / metrics["parameters"]["trained"]
    line = (f"prune: dropped heads {dropped or 'none'}, {metrics['parameters']['trained']:,} -> "
            f"{metrics['parameters']['pruned']:,} parameters ({share:.1%}), test mAP@0.5 trained "
            f"{scores['trained']['map50']:.4f}, degraded {scores['degraded']['map50']:.4f}, pruned "
            f"{scores['pruned']['map50']:.4f}, fine-tuned {scores['fine_tuned']['map50']:.4f} -> {folder}")
    if failure:
        say(line)
        raise RunFailure(f"gate: {failure}")
    return line


def fine_tune_settings(recipe) -> dict:
    """The training settings of the pruned model: prune.epochs (not train.images) at prune.lr_scale x
    train.lr, no warm-up, no sparsity penalty, prune.distill's weight of distillation from the
    unpruned model; train.patience stops it on a plateau as training."""
    p = recipe.prune
    return recipe.train.to_dict() | {"epochs": p.epochs, "images": 0, "lr": recipe.train.lr * p.lr_scale,
                                     "warmup_epochs": 0.0, "sparsity": 0.0, "distill": p.distill}


def map_scores(recipe, model: darknet.DarknetModel, samples: list, names: list[str]) -> dict:
    report = evaluate_images(model, images_of(recipe, samples, model), names, recipe.eval.conf, recipe.eval.nms_iou,
                             recipe.eval.threshold, recipe.device).report
    return {"map50": report["map50"], "map50_95": report["map50_95"]}


def anchors(recipe, out: Path) -> str:
    """K-means anchors for the training boxes at the network size, beside the cfg's own."""
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe))
    root = dataset_root(recipe, out)
    samples = read_split(recipe, root, "train")
    size = recipe.model.size
    sections = darknet_cfg.set_input_size(_recipe_cfg(recipe), size, size)
    count = len(darknet_cfg.yolo_heads(sections)[0].all_anchors)
    shapes = anchor_fit.box_shapes(samples, size, size)
    fitted = anchor_fit.kmeans_anchors(shapes, count, recipe.seed)
    stock = np.asarray(darknet_cfg.yolo_heads(sections)[0].all_anchors, float).reshape(-1, 2)
    stock_iou = anchor_fit.mean_iou(shapes, stock)
    line = "anchors = " + ",  ".join(f"{w:g},{h:g}" for w, h in np.round(fitted.sizes).reshape(-1, 2))
    metrics = {"boxes": int(len(shapes)), "size": size, "anchors": fitted.as_cfg_values(0),
               "mean_iou": fitted.mean_iou, "cfg_anchors_mean_iou": stock_iou, "cfg_line": line}
    STAGES.record(out / "anchors", "anchors", recipe, metrics, inputs)
    say(line)
    return (f"anchors: {count} k-means anchors for {len(shapes)} training boxes at {size} px: mean IoU "
            f"{fitted.mean_iou:.3f} (the cfg's: {stock_iou:.3f}) -> {out / 'anchors'}")


def evaluate(recipe, out: Path, data_dir: Path | None = None) -> str:
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe, data_dir), model_stage(recipe))
    model, names = load_model(recipe, out)
    samples, skipped, suffix, what = evaluation_set(recipe, out, names, data_dir)
    folder = out / f"eval{suffix}"
    images = images_of(recipe, samples, model)
    report, found, truths = evaluate_images(model, images, names, recipe.eval.conf, recipe.eval.nms_iou,
                                            recipe.eval.threshold, recipe.device)
    plots.pr_curves(report, folder / "pr_curves.png", f"{what}: mAP@0.5 {report['map50']:.3f}")
    plots.detection_examples(samples[:recipe.eval.draw], found, truths, names, folder / "examples.jpg",
                             recipe.eval.threshold, max_pixels=recipe.limits.image_pixels)
    # Skipped images are reported and counted, never scored as images with nothing found.
    metrics = {"data": what, "images": len(samples), "skipped": len(skipped), "problems": skipped[:50],
               **without_curves(report)}
    STAGES.record(folder, "eval", recipe, metrics, inputs)
    map50_95 = f"{report['map50_95']:.4f}" if report["map50_95"] is not None else "n/a (no labelled boxes)"
    return (f"eval: {what} mAP@0.5 {report['map50']:.4f}, mAP@[.5:.95] {map50_95}, "
            f"precision {report['precision'] or 0:.3f} recall {report['recall'] or 0:.3f} at "
            f"{recipe.eval.threshold} on {len(samples)} images"
            + (f" ({len(skipped)} skipped)" if skipped else "") + f" -> {folder}")


def _not_run(recipe) -> tuple:
    """What `run` leaves out: anchors (train fits its own where model.anchors asks), prune unless the recipe prunes."""
    return ("anchors",) + (() if prunes(recipe) else ("prune",))


COMMANDS = family_commands.commands({"data": data, "anchors": anchors, "train": train, "prune": prune,
                                     "eval": evaluate, **deployment.commands(DEPLOYMENT)}, _not_run)
