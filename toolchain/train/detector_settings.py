"""A detector's training settings and the values each choice may take, without torch.

`DetectorSettings` is what `train.detector.train_detector` runs by: its defaults are the
recipe's `train` defaults (`pipelines/detector_schema.py` reads them here, so `validate`
loads no training code); the augmentation strengths are `Augment`'s (data/augmentation.py),
each defined there once.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from toolchain.data.augmentation import Augment

OPTIMIZERS = ("sgd", "adam", "adamw")
WARMUPS = ("darknet", "linear")
SCHEDULES = ("cosine", "steps", "constant")
AMPS = ("auto", "off", "bf16")
BOX_LOSSES = ("mse", "giou")           # train/yolo_loss.py's box terms


@dataclass(frozen=True)
class DetectorSettings(Augment):
    """Training settings; the recipe keys are documented in `pipelines/detector_schema.py`.

    The augmentation's strengths are Augment's fields (data/detection_batches.py explains each)."""

    epochs: int = 100
    # a budget of images seen instead of `epochs` (0: use epochs): the epochs are that many
    # images over the split's images per epoch, rounded up, so warm-up and decay scale to it
    images: int = 0
    batch_size: int = 16              # over all processes
    optimizer: str = "sgd"            # SGD as Darknet's: momentum, no Nesterov
    lr: float = 0.02
    momentum: float = 0.9             # Adam's beta1
    weight_decay: float = 5e-4        # conv weights only (Darknet's decay); AdamW: decoupled
    warmup_epochs: float = 2.0
    warmup: str = "linear"
    schedule: str = "cosine"
    final_lr: float = 0.02
    steps: tuple = (0.8, 0.9)
    step_scale: float = 0.1
    ema: float = 0.0
    ema_ramp: float = 200.0           # EMA decay after u updates: ema * (1 - exp(-u / ema_ramp))
    box_loss: str = "mse"
    iou_normalizer: float = 0.75      # giou: weight of the box term (AlexeyAB's default)
    # multi-scale training: each batch at a size drawn from the multiples of the network's stride
    # within size x (1 +- multiscale) (`step_input_size`); 0: always the cfg's size
    multiscale: float = 0.0
    eval_every: int = 0
    # stop after `patience` validation checks (every eval_every epochs) without an mAP@0.5 gain of
    # more than min_delta (train/plateau.py); 0: run the whole budget
    patience: int = 0
    min_delta: float = 0.0
    checkpoint_every: int = 5
    # auto: bf16 autocast on CUDA (fp16 where unsupported), fp32 on CPU; bf16 on an AMX CPU runs ~3x faster.
    amp: str = "auto"
    threads: int = 0                  # 0: the cores this process may use, shared among local ranks
    channels_last: bool = True        # NHWC memory layout: oneDNN's fast path on CPU
    # The first steps' gradients are huge, and SGD at lr 0.01 without clipping stalls for good.
    grad_clip: float = 10.0
    # Network slimming's L1 penalty on every batch-norm scale (gamma): drives the channels that
    # do not matter to |gamma| ~ 0, so that pruning them (compress/bn_prune.py) costs little.
    sparsity: float = 0.0
    # weight of the distillation term (train/distillation.py) when train_detector is given a
    # teacher; the prune stage's fine-tuning sets it from prune.distill
    distill: float = 0.0

    def augment(self) -> Augment:
        """The augmentation strengths alone, as `DetectionImages` takes them."""
        names = {f.name for f in fields(Augment)}
        return Augment(**{name: getattr(self, name) for name in names})
