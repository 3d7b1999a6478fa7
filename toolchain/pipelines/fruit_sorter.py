"""The fruit sorter of seed 002, one function per CLI command.

    data      render sorting-platform scene pairs (or check the user's folder)  -> <out>/data/
    train     the integer front end on every scene (features/), the threshold classifier's
              intervals from the training split, its table (the paper's Tables 2 and 3),
              confusion and per-kind accuracy (Table 5), the cv2.ml baselines  -> <out>/train/
    eval      the trained classifier on the test split or --data DIR           -> <out>/eval[-DIR]/
    quantize  the intervals as threshold ROMs in the classifier's integer graph -> <out>/quantize/
    export    ROM images (COE/MEM/MIF), C header, VHDL package, test vectors,
              the manifest with the front end's arithmetic                    -> <out>/export/
    verify    the classifier rebuilt from the exported files, bit-true beside the
              trained one on the test split or --data DIR; then the gate       -> <out>/verify[-DIR]/
    run       all of them in order

quantize, export and verify are the shared deployment stages (`pipelines/deployment.py`);
`Deployment` below is this family's adapter to them. Accuracy is over every labelled fruit:
a fruit the front end finds in no object, or merges with another into one object, counts
as an error (the sorter would not pick it right). The error rate also counts every extra
object (one holding no fruit: a shadow, a fragment of a pale fruit), over fruits plus extras.
"""

from __future__ import annotations

import functools
from collections import Counter
from pathlib import Path

import numpy as np

from toolchain import artifacts, plots, provenance
from toolchain.data import fruit_scenes
from toolchain.data.image_folder import split_order
from toolchain.errors import UserError, require_measured
from toolchain.export import hardware_files, test_vectors
from toolchain.features import fruit_dataset
from toolchain.features.fruit_dataset import FEATURES, FrontEnd
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import fruit_classifier
from toolchain.messages import say
from toolchain.metrics.classification import MISS, classification_report
from toolchain.pipelines import deployment
from toolchain.pipelines.fruit_schema import SCHEMA
from toolchain.pipelines import family_commands
from toolchain.models import threshold_classifier as tc
from toolchain.train.threshold_classifier import fit_intervals
from toolchain.train.feature_baselines import DecisionTree, NearestNeighbours

__all__ = ["SCHEMA", "COMMANDS"]

_DATA = ("seed", "data.path", "data.kinds", "data.scenes")
_TRAIN = _DATA + ("data.split", "features", "train", "quantize.feature_bits")   # it trains on bus words
_QUANTIZE = _TRAIN + ("quantize",)
STAGES = provenance.Stages({
    "data": _DATA, "train": _TRAIN, "eval": _TRAIN, "quantize": _QUANTIZE,
    "export": _QUANTIZE + ("export",), "verify": _QUANTIZE + ("export", "verify", "gate"),
})

# The paper's Table 5: fruits recognised of 100 per kind (its robustness test).
PAPER_TABLE5 = {"red_apple": 0.99, "green_apple": 1.00, "banana": 0.99, "yellow_mango": 0.98, "green_mango": 0.97,
                "green_pear": 0.98, "yellow_pear": 0.93, "orange": 1.00, "dragon_fruit": 0.98, "grape": 0.96,
                "kiwifruit": 0.98, "fig": 0.96, "mangosteen": 0.97}
PAPER_ACCURACY = 0.9769
# Features printed as fractions in the table (their words carry features.fraction_bits).
_FRACTIONS = ("roundness", "eccentricity", "ratio")


dataset_root = functools.partial(family_commands.dataset_root, rendered="scenes")


def front_end(recipe) -> FrontEnd:
    return FrontEnd(**{k: tuple(v) if isinstance(v, list) else v for k, v in recipe.features.to_dict().items()})


def split_scenes(recipe, root: Path) -> dict[str, list[str]]:
    """train / val / test scene names: the scenes shuffled by the seed, cut by data.split."""
    names = fruit_dataset.scene_names(root)
    order = np.random.default_rng(recipe.seed).permutation(len(names))
    return {split: sorted(names[i] for i in index) for split, index in split_order(order, recipe.data.split).items()}


def test_scenes(recipe, out: Path) -> tuple[Path, list[str]]:
    """The test split: (its folder, its scene names): every scene of data.test_path where the
    recipe sets one, else the test part of `split_scenes`."""
    if recipe.data.test_path:
        root = Path(recipe.data.test_path)
        return root, fruit_dataset.scene_names(root)
    root = dataset_root(recipe, out)
    return root, split_scenes(recipe, root)["test"]


def _rows(recipe, root: Path, scenes: list[str] | None = None) -> fruit_dataset.Rows:
    """The integer front end on `scenes` (default: every scene) of `root`; skipped scenes printed."""
    rows = fruit_dataset.labelled_rows(root, list(recipe.data.kinds), front_end(recipe), scenes,
                                       max_pixels=recipe.limits.image_pixels, workers=recipe.workers)
    for line in (fruit_dataset.skipped_lines(rows.skipped)
                 + fruit_dataset.unknown_kind_lines(rows.unknown, list(recipe.data.kinds))):
        say(line)
    return rows


def _scored(rows: fruit_dataset.Rows, predicted: np.ndarray, kinds: list[str]) -> dict:
    """The classification report over every labelled fruit (a row's class, or a miss for each
    fruit that has no row of its own: found in no object, or merged with another), and the
    sorter's error rate: every fruit not named right and every extra object (one that holds no
    fruit's centre: a shadow, a fragment, which a real sorter would act on too), over fruits
    plus extra objects."""
    labels = np.concatenate([rows.labels, rows.missed_labels])
    answers = np.concatenate([np.asarray(predicted, np.int64), np.full(len(rows.missed_labels), MISS)])
    report = classification_report(labels, answers, kinds)
    extra = len(rows.unlabelled)
    judged = report["count"] + extra
    report["extra_objects"] = extra
    report["error_rate"] = (report["count"] - report["correct"] + extra) / judged if judged else None
    return report


def _errors(report: dict) -> str:
    """The headline's error part: the error rate over fruits and extra objects, and the extras."""
    rate = "n/a" if report["error_rate"] is None else f"{report['error_rate']:.4f}"
    return f"error rate {rate} ({report['extra_objects']} extra objects)"


def _front_end_counts(rows: fruit_dataset.Rows) -> dict:
    return {"scenes": rows.scenes_read, "objects_scored": int(len(rows.labels)),
            "missed_fruits": len(rows.misses), "extra_objects": len(rows.unlabelled),
            "unknown_kinds": fruit_dataset.unknown_kind_counts(rows.unknown),
            "skipped_scenes": len(rows.skipped), "missed": rows.misses[:50], "skipped": rows.skipped[:50]}


def data(recipe, out: Path) -> str:
    folder = out / "data"
    outputs = ()
    kinds = list(recipe.data.kinds)
    if recipe.data.path:
        root = Path(recipe.data.path)
        problems, per_kind, unknown = [], Counter(), []
        names = fruit_dataset.scene_names(root)
        for name in names:
            try:
                truth, _, _ = fruit_dataset.read_scene(root / name, kinds, recipe.limits.image_pixels)
            except (UserError, OSError) as exc:
                problems.append(f"{root / name}: {exc}")
                continue
            per_kind.update(t["kind"] for t in truth if t["kind"] in kinds)
            unknown += [(name, t["kind"]) for t in truth if t["kind"] not in kinds]
        for line in fruit_dataset.skipped_lines(problems) + fruit_dataset.unknown_kind_lines(unknown, kinds):
            say(line)
        metrics = {"source": str(root), "scenes": len(names) - len(problems), "skipped": len(problems),
                   "problems": problems[:200], "objects": {k: per_kind.get(k, 0) for k in kinds},
                   "unknown_kinds": fruit_dataset.unknown_kind_counts(unknown)}
    else:
        s = recipe.data.scenes
        root = folder / "scenes"
        card = fruit_scenes.write_dataset(root, s.count, recipe.seed, s.width, s.height, s.style, kinds,
                                          tuple(s.per_scene), s.touching, recipe.workers)
        metrics = {"source": str(root), "scenes": s.count, "skipped": 0, "objects": card["objects"], "card": card}
        outputs = provenance.dataset_records(folder, "scenes")
    STAGES.record(folder, "data", recipe, metrics, {}, outputs)
    skipped = f" ({metrics['skipped']} skipped, listed above)" if metrics["skipped"] else ""
    return (f"data: {metrics['scenes']} scene pairs, {sum(metrics['objects'].values())} fruits of {len(kinds)} "
            f"kinds at {root}{skipped}")


def _bus(recipe, values: np.ndarray) -> np.ndarray:
    """Feature rows as the classifier's bus carries them (a value above the largest word is that
    word): the classifier is trained and scored on these, as the hardware sees them."""
    return fruit_classifier.feature_words(values, recipe.quantize.feature_bits)


def _table(intervals: tc.Intervals, fraction_bits: int) -> list[str]:
    return tc.table(intervals, {f: 1 << fraction_bits for f in _FRACTIONS})


def train(recipe, out: Path) -> str:
    folder = out / "train"
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe))
    STAGES.writable(folder, "classifier.json", "features.npz", "confusion.png")
    root = dataset_root(recipe, out)
    kinds = list(recipe.data.kinds)
    split = split_scenes(recipe, root)
    rows = {name: _rows(recipe, root, scenes) for name, scenes in split.items() if name != "test"}
    rows["test"] = _rows(recipe, *test_scenes(recipe, out))
    train_rows = rows["train"]
    if not train_rows.scenes_read:
        raise UserError(f"{root}: no usable scene in the training split ({len(train_rows.skipped)} skipped, listed "
                        f"above)")
    empty = [k for i, k in enumerate(kinds) if not np.any(train_rows.labels == i)]
    if empty:
        raise UserError(f"{root}: the training split ({len(split['train'])} scenes) has no fruit of "
                        f"{', '.join(empty)} that the front end finds alone; add scenes or change data.kinds")
    t = recipe.train
    fitted = fit_intervals(_bus(recipe, train_rows.values), train_rows.labels, kinds, list(FEATURES), t.trim, t.margin,
                    t.rule, t.bounds, t.passes, top=(1 << recipe.quantize.feature_bits) - 1)
    classifier = {"fraction_bits": recipe.features.fraction_bits,
                  "front_end": fruit_classifier.front_end(front_end(recipe))["settings"], **fitted.to_dict()}
    artifacts.write_json(folder / "classifier.json", classifier)
    artifacts.write_with(folder / "features.npz", lambda path: np.savez(
        path, **{f"{name}_{part}": getattr(r, part) for name, r in rows.items()
                 for part in ("values", "labels", "missed_labels")}))

    test = rows["test"]
    report = _scored(test, tc.predict(_bus(recipe, test.values), fitted), kinds)
    table = _table(fitted, recipe.features.fraction_bits)
    report.update({
        "split_accuracy": {name: _scored(r, tc.predict(_bus(recipe, r.values), fitted), kinds)["accuracy"]
                           if len(r.labels) or len(r.missed_labels) else None for name, r in rows.items()},
        "table": table, "intervals": fitted.to_dict()["intervals"],
        "table5": {k: {"toolchain": report["per_class"][k]["accuracy"], "paper": PAPER_TABLE5.get(k)} for k in kinds},
        "paper_accuracy": PAPER_ACCURACY,
        "front_end": {name: _front_end_counts(r) for name, r in rows.items()},
    })
    if recipe.train.baselines:
        report["baselines"] = _baselines(recipe, train_rows.values, train_rows.labels, test, kinds)
    for line in table:
        say(line)
    plots.confusion_matrix(report["confusion"], kinds, f"test split: accuracy {report['accuracy']:.3f}",
                           folder / "confusion.png")
    STAGES.record(folder, "train", recipe, report, inputs, ("classifier.json", "features.npz"),
                  provenance.user_folders(recipe))
    return (f"train: test accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']} fruits, "
            f"{len(test.misses)} missed or merged), {_errors(report)}{_beside(report)}; paper {PAPER_ACCURACY} "
            f"-> {folder}")


def _baselines(recipe, values: np.ndarray, labels: np.ndarray, test, kinds) -> dict:
    """The cv2.ml decision tree and kNN, trained on (values, labels), scored on `test` as the sorter is."""
    found = {}
    for name, model in (("decision_tree", DecisionTree(values, labels, recipe.train.tree_depth)),
                        ("knn", NearestNeighbours(values, labels, recipe.train.neighbours))):
        predicted = model.predict(test.values) if len(test.values) else np.zeros(0, np.int64)
        r = _scored(test, predicted, kinds)
        found[name] = {"accuracy": r["accuracy"], "error_rate": r["error_rate"],
                       "per_class": {k: v["accuracy"] for k, v in r["per_class"].items()}}
    return found


def load_classifier(recipe, out: Path) -> tc.Intervals:
    """The trained intervals; `STAGES.require(out, recipe, "train")` has checked that they fit the recipe."""
    path = out / "train" / "classifier.json"
    saved = artifacts.read_json(path)
    try:
        return tc.Intervals.from_dict(saved)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: not a trained classifier ({exc}); re-run `toolchain train`") from None


def saved_rows(out: Path, split: str) -> tuple[np.ndarray, np.ndarray]:
    """The feature rows and labels of one split as train computed them (train/features.npz)."""
    path = out / "train" / "features.npz"
    saved = artifacts.read_arrays(path)
    try:
        return saved[f"{split}_values"], saved[f"{split}_labels"]
    except KeyError as exc:
        raise UserError(f"{path}: holds no {exc.args[0]} array; re-run `toolchain train`") from None


def _evaluation_set(recipe, out: Path, data_dir: Path | None) -> tuple[fruit_dataset.Rows, str, str]:
    """The test split's scenes, or every scene of `data_dir`: (rows, folder suffix, what)."""
    if data_dir is not None:
        root = Path(data_dir)
        rows = _rows(recipe, root, fruit_dataset.scene_names(root))
        suffix, what = provenance.data_suffix(root), str(data_dir)
    else:
        rows, suffix, what = _rows(recipe, *test_scenes(recipe, out)), "", "test split"
    require_measured(len(rows.labels) + len(rows.missed_labels),
                     f"{what}: no labelled fruit in {rows.scenes_read} readable scenes"
                     + (f" ({len(rows.skipped)} skipped, listed above)" if rows.skipped else ""))
    return rows, suffix, what


def evaluate(recipe, out: Path, data_dir: Path | None = None) -> str:
    inputs = STAGES.require(out, recipe, *provenance.data_stages(recipe, data_dir), "train")
    intervals = load_classifier(recipe, out)
    rows, suffix, what = _evaluation_set(recipe, out, data_dir)
    folder = out / f"eval{suffix}"
    report = _scored(rows, tc.predict(_bus(recipe, rows.values), intervals), intervals.classes)
    report.update({"data": what, "front_end": _front_end_counts(rows)})
    if recipe.train.baselines:          # on the same rows, so that a --data folder is compared too
        train_values, train_labels = saved_rows(out, "train")
        report["baselines"] = _baselines(recipe, train_values, train_labels, rows, intervals.classes)
    plots.confusion_matrix(report["confusion"], intervals.classes, f"{what}: accuracy {report['accuracy']:.3f}",
                           folder / "confusion.png")
    STAGES.record(folder, "eval", recipe, report, inputs)
    return (f"eval: {what} accuracy {report['accuracy']:.4f} ({report['correct']}/{report['count']} fruits, "
            f"{len(rows.misses)} missed or merged{_skipped(rows)}), {_errors(report)}{_beside(report)} -> {folder}")


def _beside(report: dict) -> str:
    base = report.get("baselines", {})
    return (f"; decision tree {base['decision_tree']['accuracy']:.4f}, kNN {base['knn']['accuracy']:.4f}"
            if base else "")


def _skipped(rows) -> str:
    return f", {len(rows.skipped)} scenes skipped" if rows.skipped else ""


class Deployment:
    """The fruit sorter's adapter to the deployment stages (`pipelines/deployment.py`)."""

    stages = STAGES

    def model_stage(self, recipe) -> str:
        return "train"

    def quantize(self, recipe, out: Path) -> deployment.Quantized:
        """The intervals as threshold ROM words; checked against the trained rule on the training rows."""
        intervals = load_classifier(recipe, out)
        bits = recipe.quantize.feature_bits
        graph = fruit_classifier.build_graph(intervals, front_end(recipe), bits)
        values, _ = saved_rows(out, "train")
        deployed = engine.run(graph, {"features": fruit_classifier.feature_words(values, bits)})
        agreement = (float((deployed.words("class") == tc.predict(_bus(recipe, values), intervals)).mean())
                     if len(values) else 1.0)
        top = (1 << bits) - 1
        clamped = int((intervals.low < 0).sum() + (intervals.high > top).sum())
        metrics = {"formats": {name: str(t.format) for name, t in graph.tensors.items()}
                   | {name: str(p.format) for name, p in graph.params.items()},
                   "clamped_bounds": clamped, "features_above_range": int((values > top).sum()),
                   "calibration": {"samples": int(len(values)), "agreement_with_trained": agreement}}
        line = (f"features {graph.tensors['features'].format} x {len(FEATURES)}, threshold ROMs "
                f"{len(intervals.classes)} x {len(FEATURES)} ({clamped} bounds clamped to the word); "
                f"train-split agreement with the trained classifier {agreement:.4f}")
        return deployment.Quantized(graph, metrics, line)

    def export(self, recipe, out: Path, graph: IntegerGraph, folder: Path) -> deployment.Exported:
        """Threshold ROM images, headers and test vectors of test-split fruits."""
        extra = {}
        bits = graph.tensors["features"].format.bits
        vectors = 0
        if recipe.export.test_vectors:
            values, _ = saved_rows(out, "test")
            words = fruit_classifier.feature_words(values[:recipe.export.test_vectors], bits)
            if len(words):
                expected = engine.run(graph, {"features": words}).words("class")
                extra |= test_vectors.write(folder, words, expected, graph.tensors["class"].format.bits, bits)
                vectors = len(words)
        manifest = hardware_files.write(graph, folder, f"{recipe.name}_classifier", recipe.export.layout,
                                        recipe.export.formats, recipe.to_dict(), extra)
        metrics = {"layout": recipe.export.layout, "test_vectors": vectors,
                   "roms": {name: {k: rom[k] for k in ("depth", "width", "format", "layout")}
                            for name, rom in manifest["roms"].items()}}
        return deployment.Exported(manifest, metrics, f"{recipe.export.layout} layout, {vectors} test vectors")

    def read_export(self, recipe, folder: Path) -> IntegerGraph:
        return hardware_files.read(folder, recipe.verify.source)

    def score(self, recipe, out: Path, graph: IntegerGraph, folder_of, data_dir: Path | None) -> deployment.Scored:
        """The exported classifier's kinds beside the trained classifier's, fruit for fruit."""
        intervals = load_classifier(recipe, out)
        kinds = graph.meta["classes"]
        if kinds != intervals.classes:
            raise UserError(f"{out / 'export'}: the exported classifier names {kinds}, the trained one "
                            f"{intervals.classes}; re-run `toolchain export`")
        rows, suffix, what = _evaluation_set(recipe, out, data_dir)
        bits = graph.tensors["features"].format.bits
        run_ = engine.run(graph, {"features": fruit_classifier.feature_words(rows.values, bits)})
        deployed = run_.words("class").astype(np.int64)
        trained = tc.predict(_bus(recipe, rows.values), intervals)
        agreement = float((deployed == trained).mean()) if len(trained) else 1.0
        deployed_report = _scored(rows, deployed, kinds)
        trained_report = _scored(rows, trained, kinds)
        report = {
            "data": what, "source": recipe.verify.source,
            "trained_accuracy": trained_report["accuracy"], "deployed_accuracy": deployed_report["accuracy"],
            "difference": deployed_report["accuracy"] - trained_report["accuracy"], "agreement": agreement,
            "disagreements": int((deployed != trained).sum()), "fruits_classified": int(len(trained)),
            "per_class": deployed_report["per_class"], "confusion": deployed_report["confusion"],
            "table5": {k: {"deployed": deployed_report["per_class"][k]["accuracy"], "paper": PAPER_TABLE5.get(k)}
                       for k in kinds},
            "classes": kinds, "count": deployed_report["count"], "saturated": run_.saturated,
            "extra_objects": deployed_report["extra_objects"], "error_rate": deployed_report["error_rate"],
            "front_end": _front_end_counts(rows),
        }
        failure = None
        if agreement < recipe.gate.min_agreement:
            failure = (f"the exported classifier answered {report['disagreements']} of {len(trained)} fruits unlike "
                       f"the trained one (agreement {agreement:.4f} < gate.min_agreement {recipe.gate.min_agreement})")
        plots.confusion_matrix(report["confusion"], kinds, f"deployed, {what}: accuracy "
                               f"{report['deployed_accuracy']:.3f}", folder_of(suffix) / "confusion.png")
        figure = deployment.Gate("deployed accuracy", report["deployed_accuracy"], report["trained_accuracy"],
                                 recipe.gate.min_deployed_accuracy, "gate.min_deployed_accuracy", recipe.gate.max_drop)
        line = (f"{what} deployed accuracy {report['deployed_accuracy']:.4f} (trained "
                f"{report['trained_accuracy']:.4f}), agreement {agreement:.4f} on {len(trained)} fruits, "
                f"{len(rows.misses)} missed or merged{_skipped(rows)}, {_errors(deployed_report)}, read from "
                f"{recipe.verify.source}")
        return deployment.Scored(report, suffix, figure, failure, line)


DEPLOYMENT = Deployment()      # no qat: the classifier has no trained weights to fine-tune


COMMANDS = family_commands.commands({"data": data, "train": train, "eval": evaluate,
                                     **deployment.commands(DEPLOYMENT)})
