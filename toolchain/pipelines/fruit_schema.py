"""Every key of a fruit-sorter recipe (task: fruit_sorter): type, default and meaning.

Defaults are seed 002's configuration as the toolchain builds it; `recipes/fruit-sorter.yaml`
lists every key with the same meaning as a comment. The `features` keys are the integer
front end's settings (`features.fruit_dataset.FrontEnd`), one key per field.
"""

from collections import Counter
from pathlib import Path

from toolchain.data.fruit_scenes import KINDS, STYLES
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, split_counts
from toolchain.export.formats import SOURCES
from toolchain.features.fruit_dataset import DISTANCES, DRIFTS, LIGHTS, SPLITS, FrontEnd, is_scene
from toolchain.hw.rom_layout import LAYOUTS
from toolchain.recipe import Key, Section

_FRONT = FrontEnd()          # the front end's defaults are its dataclass's


def _rules(r) -> list[tuple[str, str]]:
    """What `validate` can know across keys, so that no stage fails late on it."""
    problems = []
    repeated = sorted(k for k, count in Counter(r.data.kinds).items() if count > 1)
    if repeated:
        problems.append(("data.kinds", f"{', '.join(repeated)} listed twice"))
    apart = r.data.test_path is not None           # the test split is another folder
    if apart and r.data.split[2] != 0:
        problems.append(("data.split", f"{list(r.data.split)} gives a test fraction, but data.test_path is the "
                         f"test split; set the third fraction to 0"))
    elif apart and not Path(r.data.test_path).is_dir():
        problems.append(("data.test_path", f"{r.data.test_path}: not a folder"))
    elif apart and not any(is_scene(p) for p in Path(r.data.test_path).iterdir()):
        problems.append(("data.test_path", f"{r.data.test_path}: holds no scene folder (background, frame, "
                         f"labels.json; see datasets/README.md)"))
    if sum(r.data.split) <= 0:
        problems.append(("data.split", "the fractions add up to 0"))
    elif r.data.path is None:
        unknown = [k for k in r.data.kinds if k not in KINDS]
        if unknown:
            problems.append(("data.kinds", f"the scene generator renders {', '.join(KINDS)}, not "
                             f"{', '.join(unknown)}; set data.path to a folder of your own scenes for other kinds"))
        counts = split_counts(r.data.scenes.count, r.data.split)
        empty = [name for name, n in counts.items() if n == 0 and name != "val" and not (apart and name == "test")]
        if empty:
            problems.append(("data.split", f"{list(r.data.split)} of data.scenes.count={r.data.scenes.count} "
                             f"leaves {' and '.join(empty)} without scenes ({counts})"))
        low, high = r.data.scenes.per_scene
        if low > high:
            problems.append(("data.scenes.per_scene", f"fewest {low} is more than most {high}"))
    elif Path(r.data.path).is_dir():        # a user's folder: its scene folders are counted, not read
        scenes = sum(1 for p in Path(r.data.path).iterdir() if is_scene(p))
        counts = split_counts(scenes, r.data.split)
        empty = [name for name, n in counts.items() if n == 0 and not (apart and name == "test")]
        if scenes and empty:
            problems.append(("data.split", f"{list(r.data.split)} of the {scenes} scene folders of data.path leaves "
                             f"{' and '.join(empty)} without scenes ({counts}); to test on another folder whole, set "
                             f"data.test_path to it and the test fraction to 0"))
    if r.verify.source not in r.export.formats:
        problems.append(("verify.source", f"{r.verify.source} files are not among export.formats "
                         f"{list(r.export.formats)}"))
    return problems


SCHEMA = Section(
    "fruit sorter: integer vision front end and threshold classifier (seed 002)",
    rules=(_rules,),
    task=Key(str, "fruit_sorter", "which pipeline the recipe drives", choices=("fruit_sorter",)),
    seed=Key(int, 0, "seed of the scene generator and of the split", low=0),
    workers=Key(int, 0, "processes for rendering and for the front end; 0 = one per CPU core", low=0),
    data=Section(
        "where the scene pairs come from",
        path=Key(str, None, "folder of scene folders (background + frame + labels.json, see datasets/README.md); "
                 "null = render the scenes below", nullable=True),
        kinds=Key(list, list(KINDS), "fruit kinds in class order (the classifier's outputs, the ROM rows)", of=str,
                  length=(2, 255)),
        split=Key(list, [0.6, 0.2, 0.2], "train / validation / test fractions, by scene (a scene's fruits stay "
                  "together)", of=float, length=3, low=0.0),
        test_path=Key(str, None, "folder of scene folders that is the test split whole (train on one folder, "
                      "test on another): data.split's test fraction must then be 0, every scene of data.path "
                      "(or rendered) going to train and validation", nullable=True),
        scenes=Section(
            "the synthetic sorting-platform generator (used when data.path is null)",
            count=Key(int, 500, "scene pairs rendered", low=1),
            width=Key(int, 320, "frame width, pixels", low=96),
            height=Key(int, 240, "frame height, pixels", low=96),
            per_scene=Key(list, [1, 4], "fewest and most fruits per scene", of=int, length=2, low=1),
            touching=Key(float, 0.2, "fraction of scenes whose fruits touch each other", low=0.0, high=1.0),
            style=Key(str, "lab", "look: lab (training), shifted (other light, camera, belt wear) or belt (the "
                      "independent renderer of data/belt_scenes.py, held out of every tuning; set features.platform "
                      "to its belt, 152 160 172)",
                      choices=tuple(STYLES)),
        ),
    ),
    features=Section(
        "the integer front end (features/fruit_vision.py): what the FPGA computes before the classifier",
        threshold=Key(int, _FRONT.threshold, "foreground where |Y_frame - Y_background| * 256 > threshold * "
                      "Y_background (a fraction of the background's own level, in 1/256)", low=0, high=255),
        erosions=Key(int, _FRONT.erosions, "3x3 erosions of the foreground mask (removes noise)", low=0, high=16),
        dilations=Key(int, _FRONT.dilations, "3x3 dilations after them", low=0, high=16),
        min_area=Key(int, _FRONT.min_area, "smallest object, pixels; smaller ones are noise", low=1),
        fraction_bits=Key(int, _FRONT.fraction_bits, "fraction bits of roundness, eccentricity and body ratio "
                          "(8: 256 = 1.0)", low=1, high=12),
        separation=Key(int, _FRONT.separation, "touching fruits: the deepest erosion level of features.split; "
                       "0 = the plain connected objects (the paper's)", low=0, high=64),
        split=Key(str, _FRONT.split, "how touching fruits are split: dynamics (a core per branch of the erosion "
                  "tree that lasts features.dynamic levels, flooded back level by level) or depth (the cores of "
                  "exactly features.separation erosions, grown back as many steps)", choices=SPLITS),
        dynamic=Key(int, _FRONT.dynamic, "levels a branch of the erosion tree must last to be a fruit of its own "
                    "(split: dynamics)", low=1, high=64),
        core=Key(int, _FRONT.core, "erosion level a branch must reach to be a fruit of its own (split: dynamics; "
                 "a grape's core reaches 5 at 320 x 240, a bract or a stalk cut off at a notch does not)", low=0,
                 high=64),
        join=Key(int, _FRONT.join, "pieces of one fruit cut apart at a notch joined again: two touching regions "
                 "whose neck reaches this % of the thinner one's deepest erosion level and whose colours are alike "
                 "(join_hue, join_saturation, join_value); 0 = off (split: dynamics)", low=0, high=100),
        join_hue=Key(int, _FRONT.join_hue, "most hue difference (degrees) of two pieces features.join joins",
                     low=0, high=180),
        join_saturation=Key(int, _FRONT.join_saturation, "most saturation difference (0..255) of two pieces "
                            "features.join joins", low=0, high=255),
        join_value=Key(int, _FRONT.join_value, "most value difference (0..255) of two pieces features.join joins",
                       low=0, high=255),
        distance=Key(str, _FRONT.distance, "erosion of split dynamics: octagon (cross and 3x3 square in turn) or "
                     "square (3x3 only)", choices=DISTANCES),
        light=Key(str, _FRONT.light, "colour against the platform under the object (platform: mean frame colour x "
                  "features.platform / mean background colour) or none (the raw mean colour, the paper's)",
                  choices=LIGHTS),
        platform=Key(list, list(_FRONT.platform), "R, G, B of the platform under the reference light "
                     "(light: platform)", of=int, length=3, low=1, high=255),
        drift=Key(str, _FRONT.drift, "outside: also correct the light change between the background and the "
                  "frame, measured on the platform outside every object; none: do not", choices=DRIFTS),
        shadow_depth=Key(int, _FRONT.shadow_depth, "a pixel darker than the background by at most this / 256, "
                         "of the background's chromaticity, is shadow, not fruit; 0 = no shadow test", low=0,
                         high=256),
        shadow_chroma=Key(int, _FRONT.shadow_chroma, "how far (in 1/256) a shadow's chromaticity may move",
                          low=0, high=256),
        shadow_radius=Key(int, _FRONT.shadow_radius, "window of the shadow test's chromaticity: 1 = 3x3 sums, 2 = 5x5",
                          low=1, high=2),
        reclaim=Key(int, _FRONT.reclaim, "3x3 steps around each object in which a pixel the shadow test took "
                    "joins the object when its chromaticity is nearer the object's than the background's (a pale "
                    "fruit's outer part); 0 = off", low=0, high=64),
        smooth=Key(int, _FRONT.smooth, "1: the foreground and shadow tests on 3x3 sums of Y (noise averages "
                   "out); 0: per pixel", low=0, high=1),
        rim=Key(int, _FRONT.rim, "outer pixel rings of each object left out of its colour sums (blur mixes them "
                "with the platform); shape sums use every pixel", low=0, high=16),
        colour=Key(int, _FRONT.colour, "foreground also where the chromaticity changes by more than this / 256, "
                   "however small the change of level; 0 = off", low=0, high=256),
    ),
    train=Section(
        "the threshold classifier: per kind and feature an interval from the training split",
        rule=Key(str, "nearest", "how the intervals decide: nearest (the kind whose intervals lie nearest, in units "
                 "of each interval's width; ties to the name that sorts first) or priority (the paper's: most "
                 "features inside, ties to the kind listed first)", choices=("nearest", "priority")),
        bounds=Key(str, "learned", "learned (start from the quantiles below, then move each bound where more "
                   "training fruits are named right) or quantile (the quantiles alone, the paper's way)",
                   choices=("learned", "quantile")),
        passes=Key(int, 3, "rounds of bound moves for bounds: learned", low=1, high=20),
        trim=Key(float, 0.01, "fraction of a kind's training values left out at each end", low=0.0, high=0.45),
        margin=Key(float, 0.15, "the interval widened by this fraction of its width on each side (at least one "
                   "step)", low=0.0),
        baselines=Key(bool, True, "also fit OpenCV's decision tree and k-nearest neighbours on the same features"),
        tree_depth=Key(int, 8, "depth of the decision tree baseline", low=1, high=32),
        neighbours=Key(int, 3, "k of the k-nearest-neighbour baseline", low=1),
    ),
    quantize=Section(
        "the classifier's integer graph: feature words, threshold ROMs, then votes and a priority encoder, or "
        "distances and the nearest kind",
        feature_bits=Key(int, 12, "word length of a feature on the bus and of a threshold ROM field (unsigned); "
                         "a larger feature value is sent as the largest word", low=9, high=32),
    ),
    export=Section(
        "hardware files",
        layout=Key(str, "blocked", "threshold ROM layout: flat (one word per bound) or blocked (one wide word per "
                   "kind: all its features' bounds)", choices=LAYOUTS),
        formats=Key(list, ["coe", "mem", "mif", "c", "vhdl"], "files to write: coe, mem, mif, c, vhdl", of=str,
                    choices=SOURCES, length=(1, 6)),
        test_vectors=Key(int, 200, "test-split fruits written as feature words with their expected class", low=0),
    ),
    verify=Section(
        "the bit-true check of the exported files",
        source=Key(str, "coe", "which files the threshold ROMs are read from: coe, mem, mif, c or vhdl",
                   choices=SOURCES),
    ),
    limits=Section(
        "sizes checked before anything is allocated, so a bad or hostile file fails with one line",
        image_pixels=Key(int, DEFAULT_MAX_PIXELS, "largest frame accepted (width x height, from the file's header "
                         "before decoding); a larger scene is reported and skipped", low=1),
    ),
    gate=Section(
        "the accuracy gate: verify exits 1 when it fails",
        min_deployed_accuracy=Key(float, 0.95, "lowest accepted deployed (bit-true) accuracy over every labelled "
                                  "fruit (missed and merged fruits count as errors)", low=0.0, high=1.0),
        max_drop=Key(float, 0.0, "largest accepted drop from the trained classifier's accuracy to the deployed one",
                     low=0.0, high=1.0),
        min_agreement=Key(float, 1.0, "lowest accepted fraction of fruits on which the exported classifier answers "
                          "as the trained one", low=0.0, high=1.0),
    ),
)
