"""Quantization-aware fine-tuning: an integer graph's weights and biases trained in its own arithmetic.

The qat stage (`pipelines/deployment.py`) runs `fine_tune` on the quantize stage's graph, with
a family's `QatTask` (what one batch is, the loss on the graph's words, the validation figure).
Every op computes as the deployed circuit does (`fixedpoint/graph_training.py`: each op's
kernel forward, a straight-through gradient back), so the graph it returns is the network
that was trained, word for word: export writes it as it is.

The loop: Adam on the parameters' real values; batches in an order drawn from (seed, epoch),
never from a running generator, so a stopped run resumes bit for bit. After every epoch the
graph the values give (`with_values`) is scored on the validation split with the engine; the
run ends holding the best-scoring graph, where "epoch 0" (the quantize stage's own graph)
takes part, so fine-tuning never hands on a graph that scores worse on validation than
post-training quantization did. Formats and exponents are the quantize stage's and are never
re-fitted: a trained value that leaves its format's range saturates as it would have
deployed (and its gradient stops there, the clipped straight-through estimator).

Checkpoints (`checkpoint.save`) hold the values, the optimizer, the best values and the
history; Ctrl-C is taken at the next epoch boundary (a second one stops at once, saving
nothing more), and the same command resumes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
from tqdm import tqdm

from toolchain.data.detection_batches import epoch_order
from toolchain.errors import RunFailure
from toolchain.fixedpoint import engine, graph_training
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.train import checkpoint
from toolchain.train.stop_request import StopRequest, held_signals, stopped_at_once

HISTORY = ("epoch", "loss", "val")


@dataclass(frozen=True)
class QatTask:
    """What a family gives the loop."""
    count: int                                          # training samples
    batch: Callable[[np.ndarray, int], tuple]           # (sample indices, epoch) -> (graph inputs, targets)
    until: frozenset                                    # the tensors the loss reads
    loss: Callable[[dict, object], torch.Tensor]        # (forward's words, targets) -> mean loss of the batch
    score: Callable[[IntegerGraph], tuple]              # a graph's validation figures, higher better, in order
    figure: str                                         # what score's first figure is ("accuracy", "mAP@0.5")
    test: Callable[[IntegerGraph], float]               # a graph's figure on the test split (as verify scores it)
    test_inputs: Callable[[], Iterable[dict]]           # the test split's graph inputs, in chunks


@dataclass(frozen=True)
class QatSettings:
    epochs: int
    lr: float
    batch_size: int
    checkpoint_every: int


@dataclass
class QatResult:
    graph: IntegerGraph
    history: dict                 # per epoch 0..N: epoch, mean training loss (None at 0), validation figure
    best_epoch: int               # 0: no epoch scored better on validation than the quantize stage's graph
    resumed_from: int | None
    seconds: float                # this call's wall time (a resumed run's earlier epochs not counted)


def fine_tune(graph: IntegerGraph, task: QatTask, settings: QatSettings, seed: int, checkpoint_path: Path,
              run_digest: str) -> QatResult:
    """The graph whose trained parameters scored best on validation (see the module text)."""
    started = time.perf_counter()
    values = graph_training.trainable_values(graph)
    optimizer = torch.optim.Adam(list(values.values()), lr=settings.lr)
    saved = checkpoint.resumable(checkpoint_path, run_digest, lambda s: _expect(s, values, optimizer, settings))
    if saved is None:
        score = tuple(task.score(graph))
        history = {"epoch": [0], "loss": [None], "val": [score[0]]}
        best = {"values": _copy(values), "epoch": 0, "score": score}
        start = 0
    else:
        with torch.no_grad():
            for name, value in values.items():
                value.copy_(saved["values"][name])
        optimizer.load_state_dict(saved["optimizer"])
        history = saved["history"]
        best = {"values": saved["best_values"], "epoch": saved["best_epoch"], "score": tuple(saved["best_score"])}
        start = saved["epoch"]
    saved_at = None

    def save(epoch: int, finished: bool) -> None:
        nonlocal saved_at
        with held_signals():
            checkpoint.save(checkpoint_path, {
                "values": _copy(values), "optimizer": optimizer.state_dict(), "history": history,
                "best_values": best["values"], "best_epoch": best["epoch"], "best_score": list(best["score"]),
                "epoch": epoch, "finished": finished, "digest": run_digest})
            saved_at = epoch

    bar = tqdm(range(start, settings.epochs), desc="qat", leave=False, dynamic_ncols=True, initial=start,
               total=settings.epochs, mininterval=0.5)
    try:
        with StopRequest() as stop:
            for epoch in bar:
                order = epoch_order(task.count, seed, epoch)
                total, seen = 0.0, 0
                for i in range(0, len(order), settings.batch_size):
                    indices = order[i:i + settings.batch_size]
                    inputs, targets = task.batch(indices, epoch)
                    optimizer.zero_grad(set_to_none=True)
                    words = graph_training.forward(graph, inputs, values, until=set(task.until))
                    loss = task.loss(words, targets)
                    loss.backward()
                    optimizer.step()
                    total, seen = total + loss.item() * len(indices), seen + len(indices)
                    bar.set_postfix(loss=f"{total / seen:.4g}", refresh=False)
                score = tuple(task.score(graph_training.with_values(graph, values)))
                for name, value in zip(HISTORY, (epoch + 1, total / max(seen, 1), score[0])):
                    history[name].append(value)
                if score > best["score"]:
                    best = {"values": _copy(values), "epoch": epoch + 1, "score": score}
                bar.set_postfix(loss=f"{total / max(seen, 1):.4g}", val=f"{score[0]:.4f}", best=best["epoch"],
                                refresh=False)
                if stop.agreed():
                    save(epoch + 1, False)
                    raise RunFailure(f"qat interrupted after epoch {epoch + 1}; checkpoint saved to "
                                     f"{checkpoint_path}; run the same command again to resume")
                if (epoch + 1) % settings.checkpoint_every == 0 and epoch + 1 < settings.epochs:
                    save(epoch + 1, False)
    except KeyboardInterrupt:
        raise RunFailure(stopped_at_once(checkpoint_path, None if saved_at is None else f"epoch {saved_at}")) from None
    finally:
        bar.close()
    save(settings.epochs, True)
    tuned = graph_training.with_values(graph, best["values"])
    return QatResult(tuned, history, best["epoch"], None if saved is None else start,
                     time.perf_counter() - started)


def _copy(values: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: value.detach().clone() for name, value in values.items()}


def _expect(saved: dict, values: dict, optimizer, settings: QatSettings) -> None:
    """What `fine_tune` resumes from (the dict its `save` writes)."""
    reference = _copy(values)
    checkpoint.like_state(checkpoint.value(saved, "values", dict), reference, "values")
    checkpoint.like_state(checkpoint.value(saved, "best_values", dict), reference, "best_values")
    checkpoint.like_optimizer(checkpoint.value(saved, "optimizer", dict), optimizer)
    epoch = checkpoint.counter(saved, "epoch", 0, settings.epochs)
    checkpoint.counter(saved, "best_epoch", 0, epoch)
    score = checkpoint.value(saved, "best_score", list)
    if not score or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in score):
        raise checkpoint.Unusable("'best_score' is not a list of numbers")
    history = checkpoint.value(saved, "history", dict)
    checkpoint.series(history, HISTORY, epoch + 1, allow_none=True)
    if history["epoch"] != list(range(epoch + 1)):
        raise checkpoint.Unusable("'history' epochs are not 0 to 'epoch'")


def check_exact(tuned: IntegerGraph, task: QatTask) -> dict:
    """The tuned graph's engine words on the test split equal to the fine-tuning forward pass
    for the tensors the loss reads (exact by construction: a difference is a toolchain bug,
    a RunFailure); how many samples and which tensors were compared."""
    values = graph_training.trainable_values(tuned)
    keep, samples = sorted(task.until), 0
    for inputs in task.test_inputs():
        with torch.no_grad():
            trained = graph_training.forward(tuned, inputs, values, until=set(keep))
        deployed = engine.run(tuned, inputs, keep=keep)
        for name in keep:
            if not np.array_equal(trained[name].numpy(), deployed.words(name)):
                raise RunFailure(f"qat: the fine-tuned graph's {name} words differ from the training forward pass "
                                 f"(a toolchain bug; please report it)")
        samples += len(next(iter(inputs.values())))
    return {"samples": samples, "tensors": keep}
