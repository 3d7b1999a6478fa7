"""Every key of a detector recipe (task: detector): type, default and meaning.

Defaults follow Darknet's YOLOv3-tiny (its cfg, 416 x 416, SGD with momentum and decay);
those of `train` are `DetectorSettings`' (train/detector_settings.py), written there only;
`recipes/yolov3-tiny.yaml` lists every key with the same meaning as a comment, and the
CPU-sized `recipes/yolov3-tiny-cpu.yaml` changes the few that make it train on 2 cores.
"""

import re

from toolchain.data.bin_scenes import STYLES
from toolchain.data.tote_scenes import STYLES as TOTE_STYLES
from toolchain.fixedpoint.exponents import NORMS
from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS
from toolchain.messages import quote
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, split_counts
from toolchain.models.darknet_cfg import MAX_FEATURE_MAP_ELEMENTS, MAX_PARAMETERS
from toolchain.pipelines.qat_schema import qat_section
from toolchain.recipe import Key, Section, Table
from toolchain.train.detector_settings import AMPS, BOX_LOSSES, OPTIMIZERS, SCHEDULES, WARMUPS, DetectorSettings

TRAIN = DetectorSettings()      # the train section's defaults are the training loop's own
EXPORT_FORMATS = ("bin", "mem", "coe", "mif", "c")


def _formats(doc: str, defaults: dict | None = None, nullable: bool = True) -> Section:
    """A level of the format cascade (hw/darknet_accelerator.py): the defaults (nullable=False), or
    overrides (null = inherit), some of which may have a default of their own."""
    given = defaults or {}
    return Section(
        doc,
        weight_bits=Key(int, given.get("weight_bits"), "word length of the folded conv weights", low=2, high=32,
                        nullable=nullable),
        bias_bits=Key(int, given.get("bias_bits"), "word length of the folded biases (pre-loaded into the "
                      "accumulators)", low=2, high=48, nullable=nullable),
        accumulator_bits=Key(int, given.get("accumulator_bits"), "word length of the conv accumulators", low=2,
                             high=62, nullable=nullable),
        activation_bits=Key(int, given.get("activation_bits"), "word length of the layer's output feature map "
                            "(for a head: its raw words)", low=2, high=32, nullable=nullable),
        rounding=Key(str, given.get("rounding"), "rounding: floor, half_up (add half, shift), half_even, toward_zero",
                     choices=ROUNDINGS, nullable=nullable),
        overflow=Key(str, given.get("overflow"), "overflow of the accumulators and feature maps: saturate or wrap",
                     choices=OVERFLOWS, nullable=nullable),
        conv=Key(str, given.get("conv"), "the convolution's hardware form: direct, or winograd (F(2x2, 3x3), seed "
                 "001's accelerator; 3x3 stride-1 layers, the others stay direct)", choices=("direct", "winograd"),
                 nullable=nullable),
        pool=Key(str, given.get("pool"), "a conv followed by a 2x2 stride-2 max-pool: separate ops, or fused into "
                 "one (activation, then the max of each 2x2 output tile: the accelerator's output buffer)",
                 choices=("separate", "fused"), nullable=nullable),
    )



def _rules(r) -> list[tuple[str, str]]:
    """What `validate` can know across keys, so that no stage fails late on it."""
    problems = []
    if not r.model.cfg.endswith(".cfg"):         # a foreign file is never opened, nor its lines quoted
        problems.append(("model.cfg", f"{quote(r.model.cfg)} does not name a Darknet .cfg file"))
    if r.model.weights is not None and not re.search(r"(\.weights|\.conv\.\d+)$", r.model.weights):
        problems.append(("model.weights", f"{quote(r.model.weights)} does not name a Darknet .weights file "
                         f"(or a partial one such as yolov3-tiny.conv.15)"))
    if r.model.size % 32:
        problems.append(("model.size", f"{r.model.size} is not a multiple of 32 (YOLOv3-tiny downsamples by 32)"))
    split = r.data.scenes.split
    if r.verify.source not in r.export.formats:
        problems.append(("verify.source", f"{r.verify.source} files are not among export.formats "
                         f"{list(r.export.formats)}"))
    if "bin" not in r.export.formats and "c" not in r.export.formats:
        problems.append(("export.formats", "needs bin or c: only those hold every layer (mem, coe and mif hold the "
                         "layers of at most export.rom_max_bits)"))
    if r.export.hls.enabled:
        missing = [kind for kind in ("bin", "c") if kind not in r.export.formats]
        if missing:
            problems.append(("export.hls.enabled", f"the HLS source reads weights.bin and the C header: add "
                             f"{' and '.join(missing)} to export.formats, or set export.hls.enabled=false"))
        if r.export.test_vectors < 1:
            problems.append(("export.hls.enabled", "the test bench runs the network on the exported test images: "
                             "set export.test_vectors to 1 or more, or export.hls.enabled=false"))
        odd = [n for n in r.export.hls.pixel_tiles if n % 2]
        if odd:
            problems.append(("export.hls.pixel_tiles", f"{list(r.export.hls.pixel_tiles)} holds an odd size: a fused "
                             "pool's 2x2 windows and Winograd's 2x2 tiles need even pixel tiles"))
    if sum(split) <= 0:
        problems.append(("data.scenes.split", "the fractions add up to 0"))
    elif r.data.path is None:
        counts = split_counts(r.data.scenes.count, split)
        empty = [name for name in ("train", "test") if counts[name] == 0]
        if empty:
            problems.append(("data.scenes.split", f"{list(split)} of data.scenes.count={r.data.scenes.count} leaves "
                             f"{' and '.join(empty)} without images ({counts})"))
    return problems


SCHEMA = Section(
    "YOLOv3-tiny detector (seed 001)",
    rules=(_rules,),
    task=Key(str, "detector", "which pipeline the recipe drives", choices=("detector",)),
    seed=Key(int, 0, "seed of the scene generator, anchors, weights and augmentation", low=0),
    device=Key(str, "cpu", "torch device for training: cpu, cuda or cuda:N"),
    workers=Key(int, 0, "processes for rendering and checking images; 0 = one per CPU core", low=0),
    model=Section(
        "the network: a Darknet cfg, edited",
        cfg=Key(str, "cfg/yolov3-tiny.cfg", "Darknet cfg file, relative to the recipe's folder"),
        size=Key(int, 416, "network input width = height, pixels (a multiple of 32)", low=32),
        width=Key(float, 1.0, "width multiplier of the conv filters (heads keep theirs)", low=0.01, high=4.0),
        anchors=Key(str, "auto", "auto (kmeans for a user's folder, data.path; the cfg's for the rendered "
                    "scenes), cfg (the cfg's anchors) or kmeans (fitted to the training boxes)",
                    choices=("auto", "cfg", "kmeans")),
        weights=Key(str, None, "Darknet .weights to start from (relative to the recipe's folder); null = random",
                    nullable=True),
    ),
    data=Section(
        "where the images and labels come from",
        path=Key(str, None, "YOLO dataset folder (data.yaml, images/, labels/); null = render the scenes below",
                 nullable=True),
        scenes=Section(
            "the synthetic bin-picking generator (used when data.path is null)",
            count=Key(int, 1500, "scenes rendered", low=3),
            width=Key(int, 416, "image width, pixels", low=32),
            height=Key(int, 416, "image height, pixels", low=32),
            style=Key(str, "lab", "lab (training look), shifted (other bins, light, camera height) or tote (the "
                      "held-out renderer: totes, pallets, cartons, other parts, an oblique camera)",
                      choices=(*STYLES, *TOTE_STYLES)),
            split=Key(list, [0.8, 0.1, 0.1], "train / val / test fractions", of=float, length=3, low=0.0),
        ),
    ),
    train=Section(
        "training (Darknet's recipe by default)",
        epochs=Key(int, TRAIN.epochs, "passes over the training images (the budget unless train.images is set)",
                   low=1),
        images=Key(int, TRAIN.images, "budget in images seen instead of epochs: that many images over one epoch's, "
                   "rounded up, so warm-up and decay scale to the dataset; 0 = train.epochs", low=0),
        batch_size=Key(int, TRAIN.batch_size, "images per optimizer step (over all processes)", low=1),
        optimizer=Key(str, TRAIN.optimizer, "sgd (Darknet: momentum), adam or adamw", choices=OPTIMIZERS),
        lr=Key(float, TRAIN.lr, "peak learning rate after warm-up (the loss is per image, as Darknet's)", low=0.0),
        momentum=Key(float, TRAIN.momentum, "SGD momentum (Adam's beta1)", low=0.0, high=1.0),
        weight_decay=Key(float, TRAIN.weight_decay, "weight decay of conv weights (not batch-norm or biases)", low=0.0),
        warmup_epochs=Key(float, TRAIN.warmup_epochs, "warm-up (Darknet burn_in) length in epochs; 0 = none", low=0.0),
        warmup=Key(str, TRAIN.warmup, "warm-up shape: linear or darknet ((step/burn_in)^4)", choices=WARMUPS),
        schedule=Key(str, TRAIN.schedule, "learning-rate schedule: cosine, steps or constant", choices=SCHEDULES),
        final_lr=Key(float, TRAIN.final_lr, "cosine: last learning rate as a fraction of lr", low=0.0, high=1.0),
        # Darknet's policy=steps: its `steps` are iterations, these are fractions of the run.
        steps=Key(list, list(TRAIN.steps), "steps: fractions of the run at which lr is multiplied by step_scale",
                  of=float, low=0.0, high=1.0),
        step_scale=Key(float, TRAIN.step_scale, "steps: factor applied to lr at each of them (Darknet's scales)",
                       low=0.0),
        ema=Key(float, TRAIN.ema, "decay of an exponential moving average of the weights; 0 = off", low=0.0,
                high=0.99999),
        box_loss=Key(str, TRAIN.box_loss, "box term: mse (Darknet) or giou (AlexeyAB iou_loss=giou)",
                     choices=BOX_LOSSES),
        sparsity=Key(float, TRAIN.sparsity, "L1 penalty on the batch-norm scales (network slimming), so that "
                     "prune.rule finds channels to remove; 0 = off", low=0.0),
        grad_clip=Key(float, TRAIN.grad_clip, "clip the gradient norm to this; 0 = off (Darknet does not clip)",
                      low=0.0),
        flip=Key(float, TRAIN.flip, "chance of a horizontal flip", low=0.0, high=1.0),
        hue=Key(float, TRAIN.hue, "Darknet hue jitter (fraction of the hue circle)", low=0.0, high=0.5),
        saturation=Key(float, TRAIN.saturation, "Darknet saturation jitter (factor)", low=1.0),
        exposure=Key(float, TRAIN.exposure, "Darknet exposure jitter (factor)", low=1.0),
        scale=Key(float, TRAIN.scale, "random zoom in 1 +- scale", low=0.0, high=0.9),
        translate=Key(float, TRAIN.translate, "random shift, fraction of the network size", low=0.0, high=0.5),
        aspect=Key(float, TRAIN.aspect, "random aspect change: width / height scaled by U(1 - aspect, 1 + aspect)",
                   low=0.0, high=0.9),
        mosaic=Key(float, TRAIN.mosaic, "chance of a four-image mosaic (each image at its own scale, boxes clipped "
                   "to its quarter); 0 = off", low=0.0, high=1.0),
        multiscale=Key(float, TRAIN.multiscale, "multi-scale training: each batch resized to a multiple of the "
                       "network's stride within model.size x (1 +- multiscale); 0 = off", low=0.0, high=0.9),
        brightness=Key(float, TRAIN.brightness, "brightness shift up to this fraction of full scale (data/photometric.py)",
                       low=0.0, high=0.5),
        contrast=Key(float, TRAIN.contrast, "contrast scaled by U(1 - contrast, 1 + contrast)", low=0.0, high=0.9),
        gamma=Key(float, TRAIN.gamma, "gamma up to 1 + gamma or its inverse", low=0.0, high=2.0),
        temperature=Key(float, TRAIN.temperature, "colour temperature: R x (1 + t), B x (1 - t), |t| up to this",
                        low=0.0, high=0.5),
        blur=Key(float, TRAIN.blur, "Gaussian blur, sigma up to this many pixels", low=0.0, high=5.0),
        noise=Key(float, TRAIN.noise, "Gaussian sensor noise, sigma up to this many grey levels", low=0.0, high=50.0),
        occlusion=Key(float, TRAIN.occlusion, "chance of one occluding rectangle (0.1-0.3 of the size on each side; "
                      "boxes kept)", low=0.0, high=1.0),
        eval_every=Key(int, TRAIN.eval_every, "epochs between validation mAP checks (the best is kept); 0 = keep the "
                       "last", low=0),
        patience=Key(int, TRAIN.patience, "stop after this many validation checks without an mAP@0.5 gain of more "
                     "than train.min_delta (metrics.json: stop_reason); 0 = run the whole budget", low=0),
        min_delta=Key(float, TRAIN.min_delta, "mAP@0.5 a validation check must gain to count as better (train.patience)",
                      low=0.0, high=1.0),
        checkpoint_every=Key(int, TRAIN.checkpoint_every, "epochs between checkpoints (a stopped run resumes from "
                             "the last)", low=1),
        amp=Key(str, TRAIN.amp, "mixed precision: auto (bf16 on CUDA), off, or bf16 (also on CPU)", choices=AMPS),
        threads=Key(int, TRAIN.threads, "torch threads per process; 0 = the cores it may use", low=0),
    ),
    limits=Section(
        "sizes checked before anything is allocated, so a bad or hostile file fails with one line",
        image_pixels=Key(int, DEFAULT_MAX_PIXELS, "largest image accepted (width x height, read from the file's header "
                         "before decoding); larger ones are reported and skipped", low=1),
        model_parameters=Key(int, MAX_PARAMETERS, "most parameters of the network the cfg describes, counted from "
                             "the cfg before any layer is built", low=1),
        feature_map_elements=Key(int, MAX_FEATURE_MAP_ELEMENTS, "most feature-map values of one image through the network, "
                                 "counted from the cfg before any layer is built", low=1),
    ),
    prune=Section(
        "TYDET compression (seed 001): drop heads, prune channels by the BN layers, fine-tune; off while "
        "drop_heads is empty, auto_drop_below null and rule none",
        drop_heads=Key(list, [], "[yolo] heads to drop, by position in cfg order (0 = the 13 x 13 head of "
                       "yolov3-tiny, 1 = the 26 x 26 one), with the branch that only feeds them", of=int, low=0),
        auto_drop_below=Key(float, None, "instead of drop_heads: drop every head whose removal costs less than "
                            "this much val mAP@0.5", nullable=True, low=0.0, high=1.0),
        rule=Key(str, "none", "channel rule: ab (the paper: |a| < 1/(C x W x H) and |b| < b_limit), gamma "
                 "(network slimming: a global percentile of |gamma|), a (a global percentile of |a|), or none",
                 choices=("none", "ab", "gamma", "a")),
        area=Key(str, "kernel", "ab: W x H of the kernel or of the layer's feature map",
                 choices=("kernel", "feature_map")),
        b_limit=Key(float, 1e-4, "ab: the largest |b| of a channel that goes", low=0.0),
        percentile=Key(float, 50.0, "gamma, a: the percentile of all prunable channels that goes", low=0.0,
                       high=100.0),
        scope=Key(str, "global", "gamma, a: where the percentile is taken: global (one threshold over all "
                  "prunable channels, network slimming) or layer (each prunable layer loses that share)",
                  choices=("global", "layer")),
        min_channels=Key(int, 8, "fewest channels a conv keeps", low=1),
        multiple=Key(int, 8, "kept channels are rounded up to a multiple of this (FPGA tiles)", low=1),
        epochs=Key(int, 10, "fine-tuning epochs after pruning (resumable, as training); 0 = none", low=0),
        lr_scale=Key(float, 0.1, "fine-tuning learning rate as a fraction of train.lr", low=0.0),
        distill=Key(float, 0.0, "weight of distillation from the unpruned (head-degraded) model during "
                    "fine-tuning (train/distillation.py: objectness, and class and box where the teacher sees an "
                    "object); 0 = the labels alone", low=0.0, before=0.0),
    ),
    quantize=Section(
        "dynamic fixed point of the network (seed 001): per-layer power-of-two exponents, BN folded",
        norm=Key(str, "l2", "error norm the exponent search minimises: l1, l2 or linf", choices=NORMS),
        calibration_images=Key(int, 16, "training images the feature maps' exponents are chosen on", low=1),
        leaky_bits=Key(int, 8, "width of leaky's multiplier m, slope m / 2^s nearest Darknet's 0.1 (8: 205/2048; "
                       "2: the shift-add 3/32; 1: the single shift 1/8)", low=1, high=16),
        default=_formats("formats of every layer unless its kind or its own entry says otherwise",
                         {"weight_bits": 8, "bias_bits": 16, "accumulator_bits": 32, "activation_bits": 8,
                          "rounding": "half_up", "overflow": "saturate", "conv": "direct", "pool": "separate"},
                         nullable=False),
        kinds=Section(
            "overrides per kind of layer (null keeps the default)",
            conv=_formats("every [convolutional] layer"),
            # The heads' raw words go to the processor, not into another layer's buffer: 16 bits
            # there cost little and keep the scores fine enough to rank (8-bit logits in steps
            # of 1/8 tie many detections' scores and cost mAP; see the README's figures).
            head=_formats("the convolutions feeding a [yolo] layer (after conv)", {"activation_bits": 16}),
            route=_formats("a [route] of several layers: its concatenation's format"),
        ),
        layers=Table("overrides of one layer, by name layer<i> (Darknet's layer index i; after its kind)",
                     _formats("overrides of one layer")),
        search=Section(
            "per-layer word-length search (compress/word_lengths.py): each conv layer's weight and map word "
            "lengths narrowed while the deployed val mAP@0.5 stays within `budget` of float; the chosen bits "
            "become the cascade's layer entries, written to quantize/search.yaml",
            budget=Key(float, None, "largest accepted drop of deployed val mAP@0.5 from float; null = no search",
                       nullable=True, low=0.0, high=1.0, before=None),
            widths=Key(list, [7, 6, 5, 4], "word lengths tried below each layer's own, widest first", of=int,
                       length=(1, 16), low=2, high=32, before=[7, 6, 5, 4]),
            images=Key(int, 100, "val images each trial is scored on (spread over the split)", low=1, before=100),
        ),
    ),
    qat=qat_section(0.0001, 8, "One or two recover most of what 8-bit heads or 6-bit maps lose."),
    export=Section(
        "files for the accelerator",
        tiles=Key(list, [8, 8], "[Tcout, Tcin]: the weight buffers' output- and input-channel tile "
                  "(WeightBuffer[Tcout][Tcin][K][K]); weights are stored tile by tile, zero-padded", of=int, length=2,
                  low=1),
        formats=Key(list, list(EXPORT_FORMATS), "files to write: bin (every layer in one blob with an index), "
                    "mem, coe, mif (the layers small enough for block RAM), c (a header with every layer)", of=str,
                    choices=EXPORT_FORMATS, length=(1, 5)),
        rom_max_bits=Key(int, 589_824, "a parameter of at most this many bits also gets mem/coe/mif images (the "
                         "default: 16 block RAMs of 36 Kb)", low=0),
        test_vectors=Key(int, 2, "test images written as input words with their expected head words", low=0),
        clock_mhz=Key(float, 150.0, "the accelerator's clock, for the cost table's frames per second (seed 001: "
                      "150 MHz)", low=0.001),
        bytes_per_cycle=Key(float, 8.0, "memory bytes the accelerator moves per clock (one 64-bit AXI port)",
                            low=0.001),
        hls=Section(
            "the accelerator as HLS C++ (seed 001's Algorithm 1) with its C simulation test bench",
            enabled=Key(bool, True, "write the HLS source, the test bench, a Makefile and CMakeLists.txt and the "
                        "layer vectors (needs bin and c among the formats)", before=False),
            pixel_tiles=Key(list, [26, 26], "[rows, columns] of a conv's output map computed per pixel tile "
                            "(even: a fused pool's windows and Winograd's 2x2 tiles never straddle two)", of=int,
                            length=2, low=2, high=1024, before=[26, 26]),
            vectors=Key(int, 64, "synthesised layer-vector cases per layer at most (each one input map), added to "
                        "the first test image's where it leaves a rounding tie, a saturation or a weight word "
                        "untested", low=0, high=4096, before=64),
        ),
    ),
    verify=Section(
        "the bit-true check of the exported files",
        source=Key(str, "bin", "which files the engine rebuilds the graph from: bin or c", choices=("bin", "c")),
        sqnr_images=Key(int, 16, "test images the per-layer SQNR and the profiling plot are measured on", low=1),
    ),
    gate=Section(
        "the gates: prune exits 1 when the pruned model fails min_map50 / max_drop, verify when the deployed "
        "model fails min_deployed / max_deployed_drop",
        min_map50=Key(float, 0.0, "prune: lowest accepted test mAP@0.5 of the fine-tuned model", low=0.0, high=1.0),
        max_drop=Key(float, 1.0, "prune: largest accepted drop of test mAP@0.5 from the trained model", low=0.0,
                     high=1.0),
        metric=Key(str, "map50", "verify: the figure gated, map50 (mAP@0.5) or map50_95 (COCO mAP@[.5:.95])",
                   choices=("map50", "map50_95")),
        min_deployed=Key(float, 0.0, "verify: lowest accepted deployed (bit-true) value of the metric", low=0.0,
                         high=1.0),
        max_deployed_drop=Key(float, 0.005, "verify: largest accepted drop of the metric from the float model",
                              low=0.0, high=1.0),
    ),
    eval=Section(
        "evaluation as Darknet's `detector map` does it",
        conf=Key(float, 0.005, "score floor of the detections evaluated", low=0.0, high=1.0),
        nms_iou=Key(float, 0.45, "IoU of the class-wise non-maximum suppression", low=0.0, high=1.0),
        threshold=Key(float, 0.25, "confidence at which precision, recall and F1 are reported", low=0.0, high=1.0),
        draw=Key(int, 8, "test images drawn with their predicted boxes", low=0),
    ),
)
