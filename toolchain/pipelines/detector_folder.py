"""A detector run folder read back: its dataset's splits, its models, the images they see.

The stages of `pipelines/detector.py` and its deployment adapter
(`pipelines/detector_deployment.py`) both read a run folder the same way: `STAGES` says
which recipe keys and earlier stages decided each result, `load_model` reads the model
that later stages use (the pruned one where the recipe prunes), `evaluation_set` is the
test split or a user's `--data DIR`.
"""

from __future__ import annotations

import functools
from pathlib import Path

from toolchain import provenance
from toolchain.data import yolo_labels
from toolchain.data.detection_batches import DetectionImages
from toolchain.errors import UserError, require_measured
from toolchain.messages import say
from toolchain.models import darknet, darknet_cfg
from toolchain.pipelines import family_commands

# The recipe keys that decide each stage's result (each includes those of the stages it reads).
_TRAIN = ("seed", "data", "model", "train")
# prune's head table (and so auto_drop_below's choice) is scored with the eval settings.
_PRUNE = _TRAIN + ("prune", "eval.conf", "eval.nms_iou", "eval.threshold")
_QUANTIZE = _PRUNE + ("quantize",)
STAGES = provenance.Stages({"data": ("seed", "data"), "train": _TRAIN, "prune": _PRUNE, "eval": _PRUNE + ("eval",),
                            "quantize": _QUANTIZE, "qat": _QUANTIZE + ("qat",),
                            "export": _QUANTIZE + ("qat", "export"),
                            "verify": _QUANTIZE + ("qat", "export", "verify", "gate", "eval"),
                            "anchors": ("seed", "data", "model.cfg", "model.size")},
                           ignored=("train.threads", "train.checkpoint_every", "qat.checkpoint_every"))


def prunes(recipe) -> bool:
    """Whether the recipe compresses the trained model (then eval, and later stages, use the pruned one)."""
    p = recipe.prune
    return bool(p.drop_heads) or p.auto_drop_below is not None or p.rule != "none"


def model_stage(recipe) -> str:
    return "prune" if prunes(recipe) else "train"


dataset_root = functools.partial(family_commands.dataset_root, rendered="dataset")


def read_split(recipe, root: Path, split: str, required: bool = True, problems: list | None = None) -> list:
    """One split's labelled images; every skipped image is printed (and added to `problems`)."""
    try:
        samples, found = yolo_labels.read_yolo(root, split, workers=recipe.workers,
                                               max_pixels=recipe.limits.image_pixels)
    except UserError:
        if required:
            raise
        return []
    for line in found:
        say(f"skipped {line}")
    if problems is not None:
        problems += found
    return samples


def model_limits(recipe) -> dict:
    return {"max_parameters": recipe.limits.model_parameters,
            "max_feature_map_elements": recipe.limits.feature_map_elements}


def images_of(recipe, samples: list, model: darknet.DarknetModel) -> DetectionImages:
    return DetectionImages(samples, model.net_width, model.net_height, max_pixels=recipe.limits.image_pixels)


def load_model(recipe, out: Path, stage: str | None = None) -> tuple[darknet.DarknetModel, list[str]]:
    """The model from its Darknet files (model.cfg + model.weights, float32 as trained) of `stage`
    (train, or prune where the recipe prunes), and its class names from the dataset's data.yaml."""
    folder = out / (stage or model_stage(recipe))
    if not (folder / "model.cfg").exists() or not (folder / "model.weights").exists():
        raise UserError(f"{folder}: no model here (model.cfg, model.weights); run `toolchain {folder.name}` "
                        f"with the same recipe and --out first")
    model = darknet.DarknetModel(darknet_cfg.read_cfg(folder / "model.cfg"), **model_limits(recipe))
    darknet.read_darknet_weights(model, folder / "model.weights")
    names = yolo_labels.yolo_names(dataset_root(recipe, out))
    if len(names) != model.yolo_heads[0].classes:
        raise UserError(f"{dataset_root(recipe, out)}: {len(names)} classes, but the model in {folder} has "
                        f"{model.yolo_heads[0].classes}; evaluate with the dataset it was trained on")
    return model.eval(), names


def evaluation_set(recipe, out: Path, names: list[str], data_dir: Path | None) -> tuple[list, list, str, str]:
    """The test split, or the first of test, val, train of a YOLO folder `data_dir`:
    (samples, skipped image lines, folder suffix "" or `provenance.data_suffix`, what it is in words)."""
    if data_dir is not None:
        root = Path(data_dir)
        split = next((s for s in ("test", "val", "train") if _has_split(root, s)), "test")
        suffix, what = provenance.data_suffix(root), f"{root} ({split})"
        if yolo_labels.yolo_names(root) != names:
            raise UserError(f"{root}: its classes {yolo_labels.yolo_names(root)} are not the model's {names}")
    else:
        root, split = dataset_root(recipe, out), "test"
        suffix, what = "", "test split"
    skipped: list[str] = []
    samples = read_split(recipe, root, split, problems=skipped)
    require_measured(len(samples), f"{root}: the {split} split has no usable image to evaluate on"
                     + (f" ({len(skipped)} skipped, listed above)" if skipped else ""))
    require_measured(sum(len(s.classes) for s in samples), f"{root}: the {split} split's {len(samples)} images hold "
                     f"no labelled box, so there is nothing to find (mAP needs boxes)")
    return samples, skipped, suffix, what


def _has_split(root: Path, split: str) -> bool:
    try:
        yolo_labels.read_yolo(root, split, check_images=False)
        return True
    except UserError:
        return False
