"""Training loop for small classifiers such as the chain-code MLP (back-propagation).

One plain loop: forward, loss, backward, step; then the three splits' losses for the
performance curves, and early stopping on the validation loss (MATLAB stops after
`max_fail` validation checks without improvement; here `patience` epochs). The best
validation state is what the run keeps. `batch_size: 0` is batch training over the whole
split, as MATLAB's `traingd` does.

The loop saves a checkpoint every `checkpoint_every` epochs and, on Ctrl-C, at the end of
the epoch under way; a run given the same digest resumes from it, once `checkpoint.expect_classifier`
has found it fit for this network, optimizer and epoch count. A second Ctrl-C stops at once and
saves nothing (see `stop_request`). Mini-batch order is drawn from a generator seeded by
(seed, epoch), so a resumed run continues bit for bit where it stopped.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.nn.functional as F
from tqdm import tqdm

from toolchain.errors import RunFailure
from toolchain.train import checkpoint
from toolchain.train.optimizer import make_optimizer
from toolchain.train.plateau import Plateau
from toolchain.train.stop_request import StopRequest, held_signals, stopped_at_once



@dataclass
class Fit:
    history: dict = field(default_factory=lambda: {"epoch": [], "train": [], "val": [], "test": [], "val_accuracy": []})
    best_epoch: int = 0
    best_val: float = float("inf")
    epochs_run: int = 0
    resumed_from: int | None = None
    stop_reason: str = ""              # plateau.REASONS


def loss_fn(name: str, outputs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    if name == "mse":       # MATLAB's mse: mean over samples and outputs of one-hot targets
        return F.mse_loss(outputs, F.one_hot(labels, outputs.shape[1]).to(outputs.dtype))
    if name == "cross_entropy":
        return F.cross_entropy(outputs, labels)
    raise ValueError(f"unknown loss {name!r}")


def fit(model: torch.nn.Module, splits: dict, settings, seed: int, checkpoint_path: Path, run_digest: str,
        device: str = "cpu", on_epoch: Callable[[int], None] | None = None) -> Fit:
    """Train `model` on splits {"train": (x, y), "val": (x, y), "test": (x, y)}.

    The model ends holding the weights of its best validation epoch.
    """
    model.to(device)
    data = {name: (x.to(device), y.to(device)) for name, (x, y) in splits.items()}
    kind = "sgd" if settings.optimizer == "gd" else settings.optimizer      # gd: the recipes' name for SGD
    optimizer = make_optimizer(kind, model.parameters(), settings.lr, settings.momentum,
                               weight_decay=settings.weight_decay)
    state = Fit()
    best_weights = copy.deepcopy(model.state_dict())
    start = 0
    saved = checkpoint.resumable(checkpoint_path, run_digest,
                                 lambda saved: checkpoint.expect_classifier(saved, model, optimizer, settings.epochs))
    if saved is not None:
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        best_weights = saved["best_model"]
        state.history, state.best_epoch, state.best_val = saved["history"], saved["best_epoch"], saved["best_val"]
        start = state.resumed_from = saved["epoch"]
    saved_at = start if saved is not None else None
    # The stop rule shared with the detector: `patience` epochs without a validation loss lower by
    # more than `min_delta`. It reads the loss history, so a run stopped at the epoch its patience
    # ran out has no epoch left when resumed, as the straight run had not.
    plateau = Plateau(settings.patience, getattr(settings, "min_delta", 0.0), higher=False)
    has_val = bool(len(data["val"][0]))
    end = start if start and has_val and plateau.stops(state.history["val"]) else settings.epochs

    def save(epoch: int, finished: bool) -> None:
        nonlocal saved_at
        with held_signals():         # a Ctrl-C now is taken once saved_at tells what is on disk
            checkpoint.save(checkpoint_path, {
                "arch": model.arch(), "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                "best_model": best_weights, "best_epoch": state.best_epoch, "best_val": state.best_val,
                "history": state.history, "epoch": epoch, "finished": finished, "digest": run_digest,
            })
            saved_at = epoch

    x_train, y_train = data["train"]
    bar = tqdm(range(start, end), desc="train", leave=False, dynamic_ncols=True,
               initial=start, total=settings.epochs, mininterval=0.5)
    try:
        with StopRequest() as stop:
            for epoch in bar:
                model.train()
                seen, total = 0, 0.0
                for batch in _batches(len(x_train), settings.batch_size, seed, epoch, device):
                    optimizer.zero_grad(set_to_none=True)
                    loss = loss_fn(settings.loss, model(x_train[batch]), y_train[batch])
                    loss.backward()
                    optimizer.step()
                    count = len(y_train[batch])
                    seen, total = seen + count, total + loss.item() * count
                # The training loss is the one the steps saw (before each update), as MATLAB plots it;
                # a separate pass over the largest split would double the epoch's cost.
                losses, val_accuracy = _evaluate(model, {k: v for k, v in data.items() if k != "train"}, settings.loss)
                losses = {"train": total / max(seen, 1), **losses}
                for name, value in [("epoch", epoch + 1), *losses.items(), ("val_accuracy", val_accuracy)]:
                    state.history[name].append(value)
                # Without a validation split every epoch counts as the best: no early stop.
                if losses["val"] < state.best_val or not len(data["val"][0]):
                    state.best_val, state.best_epoch = float(losses["val"]), epoch + 1
                    best_weights = copy.deepcopy(model.state_dict())
                bar.set_postfix(loss=f"{losses['train']:.4f}", val=f"{losses['val']:.4f}", best=state.best_epoch,
                                refresh=False)
                if on_epoch is not None:
                    on_epoch(epoch + 1)
                if stop.agreed():       # Ctrl-C: stop at this epoch boundary, resumable exactly
                    save(epoch + 1, False)
                    raise RunFailure(f"training interrupted after epoch {epoch + 1}; checkpoint saved to "
                                     f"{checkpoint_path}; run the same command again to resume")
                if (epoch + 1) % settings.checkpoint_every == 0:
                    save(epoch + 1, False)
                if has_val and plateau.stops(state.history["val"]):
                    break
            if stop.agreed():           # asked after the last epoch's check: the run is whole, and stops here
                save(len(state.history["epoch"]), False)
                raise RunFailure(f"training interrupted after its last epoch; checkpoint saved to {checkpoint_path}; "
                                 f"run the same command again to finish")
    except KeyboardInterrupt:             # a second Ctrl-C, perhaps mid-epoch: nothing more is saved
        raise RunFailure(stopped_at_once(checkpoint_path, None if saved_at is None else f"epoch {saved_at}")) from None
    finally:
        bar.close()
    state.epochs_run = len(state.history["epoch"])
    state.stop_reason = plateau.reason(state.history["val"]) if has_val else "no validation"
    model.load_state_dict(best_weights)
    save(state.epochs_run, True)
    return state


def _batches(count: int, batch_size: int, seed: int, epoch: int, device: str):
    if batch_size <= 0 or batch_size >= count:
        yield slice(None)
        return
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed * 100003 + epoch)).to(device)
    for i in range(0, count, batch_size):
        yield order[i:i + batch_size]


@torch.no_grad()
def _evaluate(model, data: dict, loss_name: str) -> tuple[dict, float]:
    model.eval()
    losses = {}
    val_accuracy = 0.0
    for name, (x, y) in data.items():
        if len(x) == 0:
            losses[name] = float("nan")
            continue
        out = model(x)
        losses[name] = float(loss_fn(loss_name, out, y))
        if name == "val":
            val_accuracy = float((out.argmax(1) == y).float().mean())
    return losses, val_accuracy
