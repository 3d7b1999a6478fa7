"""Training loop for Darknet YOLO detectors (YOLOv3-tiny and its edits), CPU or CUDA, one
process or several under `torchrun`.

One plain loop: batch, forward, `YoloLoss`, backward, step. Darknet's recipe is there:
SGD with momentum, weight decay on conv weights only (not on batch-norm scales or
biases), burn-in, `policy=steps`. The defaults are what trained the CPU recipe
(benchmarks/detector_train_cpu.py) best in a fixed time here: SGD at 0.02 with gradient
clipping, a linear warm-up, cosine decay, and heads started at the data's prior
(`init_head_priors`, for a newly built model). Adam and AdamW, and an EMA of the
weights, are options (neither helped in short runs: Adam at 1e-3 blew up in its first
epoch, EMA 0.999 changed mAP by -0.005).

Learning rate at step s of S (steps = optimizer updates; B = burn-in steps =
warmup_epochs * steps per epoch): lr * warm(s) * schedule(s / S), where warm is
Darknet's (s / B)^4 (`warmup: darknet`, its `burn_in` with `power=4`) or s / B
(`warmup: linear`), and 1 after B; schedule is cosine from 1 down to `final_lr`, Darknet's
`policy=steps` (times `step_scale` at each fraction in `steps`), or constant.

Checkpoints (`checkpoint.save`: atomic, plain dicts, `weights_only`-safe) are written
every `checkpoint_every` epochs, at the end, and when the run is stopped; a run given the
same digest resumes from one. Ctrl-C (SIGINT, or SIGTERM) is taken at the next step
boundary (or at the end of the epoch under way, its evaluation included), so the saved state
is exactly that of a finished step and the resumed run goes on bit for bit (same device and
thread count): image order and augmentation are drawn from (seed, epoch, index), never from
a running generator. A second Ctrl-C stops at once and saves nothing (it may come mid-step),
so the last checkpoint stays what it was. A checkpoint is resumed from only once
`checkpoint.expect_detector` has found it fit for this network, optimizer, EMA and schedule.

Distributed (`torchrun --nproc_per_node=K`): RANK, WORLD_SIZE and LOCAL_RANK come from the
environment; gloo on CPU, nccl on CUDA (one GPU per process). `batch_size` is the global
batch: each step every rank takes every K-th image of the same global batch, so the
images seen do not depend on K. DistributedDataParallel averages gradients and broadcasts
rank 0's batch-norm statistics, so all ranks hold the same weights; only rank 0 evaluates,
writes checkpoints and shows the bar, and its decisions (stop, best epoch) are shared.

Settings (`DetectorSettings`, or a dict with some of its names): the defaults live in the
dataclass (train/detector_settings.py); what each recipe key means is in
`pipelines/detector_schema.py` (the recipe's `train` section, which takes its defaults from
there), and the few fields no recipe reaches are explained where they are defined.

The model ends holding the weights of its best validation epoch when `eval_every` is set
(EMA weights when `ema` is on), else those of the last epoch. The budget is `epochs`, or
`images` seen (turned into epochs for this split, so the schedule scales to the dataset);
with `patience` the run stops earlier on a plateau of validation mAP (`train/plateau.py`),
and `Fit.stop_reason` says which ended it.

Multi-scale training (`multiscale`, as Darknet's `random=1`): each step's batch is rendered at
the cfg's size and resized to a size drawn for that step (`step_input_size`); the anchors stay
in pixels, so at a larger input an object covers more of them, as it does when a user's camera
is nearer.

Distillation (`teacher`, `distill`): the prune stage fine-tunes the pruned model with the
unpruned one as a frozen teacher; each step runs it on the same batch (after the multi-scale
resize) and adds `distill` x train/distillation.py's term to the loss (the logged loss
includes it; box, obj and cls are the labels' terms alone).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from toolchain.data.detection_batches import DetectionImages, epoch_order
from toolchain.data.labelled_image import LabelledImage
from toolchain.errors import RunFailure, UserError
from toolchain.models.darknet import DarknetModel
from toolchain.models.darknet_cfg import layer_shapes
from toolchain.evaluation.detector import evaluate_images
from toolchain.parallel import worker_count
from toolchain.train import checkpoint
from toolchain.train.detector_settings import AMPS, BOX_LOSSES, OPTIMIZERS, SCHEDULES, WARMUPS, DetectorSettings
from toolchain.train.device import checked_device
from toolchain.train.distillation import distillation_loss
from toolchain.train.optimizer import make_optimizer
from toolchain.train.plateau import Plateau
from toolchain.train.stop_request import StopRequest, held_signals, stopped_at_once
from toolchain.train.yolo_loss import YoloLoss


def detector_settings(values: DetectorSettings | dict | None = None) -> DetectorSettings:
    """Checked DetectorSettings from DetectorSettings, a dict (a recipe's train section) or None;
    absent names keep their defaults, names that are not settings are left out."""
    if isinstance(values, DetectorSettings):
        settings = values
    else:
        names = {f.name for f in dataclasses.fields(DetectorSettings)}
        settings = DetectorSettings(**{k: v for k, v in (values or {}).items() if k in names})
    _check(settings)
    return settings


def _check(settings: DetectorSettings) -> None:
    problems = []
    for name, choices in (("optimizer", OPTIMIZERS), ("warmup", WARMUPS), ("schedule", SCHEDULES),
                          ("amp", AMPS), ("box_loss", BOX_LOSSES)):
        if getattr(settings, name) not in choices:
            problems.append(f"train.{name}: {getattr(settings, name)!r} is not one of {', '.join(choices)}")
    if not 0 <= settings.multiscale < 1:
        problems.append(f"train.multiscale: {settings.multiscale} must be in [0, 1)")
    if not 0 <= settings.mosaic <= 1:
        problems.append(f"train.mosaic: {settings.mosaic} must be a chance in [0, 1]")
    if settings.distill < 0:
        problems.append(f"prune.distill: {settings.distill} must be at least 0")
    if settings.images < 0 or settings.patience < 0 or settings.min_delta < 0:
        problems.append(f"train: images, patience and min_delta must be at least 0, not {settings.images}, "
                        f"{settings.patience} and {settings.min_delta}")
    if settings.epochs < 1 or settings.batch_size < 1:
        problems.append(f"train: epochs and batch_size must be at least 1, not {settings.epochs} and "
                        f"{settings.batch_size}")
    if not 0 <= settings.ema < 1:
        problems.append(f"train.ema: {settings.ema} must be in [0, 1)")
    if problems:
        raise UserError(*problems)


@dataclass
class Fit:
    history: dict = field(default_factory=lambda: {name: [] for name in HISTORY})
    best_epoch: int = 0
    best_map50: float | None = None
    epochs_run: int = 0
    resumed_from: tuple | None = None         # (epoch, step in epoch) the run went on from
    images_per_second: float = 0.0            # training steps only (data, forward, backward, update)
    train_seconds: float = 0.0                # time in training steps, over all epochs (resumed ones too)
    epochs_planned: int = 0                   # the budget in epochs (train.epochs, or train.images turned into epochs)
    stop_reason: str = ""                     # plateau.REASONS


HISTORY = ("epoch", "loss", "box", "obj", "cls", "lr", "seconds", "images_per_second", "val_map50", "val_map50_95")


# ---------------------------------------------------------------- processes and devices

@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0
    local_size: int = 1
    owns_group: bool = False      # this call started the process group, so it ends it

    @property
    def main(self) -> bool:
        return self.rank == 0


def join_world(device: str) -> World:
    """The torchrun process group, joined from RANK / WORLD_SIZE / LOCAL_RANK; a lone World without them."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World()
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    local_size = int(os.environ.get("LOCAL_WORLD_SIZE", str(size)))
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if str(device).startswith("cuda") else "gloo")
    return World(rank, size, local_rank, local_size, owns)


def local_device(device: str, world: World) -> torch.device:
    """This process's device: `device`, checked; under torchrun on CUDA, the GPU of its local rank."""
    chosen = torch.device(checked_device(str(device)))
    if chosen.type == "cuda" and world.size > 1:
        torch.cuda.set_device(world.local_rank)
        return torch.device("cuda", world.local_rank)
    return chosen


def use_threads(requested: int, world: World) -> int:
    threads = requested or max(worker_count(0) // world.local_size, 1)
    torch.set_num_threads(threads)
    return threads


def autocast_for(amp: str, device: torch.device):
    """(autocast dtype or None, whether a GradScaler is needed)."""
    if amp == "off" or (amp == "auto" and device.type != "cuda"):
        return None, False
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        return torch.float16, True
    return torch.bfloat16, False


# ---------------------------------------------------------------- optimisation

def _decay_groups(settings: DetectorSettings, model: torch.nn.Module) -> list[dict]:
    """Weight decay on conv weights only: Darknet decays weights, not BN scales or biases."""
    decayed = [p for p in model.parameters() if p.ndim == 4]
    others = [p for p in model.parameters() if p.ndim != 4]
    return [{"params": decayed, "weight_decay": settings.weight_decay}, {"params": others, "weight_decay": 0.0}]


def learning_rate(settings: DetectorSettings, step: int, total_steps: int, burn_in: int) -> float:
    warm = 1.0
    if step < burn_in:
        warm = (step / burn_in) ** 4 if settings.warmup == "darknet" else step / burn_in
    progress = step / max(total_steps, 1)
    if settings.schedule == "cosine":
        shape = settings.final_lr + (1 - settings.final_lr) * 0.5 * (1 + math.cos(math.pi * progress))
    elif settings.schedule == "steps":
        shape = settings.step_scale ** sum(progress >= s for s in settings.steps)
    else:
        shape = 1.0
    return settings.lr * warm * shape


class WeightEMA:
    """Exponential moving average of every float tensor of the state (weights and BN statistics)."""

    def __init__(self, model: torch.nn.Module, decay: float, ramp: float):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.decay, self.ramp, self.updates = decay, ramp, 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        keep = self.decay * (1 - math.exp(-self.updates / self.ramp))
        mine = [t for t in self.model.state_dict().values() if t.dtype.is_floating_point]
        theirs = [t for t in model.state_dict().values() if t.dtype.is_floating_point]
        torch._foreach_lerp_(mine, theirs, 1 - keep)

    def state(self) -> dict:
        return {"model": self.model.state_dict(), "updates": self.updates}

    def load(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.updates = int(state["updates"])


def init_head_priors(model: DarknetModel, objects_per_image: float = 8.0) -> None:
    """Start a fresh model's heads at the data's prior instead of at objectness 0.5.

    The conv feeding each [yolo] gets objectness biases log(p / (1 - p)), p = objects per
    image spread over all the model's predictions, and class biases for 1 / classes (the
    prior init of Lin et al.'s focal loss paper, as YOLOv5 does). From Darknet's zero
    biases every one of the thousands of empty predictions starts at 0.5 and their
    no-object gradient swamps the first steps. Call it on a newly built model only.
    """
    shapes = layer_shapes(model.sections)
    predictions = sum(len(head.mask) * shapes[head.layer][1] * shapes[head.layer][2] for head in model.yolo_heads)
    p_object = min(objects_per_image / predictions, 0.5)
    with torch.no_grad():
        for head in model.yolo_heads:
            conv = model.layers[head.layer - 1].conv
            if conv.bias is None:           # a head conv with batch norm: its beta is no prior
                continue
            bias = conv.bias.view(len(head.mask), head.classes + 5)
            bias[:, 4] = math.log(p_object / (1 - p_object))
            bias[:, 5:] = -math.log(max(head.classes - 1, 1))


# ---------------------------------------------------------------- the loop

@dataclass
class Progress:
    """Where the run is, and what a checkpoint must restore to continue it exactly."""

    epoch: int = 0                # current epoch (0-based)
    step: int = 0                 # steps done in it
    sums: dict = field(default_factory=lambda: {"loss": 0.0, "box": 0.0, "obj": 0.0, "cls": 0.0})
    images: int = 0               # images trained on in this epoch, all ranks
    seconds: float = 0.0          # step time in this epoch
    best_state: dict | None = None


def train_detector(model: DarknetModel, train: list[LabelledImage], val: list[LabelledImage], settings, seed: int,
                   checkpoint_path: Path, run_digest: str, device: str = "cpu",
                   on_epoch: Callable[[int], None] | None = None, teacher: DarknetModel | None = None) -> Fit:
    """Train `model` on `train`; check mAP50 on `val` every `eval_every` epochs. See the module notes.
    With `teacher` and `settings.distill` > 0 the loss has the distillation term of
    train/distillation.py added, from the teacher (frozen) on the same batches."""
    settings = detector_settings(settings)
    if settings.distill and teacher is None:
        raise ValueError("train_detector: distill is set but no teacher was given")
    world = join_world(device)
    try:
        return _train(model, train, val, settings, seed, Path(checkpoint_path), run_digest, world,
                      local_device(device, world), on_epoch, teacher if settings.distill else None)
    finally:
        if world.owns_group:
            dist.destroy_process_group()


@dataclass
class Tools:
    """What a step uses besides the model and the data."""

    optimizer: torch.optim.Optimizer
    criterion: YoloLoss
    ema: WeightEMA | None
    autocast: torch.dtype | None
    scaler: torch.amp.GradScaler | None
    teacher: DarknetModel | None = None


def make_tools(model: DarknetModel, settings: DetectorSettings, device: torch.device,
               teacher: DarknetModel | None = None) -> Tools:
    dtype, needs_scaler = autocast_for(settings.amp, device)
    if teacher is not None:
        if teacher.yolo_heads != model.yolo_heads:
            raise ValueError("distillation: the teacher's [yolo] heads (masks, anchors, classes) are not the student's")
        teacher = copy.deepcopy(teacher).to(device).eval().requires_grad_(False)
        if settings.channels_last:
            teacher.to(memory_format=torch.channels_last)
    return Tools(optimizer=make_optimizer(settings.optimizer, _decay_groups(settings, model), settings.lr,
                                          settings.momentum, betas=(settings.momentum, 0.999)),
                 criterion=YoloLoss(model.yolo_heads, model.net_width, model.net_height, settings.box_loss,
                                    settings.iou_normalizer),
                 ema=WeightEMA(model, settings.ema, settings.ema_ramp) if settings.ema else None,
                 autocast=dtype, scaler=torch.amp.GradScaler("cuda") if needs_scaler else None, teacher=teacher)


def planned_epochs(settings: DetectorSettings, train_images: int) -> int:
    """The run's budget in epochs: train.epochs, or train.images over the images one epoch
    trains on (whole batches), rounded up."""
    if not settings.images:
        return settings.epochs
    per_epoch = max(train_images // settings.batch_size, 1) * settings.batch_size
    return max(1, -(-settings.images // per_epoch))


def _train(model, train, val, settings, seed, checkpoint_path, run_digest, world, device, on_epoch,
           teacher) -> Fit:
    use_threads(settings.threads, world)
    if settings.batch_size % world.size:
        raise UserError(f"train.batch_size {settings.batch_size} must be a multiple of the {world.size} processes")
    if not train:
        raise UserError("train: the training split has no images")
    model.to(device)
    if settings.channels_last:
        model.to(memory_format=torch.channels_last)
    images = DetectionImages(train, model.net_width, model.net_height, settings.augment(), seed)
    val_images = None
    if settings.eval_every and val and world.main:
        val_images = DetectionImages(val, model.net_width, model.net_height)
    tools = make_tools(model, settings, device, teacher)
    fit, progress = Fit(), Progress()
    steps_per_epoch = max(len(images) // settings.batch_size, 1)
    epochs = fit.epochs_planned = planned_epochs(settings, len(images))
    plateau = Plateau(settings.patience, settings.min_delta)
    total_steps = epochs * steps_per_epoch
    burn_in = round(settings.warmup_epochs * steps_per_epoch)
    saved = checkpoint.resumable(checkpoint_path, run_digest, lambda saved: checkpoint.expect_detector(
        saved, model, tools.optimizer, tools.ema, tools.scaler, epochs, steps_per_epoch, HISTORY,
        tuple(f.name for f in dataclasses.fields(Progress))))
    if saved is not None:
        _resume(saved, model, tools, fit, progress)
    saved_at = fit.resumed_from
    net = model
    if world.size > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)

    def save(finished: bool) -> None:
        nonlocal saved_at
        with held_signals():         # a Ctrl-C now is taken once saved_at tells what is on disk
            _save(checkpoint_path, world, model, tools, progress, fit, run_digest, finished)
            saved_at = (progress.epoch, progress.step)

    def interrupted() -> RunFailure:
        save(False)
        return RunFailure(f"training interrupted {_position(progress.epoch, progress.step)}; checkpoint saved to "
                          f"{checkpoint_path}; run the same command again to resume")

    bar = tqdm(total=total_steps, initial=progress.epoch * steps_per_epoch + progress.step, desc="train",
               unit="step", leave=False, dynamic_ncols=True, mininterval=0.5, disable=not world.main)
    try:
        with StopRequest() as stop:
            # the plateau rule reads the checks' history, so a resumed run that had stopped stays stopped
            while progress.epoch < epochs and not plateau.stops(fit.history["val_map50"]):
                epoch = progress.epoch
                images.set_epoch(epoch)
                order = epoch_order(len(images), seed, epoch)
                net.train()
                while progress.step < steps_per_epoch:
                    if stop.agreed(world, device):      # at a step boundary: the state is a finished step's
                        raise interrupted()
                    step = epoch * steps_per_epoch + progress.step
                    chosen = order[progress.step * settings.batch_size:(progress.step + 1) * settings.batch_size]
                    lr = learning_rate(settings, step, total_steps, burn_in)
                    started = time.perf_counter()
                    size = step_input_size(settings, model, seed, epoch, progress.step)
                    parts = _train_step(net, model, images, chosen[world.rank::world.size], tools, lr, settings, device,
                                        size)
                    _record_step(progress, parts, len(chosen), time.perf_counter() - started, bar)
                last_lr = learning_rate(settings, (epoch + 1) * steps_per_epoch - 1, total_steps, burn_in)
                _end_epoch(fit, progress, settings, epochs, world, device, last_lr, steps_per_epoch,
                           tools.ema.model if tools.ema else model, val_images)
                if on_epoch is not None:
                    on_epoch(epoch + 1)
                if stop.agreed(world, device):          # asked during the epoch's last step or its evaluation
                    raise interrupted()
                if (epoch + 1) % settings.checkpoint_every == 0 and progress.epoch < epochs:
                    save(False)
            if stop.agreed(world, device):              # asked during the last periodic save
                raise interrupted()
    except KeyboardInterrupt:       # a second signal, perhaps mid-step: the last checkpoint stays as it was
        where = None if saved_at is None else _position(*saved_at).removeprefix("after ").removeprefix("at ")
        raise RunFailure(stopped_at_once(checkpoint_path, where)) from None
    finally:
        bar.close()
    _finish(fit, progress, model, tools.ema)
    fit.stop_reason = plateau.reason(fit.history["val_map50"])
    _adopt_main_state(model, world)
    save(True)
    return fit


def _position(epoch: int, step: int) -> str:
    """Where a run of `epoch` whole epochs and `step` steps into the next one stands, in words."""
    return f"after epoch {epoch}" if step == 0 and epoch else f"at epoch {epoch + 1}, step {step}"


def _record_step(progress: Progress, parts: dict, images: int, seconds: float, bar) -> None:
    if not math.isfinite(parts["loss"]):
        raise RunFailure(f"training diverged: the loss is {parts['loss']} at epoch {progress.epoch + 1}, step "
                         f"{progress.step + 1}; lower train.lr or set train.grad_clip (the last checkpoint is kept)")
    progress.seconds += seconds
    progress.images += images
    progress.step += 1
    for name, value in parts.items():
        progress.sums[name] += value
    bar.update(1)
    bar.set_postfix(epoch=progress.epoch + 1, loss=f"{parts['loss']:.3f}",
                    img_s=f"{progress.images / max(progress.seconds, 1e-9):.1f}", refresh=False)


def _save(path: Path, world: World, model, tools: Tools, progress: Progress, fit: Fit, digest: str,
          finished: bool) -> None:
    """Rank 0 writes; every rank waits for it, so a resume on any rank reads the same file."""
    if world.main:
        checkpoint.save(path, {
            "cfg": model.cfg_text(), "model": model.state_dict(), "optimizer": tools.optimizer.state_dict(),
            "ema": tools.ema.state() if tools.ema else None,
            "scaler": tools.scaler.state_dict() if tools.scaler else None,
            "progress": dataclasses.asdict(progress), "history": fit.history, "best_epoch": fit.best_epoch,
            "best_map50": fit.best_map50, "finished": finished, "digest": digest,
        })
    if world.size > 1:
        dist.barrier()


def _adopt_main_state(model: torch.nn.Module, world: World) -> None:
    """Rank 0's weights and statistics on every rank.

    Parameters agree already; batch-norm statistics do not after the last step, whose
    forward updated each rank's own (DDP broadcasts rank 0's at the start of each forward,
    so rank 0's are what the run would go on with).
    """
    if world.size == 1:
        return
    with torch.no_grad():
        for tensor in model.state_dict().values():
            dist.broadcast(tensor, src=0)


def step_input_size(settings: DetectorSettings, model: DarknetModel, seed: int, epoch: int,
                    step: int) -> tuple[int, int]:
    """(width, height) of the input of one training step: the cfg's, or with `multiscale` a width
    drawn from the multiples of the network's stride (its input over its coarsest [yolo] grid)
    within net_w x (1 +- multiscale), and the height in the cfg's aspect, rounded to the stride.
    Drawn from (seed, epoch, step), so a resumed run and every DDP rank draw the same."""
    net_w, net_h = model.net_width, model.net_height
    if not settings.multiscale:
        return net_w, net_h
    shapes = layer_shapes(model.sections)
    stride = max(net_w // shapes[head.layer][2] for head in model.yolo_heads)
    low = max(stride, math.ceil(net_w * (1 - settings.multiscale) / stride) * stride)
    high = max(low, math.floor(net_w * (1 + settings.multiscale) / stride) * stride)
    rng = np.random.default_rng([seed, epoch, step, 0x5CA1E])
    width = int(low + stride * rng.integers(0, (high - low) // stride + 1))
    return width, max(stride, round(net_h * width / net_w / stride) * stride)


def _train_step(net, model, images, indices, tools: Tools, lr: float, settings, device,
                size: tuple[int, int]) -> dict:
    batch, targets = images.batch(indices)
    batch = batch.to(device, non_blocking=True)
    if size != (model.net_width, model.net_height):
        # The boxes are normalised to the input, so they stay; the image is resized (Ultralytics does the same).
        batch = torch.nn.functional.interpolate(batch, size=size[::-1], mode="bilinear", align_corners=False)
        if settings.channels_last:
            batch = batch.contiguous(memory_format=torch.channels_last)
    for group in tools.optimizer.param_groups:
        group["lr"] = lr
    with torch.autocast(device.type, dtype=tools.autocast, enabled=tools.autocast is not None):
        raws = net(batch)
        if tools.teacher is not None:
            with torch.no_grad():
                taught = tools.teacher(batch)
    loss, parts = tools.criterion(raws, targets.to(device), size)
    if tools.teacher is not None:
        loss = loss + settings.distill * distillation_loss(raws, taught, model.yolo_heads)
    tools.optimizer.zero_grad(set_to_none=True)
    if tools.scaler is not None:
        tools.scaler.scale(loss).backward()
        tools.scaler.unscale_(tools.optimizer)
    else:
        loss.backward()
    if settings.sparsity > 0:
        _add_sparsity_gradient(model, settings.sparsity)
    if settings.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
    if tools.scaler is not None:
        tools.scaler.step(tools.optimizer)
        tools.scaler.update()
    else:
        tools.optimizer.step()
    if tools.ema is not None:
        tools.ema.update(model)
    return {"loss": float(loss.detach()), **parts}


def _add_sparsity_gradient(model: torch.nn.Module, strength: float) -> None:
    """The subgradient of strength * sum |gamma| over the batch-norm layers (Liu et al. 2017).

    Added after DDP has averaged the loss gradients, to the same weights on every rank, so the
    ranks stay identical.
    """
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d) and module.weight.grad is not None:
            module.weight.grad.add_(torch.sign(module.weight.detach()), alpha=strength)


def _end_epoch(fit, progress, settings, epochs, world, device, lr, steps_per_epoch, scored_model, val_images) -> None:
    epoch = progress.epoch + 1
    sums = _mean_over_ranks(progress.sums, world, device)
    fit.history["epoch"].append(epoch)
    for name in ("loss", "box", "obj", "cls"):
        fit.history[name].append(sums[name] / steps_per_epoch)
    fit.history["lr"].append(lr)
    fit.history["seconds"].append(progress.seconds)
    fit.history["images_per_second"].append(progress.images / max(progress.seconds, 1e-9))
    scores = (None, None)
    if settings.eval_every and (epoch % settings.eval_every == 0 or epoch == epochs):
        scores = _shared(_val_scores(scored_model, val_images, device), world)
    fit.history["val_map50"].append(scores[0])
    fit.history["val_map50_95"].append(scores[1])
    if scores[0] is not None and (fit.best_map50 is None or scores[0] > fit.best_map50):
        fit.best_map50, fit.best_epoch = scores[0], epoch
        progress.best_state = {k: v.detach().clone() for k, v in scored_model.state_dict().items()}
    progress.epoch, progress.step, progress.images, progress.seconds = epoch, 0, 0, 0.0
    progress.sums = dict.fromkeys(progress.sums, 0.0)


def _mean_over_ranks(sums: dict, world: World, device) -> dict:
    if world.size == 1:
        return dict(sums)
    values = torch.tensor([sums[k] for k in sums], dtype=torch.float64, device=device)
    dist.all_reduce(values)
    return {k: float(v) / world.size for k, v in zip(sums, values)}


def _val_scores(model, val_images, device) -> tuple:
    """(mAP50, mAP50-95) on the validation images with Darknet's `detector map` settings."""
    if val_images is None:
        return (None, None)
    report = evaluate_images(model, val_images, device=device).report
    return (report["map50"], report["map50_95"])


def _shared(value, world: World):
    """Rank 0's value on every rank."""
    if world.size == 1:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def _finish(fit: Fit, progress: Progress, model, ema) -> None:
    fit.epochs_run = len(fit.history["epoch"])
    seconds = np.array(fit.history["seconds"], float)
    rates = np.array(fit.history["images_per_second"], float)
    fit.train_seconds = float(seconds.sum())
    fit.images_per_second = float((rates * seconds).sum() / seconds.sum()) if seconds.sum() > 0 else 0.0
    if progress.best_state is not None:
        model.load_state_dict(progress.best_state)
    elif ema is not None:
        model.load_state_dict(ema.model.state_dict())
    if fit.best_epoch == 0:
        fit.best_epoch = fit.epochs_run


def _resume(saved: dict, model, tools: Tools, fit: Fit, progress: Progress) -> None:
    """Model, optimizer, EMA, scaler, progress and history as the checkpoint left them."""
    model.load_state_dict(saved["model"])
    tools.optimizer.load_state_dict(saved["optimizer"])
    if tools.ema is not None:
        tools.ema.load(saved["ema"])
    if tools.scaler is not None and saved["scaler"] is not None:      # none from a run on another device
        tools.scaler.load_state_dict(saved["scaler"])
    for key, value in saved["progress"].items():
        setattr(progress, key, value)
    fit.history, fit.best_epoch, fit.best_map50 = saved["history"], saved["best_epoch"], saved["best_map50"]
    fit.resumed_from = (progress.epoch, progress.step)

