"""Every key of a detector recipe (task: detector): type, default and meaning.

Defaults follow Darknet's YOLOv3-tiny (its cfg, 416 x 416, SGD with momentum and decay);
those of `train` are `DetectorSettings`' (train/detector.py), written there only;
`recipes/yolov3-tiny.yaml` lists every key with the same meaning as a comment, and the
CPU-sized `recipes/yolov3-tiny-cpu.yaml` changes the few that make it train on 2 cores.
"""

from toolchain.data.bin_scenes import STYLES
from toolchain.recipe import Key, Section
from toolchain.train.detector import AMPS, OPTIMIZERS, SCHEDULES, WARMUPS, DetectorSettings
from toolchain.train.yolo_loss import BOX_LOSSES

TRAIN = DetectorSettings()      # the train section's defaults are the training loop's own

SCHEMA = Section(
    "YOLOv3-tiny detector (seed 001)",
    task=Key(str, "detector", "which pipeline the recipe drives", choices=("detector",)),
    seed=Key(int, 0, "seed of the scene generator, anchors, weights and augmentation", low=0),
    device=Key(str, "cpu", "torch device for training: cpu, cuda or cuda:N"),
    workers=Key(int, 0, "processes for rendering and checking images; 0 = one per CPU core", low=0),
    model=Section(
        "the network: a Darknet cfg, edited",
        cfg=Key(str, "cfg/yolov3-tiny.cfg", "Darknet cfg file, relative to the recipe's folder"),
        size=Key(int, 416, "network input width = height, pixels (a multiple of 32)", low=32),
        width=Key(float, 1.0, "width multiplier of the conv filters (heads keep theirs)", low=0.01, high=4.0),
        anchors=Key(str, "cfg", "cfg (the cfg's anchors) or kmeans (fitted to the training boxes)",
                    choices=("cfg", "kmeans")),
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
            style=Key(str, "lab", "lab (training look) or shifted (other bins, light, camera height)",
                      choices=tuple(STYLES)),
            split=Key(list, [0.8, 0.1, 0.1], "train / val / test fractions", of=float, length=3, low=0.0),
        ),
    ),
    train=Section(
        "training (Darknet's recipe by default)",
        epochs=Key(int, TRAIN.epochs, "passes over the training images", low=1),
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
        grad_clip=Key(float, TRAIN.grad_clip, "clip the gradient norm to this; 0 = off (Darknet does not clip)",
                      low=0.0),
        flip=Key(float, TRAIN.flip, "chance of a horizontal flip", low=0.0, high=1.0),
        hue=Key(float, TRAIN.hue, "Darknet hue jitter (fraction of the hue circle)", low=0.0, high=0.5),
        saturation=Key(float, TRAIN.saturation, "Darknet saturation jitter (factor)", low=1.0),
        exposure=Key(float, TRAIN.exposure, "Darknet exposure jitter (factor)", low=1.0),
        scale=Key(float, TRAIN.scale, "random zoom in 1 +- scale", low=0.0, high=0.9),
        translate=Key(float, TRAIN.translate, "random shift, fraction of the network size", low=0.0, high=0.5),
        eval_every=Key(int, TRAIN.eval_every, "epochs between validation mAP checks (the best is kept); 0 = keep the "
                       "last", low=0),
        checkpoint_every=Key(int, TRAIN.checkpoint_every, "epochs between checkpoints (a stopped run resumes from "
                             "the last)", low=1),
        amp=Key(str, TRAIN.amp, "mixed precision: auto (bf16 on CUDA), off, or bf16 (also on CPU)", choices=AMPS),
        threads=Key(int, TRAIN.threads, "torch threads per process; 0 = the cores it may use", low=0),
    ),
    eval=Section(
        "evaluation as Darknet's `detector map` does it",
        conf=Key(float, 0.005, "score floor of the detections evaluated", low=0.0, high=1.0),
        nms_iou=Key(float, 0.45, "IoU of the class-wise non-maximum suppression", low=0.0, high=1.0),
        threshold=Key(float, 0.25, "confidence at which precision, recall and F1 are reported", low=0.0, high=1.0),
        draw=Key(int, 8, "test images drawn with their predicted boxes", low=0),
    ),
)
