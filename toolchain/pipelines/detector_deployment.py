"""The detector's adapter to the deployment stages (`pipelines/deployment.py`).

    quantize  the deployed model (the pruned one where the recipe prunes) as the
              accelerator's integer graph (`hw/darknet_accelerator.py`), calibrated on
              `quantize.calibration_images` training images spread over the split
    export    weights.bin with its index, mem/coe/mif images of the layers that fit block
              RAM, the C header, model.cfg (whose [yolo] sections the processor decodes the
              heads by), test vectors (image words in, head words out), manifest.json
    verify    the graph rebuilt from the exported files, run bit-true on the test split or
              --data DIR beside the float model: mAP@0.5 and mAP@[.5:.95] of both and their
              difference, saturation counts, the signal-to-quantization-noise ratio of every
              layer against the float model (where the first large error enters), and the
              profiling plot; the gate on `gate.metric`

Decoding and NMS run in float on the processor side, as in seed 001: the deployed mAP is
the float decode of the engine's head words.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import torch

from toolchain import artifacts, plots
from toolchain.compress import word_lengths
from toolchain.errors import UserError
from toolchain.evaluation.detector import evaluate_images, truths_in_pixels
from toolchain.export import hardware_files, hls_source, layer_vectors, test_vectors
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import leaky
from toolchain.hw import accelerator_cost, darknet_accelerator
from toolchain.messages import say
from toolchain.metrics.detection import evaluate, without_curves
from toolchain.models.darknet_cfg import YoloHead
from toolchain.models.yolo_postprocess import detections
from toolchain.pipelines import deployment
from toolchain.pipelines.detector_folder import (STAGES, dataset_root, evaluation_set, images_of, load_model,
                                                model_stage, read_split)
from toolchain.recipe import Node
from toolchain.train.detector import detector_settings
from toolchain.train.qat import QatTask
from toolchain.train.yolo_loss import YoloLoss

PROFILE_VALUES = 1 << 16        # values per layer drawn in the profiling plot


def spread(count: int, wanted: int) -> list[int]:
    """`wanted` indices spread evenly over 0..count-1 (all of them when there are fewer)."""
    if wanted >= count:
        return list(range(count))
    return [int(i) for i in np.linspace(0, count - 1, wanted).round()]


def yolo_heads(graph: IntegerGraph) -> list[YoloHead]:
    """The heads' decoding, as the graph's meta (from the exported manifest) states it."""
    try:
        return [YoloHead(**{k: tuple(map(tuple, v)) if k in ("anchors", "all_anchors") else
                            tuple(v) if k == "mask" else v for k, v in head["decode"].items()})
                for head in graph.meta["heads"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"the exported graph's heads cannot be decoded ({exc})") from None


class Deployment:
    """The YOLO detector's adapter (see the module text)."""

    stages = STAGES
    quantize_files = ("search.yaml", "search.png")      # where quantize.search runs

    def model_stage(self, recipe) -> str:
        return model_stage(recipe)

    def quantize(self, recipe, out: Path) -> deployment.Quantized:
        model, names = load_model(recipe, out)
        words = calibration_words(recipe, out, model)
        graph, saturated = quantized_graph(model, names, words, recipe.quantize)
        searched, files = None, {}
        if recipe.quantize.search.budget is not None:
            searched, cascade = self._search(recipe, out, model, names, words, graph)
            graph, saturated = quantized_graph(model, names, words, cascade)
            files = {"search.yaml": lambda path: artifacts.write_text(path, _search_yaml(recipe, searched, cascade)),
                     "search.png": lambda path: plots.word_lengths(searched["layers"], searched["budget"], path)}
        weights = sum(p.words.size for name, p in graph.params.items() if name.endswith(".weight"))
        layers = layer_formats(graph)
        metrics = {"calibration": {"images": len(words), "saturated": saturated,
                                   "saturated_total": sum(saturated.values())},
                   "weight_words": int(weights), "layers": layers, "search": searched}
        d = recipe.quantize.default
        line = (f"{sum(1 for row in layers if 'weight' in row)} conv layers, {weights:,} weight words; default "
                f"{d.weight_bits}-bit weights, {d.activation_bits}-bit activations, leaky 0.1 as "
                f"{_slope(graph)}; calibrated on {len(words)} training images, "
                f"{sum(saturated.values())} saturated words")
        if searched:
            before, after = searched["bits_before"], searched["bits_after"]
            line += (f"; word-length search ({len(searched['trials'])} trials, val mAP@0.5 {searched['float']:.4f} "
                     f"float, {searched['deployed']:.4f} deployed): weights {before['weight_bits']:,} -> "
                     f"{after['weight_bits']:,} bits, maps {before['activation_bits']:,} -> "
                     f"{after['activation_bits']:,} bits per image")
        return deployment.Quantized(graph, metrics, line, files)

    def _search(self, recipe, out: Path, model, names, calibration, graph) -> tuple[dict, Node]:
        """The word-length search on `quantize.search.images` val images (compress/word_lengths.py)."""
        s, e = recipe.quantize.search, recipe.eval
        samples = read_split(recipe, dataset_root(recipe, out), "val")
        if not samples:
            raise UserError(f"{dataset_root(recipe, out)}: quantize.search scores its trials on the val split, "
                            f"which has no usable image")
        images = images_of(recipe, [samples[i] for i in spread(len(samples), s.images)], model)
        floating = evaluate_images(model, images, names, e.conf, e.nms_iou, e.threshold, recipe.device).report["map50"]
        truths = truths_in_pixels(images)
        start, words = {}, {}
        for row in layer_formats(graph):
            if "weight" in row:
                name = darknet_accelerator.layer_name(row["layer"])
                weight, output = graph.params[f"{name}.weight"], graph.tensors[row["tensor"]]
                start[name] = {"weight_bits": weight.format.bits, "activation_bits": output.format.bits}
                words[name] = {"weight_bits": int(weight.words.size), "activation_bits": int(np.prod(output.shape))}
        given = recipe.quantize.to_dict()

        def cascade(bits) -> Node:
            layers = {name: {**given["layers"].get(name, {}), **bits[name]} for name in bits}
            return Node({**given, "layers": {**given["layers"], **layers}})

        def score(bits) -> float:
            trial, _ = quantized_graph(model, names, calibration, cascade(bits))
            found, _ = deployed_detections(trial, images, e.conf, e.nms_iou)
            return evaluate(found, truths, len(names), names, e.threshold)["map50"] or 0.0

        def said(row):
            say(f"  search: {row['layer']} {row['key']} {row['bits']}: val mAP@0.5 {row['figure']:.4f} "
                f"({'kept' if row['kept'] else 'over budget'})")

        found = word_lengths.search(start, words, list(s.widths), score, (floating or 0.0) - s.budget, said)
        rows = [{"layer": name, "weight_words": words[name]["weight_bits"],
                 "map_words": words[name]["activation_bits"], "before": start[name], "after": found.layers[name]}
                for name in start]
        searched = {"budget": s.budget, "images": len(images), "float": floating,
                    "deployed": score(found.layers), "trials": found.trials, "layers": rows,
                    "bits_before": word_lengths.memory_bits(start, words),
                    "bits_after": word_lengths.memory_bits(found.layers, words)}
        return searched, cascade(found.layers)

    def qat_task(self, recipe, out: Path, graph: IntegerGraph):
        """The training loss (`YoloLoss`, the train section's box loss) on the heads' real values
        (words x 2^-exp) of plain letterboxed training images; scored by deployed mAP@0.5 on the
        val split, as verify scores the test split, then by the loss there."""
        model, names = load_model(recipe, out)
        root, e = dataset_root(recipe, out), recipe.eval
        train_images = images_of(recipe, read_split(recipe, root, "train"), model)
        val_images = images_of(recipe, read_split(recipe, root, "val"), model)
        if not len(train_images) or not len(val_images):
            raise UserError(f"{root}: qat needs training images to fine-tune on and val images to choose the "
                            f"epoch by ({len(train_images)} and {len(val_images)} here)")
        settings = detector_settings(recipe.train.to_dict())
        criterion = YoloLoss(model.yolo_heads, model.net_width, model.net_height, settings.box_loss,
                             settings.iou_normalizer)
        steps = [graph.tensors[name].format.step for name in graph.outputs]
        val_truths = truths_in_pixels(val_images)

        @functools.cache            # the test split's images, read when first asked for
        def test_images():
            return images_of(recipe, evaluation_set(recipe, out, names, None)[0], model)

        def batch(indices, epoch):
            return ({"image": darknet_accelerator.image_words(train_images, indices)},
                    train_images.rendered(indices)[1])

        def loss(words, targets):
            return criterion([words[name] * step for name, step in zip(graph.outputs, steps)], targets)[0]

        def mean_ap(tuned, images, truths, losses=None):
            found, _ = deployed_detections(tuned, images, e.conf, e.nms_iou, on_heads=losses)
            return evaluate(found, truths, len(names), names, e.threshold)["map50"] or 0.0

        def score(tuned):       # mAP, then (where mAPs tie) the loss on the deployed words
            total = []
            on_heads = lambda indices, raws: total.append(criterion(raws, val_images.rendered(indices)[1])[0]
                                                          * len(indices))
            return mean_ap(tuned, val_images, val_truths, on_heads), -float(sum(total)) / len(val_images)

        def test_inputs():
            images, step = test_images(), engine.chunk_size(graph)
            for start in range(0, len(images), step):
                yield {"image": darknet_accelerator.image_words(images, range(start, min(start + step, len(images))))}

        return QatTask(count=len(train_images), batch=batch, until=frozenset(graph.outputs), loss=loss,
                       score=score, figure="mAP@0.5",
                       test=lambda tuned: mean_ap(tuned, test_images(), truths_in_pixels(test_images())),
                       test_inputs=test_inputs)

    def export(self, recipe, out: Path, graph: IntegerGraph, folder: Path) -> deployment.Exported:
        model, names = load_model(recipe, out)
        artifacts.write_text(folder / "model.cfg", model.cfg_text())
        extra = {"model.cfg": "the Darknet cfg of the deployed model: its [yolo] sections decode the heads"}
        samples, words = [], None
        if recipe.export.test_vectors:
            samples = evaluation_set(recipe, out, names, None)[0][:recipe.export.test_vectors]
            images = images_of(recipe, samples, model)
            words = darknet_accelerator.image_words(images, range(len(images)))
            result = engine.run(graph, {"image": words}, keep=graph.outputs)
            extra |= test_vectors.write_images(folder, words, graph.tensors["image"].format.bits,
                                               [(name, result.words(name), graph.tensors[name].format)
                                                for name in graph.outputs])
        hls, hls_report = None, None
        if recipe.export.hls.enabled:
            try:       # a user's cfg may hold what the source has no layer for (a route of 5 sources)
                problem = hls_source.hls_problem(graph)
                graph = hls_source.with_contract(graph, recipe.export.tiles, recipe.export.hls.pixel_tiles)
            except ValueError as exc:
                problem = str(exc)
            if problem:
                raise UserError(f"export.hls.enabled: {problem}; set export.hls.enabled=false or narrow the layer")
            cases, hls_report = layer_vectors.choose(graph, None if words is None else words[:1],
                                                     recipe.export.hls.vectors, recipe.seed, recipe.export.tiles)
            hls = {"pixel_tiles": list(recipe.export.hls.pixel_tiles), "cases": cases}
        manifest = hardware_files.write(graph, folder, f"{recipe.name}_accelerator", "flat", recipe.export.formats,
                                        recipe.to_dict(), extra, tiles=tuple(recipe.export.tiles),
                                        rom_max_bits=recipe.export.rom_max_bits, hls=hls)
        roms = [name for name, rom in manifest["roms"].items() if "mem" in rom["files"] or "coe" in rom["files"]]
        rows = accelerator_cost.layer_costs(graph, tuple(recipe.export.tiles), recipe.export.bytes_per_cycle)
        total = accelerator_cost.summary(rows, recipe.export.clock_mhz)
        for line in accelerator_cost.table(rows, total):
            say(line)
        estimate = None
        if hls is not None:
            estimate = hls_source.estimate(graph, recipe.export.tiles, recipe.export.hls.pixel_tiles)
            for line in hls_source.resource_lines(estimate):
                say(line)
        metrics = {"tiles": list(recipe.export.tiles), "block_ram_params": roms, "layer_vectors": hls_report,
                   "hls_resources": estimate,
                   "blob_bytes": sum(e["bytes"] for e in manifest.get("blob", {}).get("entries", [])),
                   "cost": {"layers": rows, "total": total}}
        tco, tci = recipe.export.tiles
        line = (f"weights in {tco} x {tci} tiles, {len(roms)} of {len(manifest['roms'])} parameters also as memory "
                f"images (at most {recipe.export.rom_max_bits:,} bits), {len(samples)} test images; "
                f"{total['multiplications']:,} multiplications per image, estimated {total['fps']:.1f} FPS at "
                f"{recipe.export.clock_mhz:g} MHz")
        if hls_report is not None:
            summary = hls_report["summary"]
            line += (f"; HLS source with {hls_report['cases']} layer vectors: {summary['readings_caught']} readings "
                     f"caught, {summary['readings_equivalent']} proven equivalent, {summary['readings_left']} left; "
                     f"{summary['weight_words_caught']:,} of {summary['weight_words']:,} weight words pinned to +-1")
        return deployment.Exported(manifest, metrics, line)

    def read_export(self, recipe, folder: Path) -> IntegerGraph:
        return hardware_files.read(folder, recipe.verify.source)

    def score(self, recipe, out: Path, graph: IntegerGraph, folder_of, data_dir: Path | None) -> deployment.Scored:
        model, names = load_model(recipe, out)
        stated = out / "export" / "model.cfg"         # what the processor decodes the heads by
        if not stated.is_file() or stated.read_text(encoding="utf-8", errors="replace") != model.cfg_text():
            raise UserError(f"{stated}: not the cfg of the model the export was made from (edited after export?); "
                            f"re-run `toolchain export`")
        if graph.meta.get("classes") != names:
            raise UserError(f"{out / 'export'}: the exported graph detects {graph.meta.get('classes')}, the model "
                            f"{names}; re-run `toolchain export`")
        samples, skipped, suffix, what = evaluation_set(recipe, out, names, data_dir)
        folder = folder_of(suffix)
        images = images_of(recipe, samples, model)
        e = recipe.eval
        floating = evaluate_images(model, images, names, e.conf, e.nms_iou, e.threshold, recipe.device)
        found, saturated = deployed_detections(graph, images, e.conf, e.nms_iou)
        deployed = evaluate(found, floating.truths, len(names), names, e.threshold)
        sqnr, profile = layer_sqnr(model, graph, images, range(min(recipe.verify.sqnr_images, len(images))))
        for row in sqnr:            # where the first large error enters
            db = "exact" if row["sqnr_db"] is None else f"{row['sqnr_db']:5.1f} dB"
            say(f"  {row['tensor']:>8} {row['type']:<13} {row['format']:<13} SQNR {db}, "
                f"{row['saturated']} saturated")
        plots.fixed_point_profile(profile, folder / "profile.png")
        plots.pr_curves(deployed, folder / "pr_curves.png", f"deployed, {what}: mAP@0.5 {deployed['map50']:.3f}")
        figures = ("map50", "map50_95")
        report = {
            "data": what, "source": recipe.verify.source, "images": len(samples), "skipped": len(skipped),
            "problems": skipped[:50],
            "float": {k: floating.report[k] for k in (*figures, "precision", "recall")},
            "deployed": {k: deployed[k] for k in (*figures, "precision", "recall")},
            "difference": {k: _minus(deployed[k], floating.report[k]) for k in figures},
            "saturated": saturated, "saturated_total": sum(saturated.values()), "sqnr": sqnr,
            "per_class": without_curves(deployed)["per_class"],
        }
        metric = recipe.gate.metric
        label = {"map50": "deployed mAP@0.5", "map50_95": "deployed mAP@[.5:.95]"}[metric]
        figure = deployment.Gate(label, deployed[metric] or 0.0, floating.report[metric] or 0.0,
                                 recipe.gate.min_deployed, "gate.min_deployed", recipe.gate.max_deployed_drop,
                                 "gate.max_deployed_drop")
        worst = min((row for row in sqnr if row["sqnr_db"] is not None), key=lambda row: row["sqnr_db"], default=None)
        line = (f"{what} deployed mAP@0.5 {deployed['map50']:.4f} (float {floating.report['map50']:.4f}, difference "
                f"{report['difference']['map50']:+.4f}), mAP@[.5:.95] {_text(deployed['map50_95'])} (float "
                f"{_text(floating.report['map50_95'])}), {report['saturated_total']} saturations"
                + (f", lowest SQNR {worst['sqnr_db']:.1f} dB at {worst['tensor']}" if worst else "")
                + f", {len(samples)} images" + (f" ({len(skipped)} skipped)" if skipped else "")
                + f", read from {recipe.verify.source}")
        return deployment.Scored(report, suffix, figure, None, line)


def calibration_words(recipe, out: Path, model) -> np.ndarray:
    """The bytes of `quantize.calibration_images` training images spread over the split, letterboxed."""
    samples = read_split(recipe, dataset_root(recipe, out), "train")
    picked = [samples[i] for i in spread(len(samples), recipe.quantize.calibration_images)]
    return darknet_accelerator.image_words(images_of(recipe, picked, model), range(len(picked)))


def quantized_graph(model, names: list[str], calibration: np.ndarray, quantize) -> tuple[IntegerGraph, dict]:
    """`darknet_accelerator.build_graph`, with what the processor needs to decode the heads in its meta."""
    graph, saturated = darknet_accelerator.build_graph(model, calibration, quantize)
    for head, yolo in zip(graph.meta["heads"], model.yolo_heads):
        head["decode"] = {k: getattr(yolo, k) for k in YoloHead.__dataclass_fields__}
    graph.meta["classes"] = names
    return graph, saturated


def deployed_detections(graph: IntegerGraph, images, conf: float, nms_iou: float, on_heads=None) -> tuple[list, dict]:
    """The engine's head words for every image, decoded and NMS'd in float; saturations per tensor.

    Images go through in chunks (`engine.chunk_size`), keeping only the heads' words; each chunk's
    heads' real values go to `on_heads(indices, raws)` too where it is given."""
    heads = yolo_heads(graph)
    _, net_h, net_w = graph.tensors["image"].shape
    found, saturated = [], {}
    step = engine.chunk_size(graph)
    for start in range(0, len(images), step):
        indices = range(start, min(start + step, len(images)))
        result = engine.run(graph, {"image": darknet_accelerator.image_words(images, indices)}, keep=graph.outputs)
        raws = [torch.from_numpy(graph.tensors[name].format.to_float(result.words(name))).float()
                for name in graph.outputs]
        found += detections(raws, heads, net_w, net_h, [images.letterboxes[i] for i in indices], conf, nms_iou)
        if on_heads is not None:
            on_heads(indices, raws)
        for name, count in result.saturated.items():
            saturated[name] = saturated.get(name, 0) + count
    return found, saturated


def layer_sqnr(model, graph: IntegerGraph, images, indices) -> tuple[list[dict], list[dict]]:
    """Per layer that computes: SQNR in dB of the deployed values against the float model's
    (10 log10 of signal power over error power; None where they are equal), and the rows of
    the profiling plot."""
    indices = list(indices)
    rows, profile = [], []
    if not indices:
        return rows, profile
    layers = [row for row in graph.meta["layers"] if row["op"]]
    result = engine.run(graph, {"image": darknet_accelerator.image_words(images, indices)},
                        keep=[row["tensor"] for row in layers])
    with torch.no_grad():
        floats = model.layer_outputs(images.batch(indices)[0])
    for row in layers:
        fmt = graph.tensors[row["tensor"]].format
        reference = floats[row["index"]].double().numpy()
        error = fmt.to_float(result.words(row["tensor"])) - reference
        signal, noise = float(np.square(reference).sum()), float(np.square(error).sum())
        sqnr = None if noise == 0 else (math.inf if signal == 0 else 10 * math.log10(signal / noise))
        rows.append({"layer": row["index"], "type": row["type"], "tensor": row["tensor"], "format": str(fmt),
                     "sqnr_db": None if sqnr is None or math.isinf(sqnr) else round(sqnr, 2),
                     "saturated": result.saturated.get(row["tensor"], 0)})
        magnitudes = np.abs(reference.reshape(-1))
        magnitudes = magnitudes[magnitudes > 0]
        magnitudes = magnitudes[:: max(1, magnitudes.size // PROFILE_VALUES)]
        profile.append({"layer": row["tensor"], "format": str(fmt), "log2_abs": np.log2(magnitudes),
                        "step": fmt.step, "largest": fmt.max_int * fmt.step})
    return rows, profile


def layer_formats(graph: IntegerGraph) -> list[dict]:
    """Per Darknet layer that computes: its output tensor's format and, for a conv, its params',
    its accumulator's and its hardware form (a fused conv + pool reports the pool's map)."""
    rows = []
    for row in graph.meta["layers"]:
        if not row["op"] and "fused_into" not in row:
            continue
        tensor = row.get("fused_into", row["tensor"])
        entry = {"layer": row["index"], "type": row["type"], "tensor": tensor,
                 "format": str(graph.tensors[tensor].format)}
        name = darknet_accelerator.layer_name(row["index"])
        conv = next((op for op in graph.ops if op.name in (f"{name}.conv", f"{name}.conv_pool")), None)
        if conv is not None:
            attrs = conv.attrs.get("conv", conv.attrs)
            accumulator = conv.attrs.get("accumulator") or str(graph.tensors[conv.output].format)
            entry |= {"weight": str(graph.params[f"{name}.weight"].format),
                      "bias": str(graph.params[f"{name}.bias"].format), "accumulator": accumulator,
                      "conv": attrs.get("algorithm", "direct"), "pool": "fused" if "accumulator" in conv.attrs
                      else "separate", **{k: attrs[k] for k in ("u_bits", "v_bits", "m_bits") if k in attrs}}
        rows.append(entry)
    return rows


def _search_yaml(recipe, searched: dict, cascade: Node) -> str:
    """The searched cascade's `quantize.layers` (the recipe's own entries with the chosen bits), to
    paste or edit: YAML flow maps, one layer a line, the keys set."""
    lines = [f"# quantize.layers chosen by the word-length search of {recipe.name} (quantize.search.budget "
             f"{searched['budget']}: deployed val mAP@0.5 {searched['deployed']:.4f}, float {searched['float']:.4f},",
             f"# on {searched['images']} val images). Paste into a recipe's quantize section and set "
             f"quantize.search.budget: null to quantize with these bits without searching again.",
             "quantize:", "  layers:"]
    for name, entry in cascade.layers.to_dict().items():
        keys = ", ".join(f"{key}: {value}" for key, value in entry.items() if value is not None)
        lines.append(f"    {name}: {{{keys}}}")
    return "\n".join(lines) + "\n"


def _slope(graph: IntegerGraph) -> str:
    op = next((op for op in graph.ops if op.kind == leaky.KIND), None)
    return f"{op.attrs['multiplier']}/2^{op.attrs['shift']}" if op else "none"


def _minus(a, b):
    return None if a is None or b is None else a - b


def _text(value) -> str:
    return "n/a" if value is None else f"{value:.4f}"


DEPLOYMENT = Deployment()
