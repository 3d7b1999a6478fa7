"""Every key of a chain-code recipe (task: chaincode): type, default and meaning.

Defaults are seed 000's configuration; `recipes/chaincode-mlp.yaml` lists every key with
the same meaning as a comment.
"""

from collections import Counter

from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, split_counts
from toolchain.data.wooden_pieces import PAINTS, SHAPES, STYLES
from toolchain.export.formats import SOURCES
from toolchain.fixedpoint.exponents import NORMS
from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS
from toolchain.hw.mlp_core_tensors import OVERRIDABLE
from toolchain.hw.rom_layout import LAYOUTS
from toolchain.features.slope_codes import ENCODINGS
from toolchain.models.mlp_arch import ACTIVATIONS
from toolchain.pipelines.qat_schema import qat_section
from toolchain.recipe import Key, Section, Table
from toolchain.train.classifier_choices import LOSSES, OPTIMIZERS



def _rules(r) -> list[tuple[str, str]]:
    """What `validate` can know across keys, so that no stage fails late on it."""
    problems = []
    repeated = sorted(c for c, count in Counter(r.data.classes).items() if count > 1)
    if repeated:
        problems.append(("data.classes", f"{', '.join(repeated)} listed twice"))
    if sum(r.data.split) <= 0:
        problems.append(("data.split", "the fractions add up to 0"))
    elif r.data.path is None:
        unknown = [c for c in r.data.classes if c not in SHAPES]
        if unknown:
            problems.append(("data.classes", f"the scene generator renders {', '.join(SHAPES)}, not "
                             f"{', '.join(unknown)}; set data.path to a folder of your own images for other classes"))
        counts = split_counts(r.data.scenes.per_class, r.data.split)
        empty = [name for name, n in counts.items() if n == 0]
        if empty:
            problems.append(("data.split", f"{list(r.data.split)} of data.scenes.per_class={r.data.scenes.per_class} "
                             f"leaves {' and '.join(empty)} without images ({counts})"))
    if r.features.levels > 2 ** r.hardware.input_bits:
        problems.append(("hardware.input_bits", f"{r.hardware.input_bits} bits carry {2 ** r.hardware.input_bits} "
                         f"codes, but features.levels is {r.features.levels}"))
    if r.export.rtl and "mem" not in r.export.formats:
        problems.append(("export.rtl", "the Verilog core reads its ROMs from the .mem files: add mem to "
                         "export.formats or set export.rtl: false"))
    if r.verify.source == "rtl":
        if not r.export.rtl or "mem" not in r.export.formats:
            problems.append(("verify.source", "rtl simulates the exported Verilog core, which needs export.rtl: true "
                             "and mem among export.formats"))
    elif r.verify.source not in r.export.formats:
        problems.append(("verify.source", f"{r.verify.source} files are not among export.formats "
                         f"{list(r.export.formats)}"))
    return problems


SCHEMA = Section(
    "chain-code shape classifier (seed 000)",
    rules=(_rules,),
    task=Key(str, "chaincode", "which pipeline the recipe drives", choices=("chaincode",)),
    seed=Key(int, 0, "seed of the scene generator, the split and the weight initialisation", low=0),
    device=Key(str, "cpu", "torch device for training: cpu, cuda or cuda:N"),
    workers=Key(int, 0, "processes for rendering and pre-processing; 0 = one per CPU core", low=0),
    data=Section(
        "where the images come from",
        path=Key(str, None, "folder with one sub-folder of images per class; null = render the scenes below",
                 nullable=True),
        classes=Key(list, list(SHAPES), "class names in output order; also the class folder names", of=str,
                    length=(2, 256)),
        split=Key(list, [0.6, 0.2, 0.2], "train / validation / test fractions, per class", of=float, length=3,
                  low=0.0),
        scenes=Section(
            "the synthetic scene generator (used when data.path is null)",
            per_class=Key(int, 600, "scenes rendered per class", low=1),
            width=Key(int, 320, "image width, pixels", low=64),
            height=Key(int, 240, "image height, pixels", low=64),
            target=Key(str, "red", "paint of the one target piece per scene", choices=tuple(PAINTS)),
            distractors=Key(list, [1, 4], "fewest and most distractor pieces of other colours", of=int, length=2,
                            low=0),
            style=Key(str, "lab", "look of the scenes: lab (training) or shifted (other tables, light, camera)",
                      choices=tuple(STYLES)),
        ),
    ),
    features=Section(
        "pre-processing: colour filter, object region, crack code, slope codes",
        colour=Section(
            "the colour filter that selects the target piece's top face",
            space=Key(str, "hsv", "colour space of the bounds", choices=("hsv", "rgb")),
            lower=Key(list, [170, 70, 30], "lower bounds (HSV: H 0-179, S, V 0-255; RGB: 0-255); "
                      "a lower hue above the upper one wraps through 0", of=int, length=3, low=0, high=255),
            upper=Key(list, [8, 255, 255], "upper bounds, same units", of=int, length=3, low=0, high=255),
            relative_value=Key(float, 0.75, "keep pixels at least this fraction as bright as the brightest match "
                               "nearby (drops darker side faces); 0 = off", low=0.0, high=1.0),
            relative_radius=Key(int, 12, "radius of 'nearby' for relative_value, pixels", low=1),
        ),
        clean_up=Key(int, 5, "kernel size of a morphological open then close; 0 = none", low=0),
        min_area=Key(int, 150, "smallest object region, pixels; smaller is a miss", low=1),
        parts=Key(int, 16, "sub-sequences the crack code is cut into = network inputs", low=1),
        levels=Key(int, 32, "slope quantisation levels (32 = 5-bit codes)", low=2),
        encoding=Key(str, "difference", "absolute slopes (the paper's), or difference (turn angles, rotation-invariant)",
                     choices=ENCODINGS),
    ),
    model=Section(
        "the multilayer perceptron (inputs = features.parts, outputs = number of classes)",
        hidden=Key(int, 32, "hidden neurons", low=1),
        activation=Key(str, "tansig", "hidden activation: tansig (tanh) or logsig", choices=tuple(ACTIVATIONS)),
        init=Key(str, "nguyen_widrow", "hidden-layer initialisation: nguyen_widrow (MATLAB's) or uniform",
                 choices=("nguyen_widrow", "uniform")),
    ),
    train=Section(
        "back-propagation training with early stopping on the validation split",
        optimizer=Key(str, "gd", "gd (gradient descent with momentum) or adam", choices=OPTIMIZERS),
        lr=Key(float, 0.1, "learning rate", low=0.0),
        momentum=Key(float, 0.95, "momentum of gd (ignored by adam)", low=0.0, high=1.0),
        weight_decay=Key(float, 0.0, "L2 weight decay", low=0.0),
        loss=Key(str, "mse", "mse on one-hot targets (the paper's) or cross_entropy", choices=LOSSES),
        epochs=Key(int, 6000, "most epochs (full passes over the training split)", low=1),
        batch_size=Key(int, 0, "samples per step; 0 = the whole training split (batch training)", low=0),
        patience=Key(int, 500, "stop after this many epochs without a validation loss lower by more than "
                     "train.min_delta (train/plateau.py, the detector's rule)", low=1),
        min_delta=Key(float, 0.0, "how much lower a validation loss must be to count as better (train.patience); 0 = "
                      "any", low=0.0),
        origin_shifts=Key(int, 7, "extra copies of each training contour cut from random start points; 0 = none",
                          low=0),
        checkpoint_every=Key(int, 200, "epochs between checkpoints (a stopped run resumes from the last)", low=1),
    ),
    hardware=Section(
        "the MLP core of seed 000: word lengths of its buses, ROMs and accumulators",
        input_bits=Key(int, 5, "bits of an input code on the 8-bit bus (2^input_bits = features.levels)", low=1,
                       high=8),
        rom1_bits=Key(int, 12, "ROM1 word: hidden-layer weights", low=2, high=32),
        bias1_bits=Key(int, 16, "hidden-layer bias words (pre-loaded into the MACs)", low=2, high=32),
        acc1_bits=Key(int, 24, "hidden MAC accumulators", low=2, high=48),
        lut_address_bits=Key(int, 8, "ROM3 address: the hidden sum after its shift and saturation (2^bits entries)",
                             low=2, high=16),
        lut_bits=Key(int, 8, "ROM3 word: the pre-computed tan-sigmoid", low=2, high=32),
        rom2_bits=Key(int, 8, "ROM2 word: output-layer weights", low=2, high=32),
        bias2_bits=Key(int, 16, "output-layer bias words", low=2, high=32),
        acc2_bits=Key(int, 24, "output MAC accumulators", low=2, high=48),
        clock_mhz=Key(float, 100.0, "clock of the core, for the reported latency", low=0.001),
    ),
    quantize=Section(
        "dynamic fixed point: per-tensor power-of-two exponents",
        norm=Key(str, "l2", "error norm the exponent search minimises: l1, l2 or linf", choices=NORMS),
        rounding=Key(str, "half_up", "default rounding: floor, half_up (add half, shift), half_even, toward_zero",
                     choices=ROUNDINGS),
        overflow=Key(str, "saturate", "default overflow: saturate or wrap", choices=OVERFLOWS),
        tensors=Table(f"per-tensor overrides, by name ({', '.join(OVERRIDABLE)}; h is also ROM3's word)",
                      Section("overrides of one tensor",
                              rounding=Key(str, None, "rounding of this tensor", choices=ROUNDINGS, nullable=True),
                              overflow=Key(str, None, "overflow of this tensor", choices=OVERFLOWS, nullable=True),
                              exp=Key(int, None, "fixed exponent instead of the search", nullable=True))),
    ),
    qat=qat_section(0.001, 64, "20 lift 3-bit ROM words from 0.62 to 0.996 test accuracy."),
    export=Section(
        "hardware files",
        layout=Key(str, "blocked", "ROM layout of weight matrices: flat (one word per weight) or blocked "
                   "(one wide word per input)", choices=LAYOUTS),
        formats=Key(list, list(SOURCES), "files to write: coe, mem, mif, c, vhdl", of=str, choices=SOURCES,
                    length=(1, 5)),
        test_vectors=Key(int, 200, "test-split samples written as bus words with their expected class code", low=0),
        coverage_vectors=Key(int, 64, "most vectors added after the test-split ones, chosen for coverage: every "
                             "class, the ROM3 address saturated at both ends, near and exact ties, and inputs that "
                             "catch each usual hardware mistake; 0 = none", low=0),
        rtl=Key(bool, True, "also write the reference Verilog core (ROMs read from the .mem files) and its "
                "self-checking test bench"),
    ),
    verify=Section(
        "the bit-true check of the exported files",
        source=Key(str, "coe", "what runs the check: the engine on the ROMs read from coe, mem, mif, c or vhdl, or "
                   "rtl (the exported Verilog core in Icarus Verilog, which must be installed)",
                   choices=(*SOURCES, "rtl")),
    ),
    limits=Section(
        "sizes checked before anything is allocated, so a bad or hostile file fails with one line",
        image_pixels=Key(int, DEFAULT_MAX_PIXELS, "largest image accepted (width x height, read from the file's header "
                         "before decoding); larger ones are reported and skipped", low=1),
    ),
    gate=Section(
        "the accuracy gate: verify exits 1 when it fails",
        min_deployed_accuracy=Key(float, 0.95, "lowest accepted deployed (bit-true) accuracy", low=0.0, high=1.0),
        max_drop=Key(float, 0.005, "largest accepted drop from float to deployed accuracy", low=0.0, high=1.0),
    ),
)
