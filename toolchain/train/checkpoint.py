"""Checkpoints: plain dicts of tensors and numbers, loadable with `weights_only=True`, and checked before use.

A checkpoint holds the architecture as plain data (`arch` for the MLP, the Darknet cfg text
`cfg` for the detector), so it never needs pickled code, and a `digest` of what produced it,
so a run resumes only from an unfinished checkpoint of the same recipe and data
(`resumable`).

Nothing in a loaded file is trusted: before a loop resumes from one (`resumable` with the
loop's `expect_*` check) or a stage uses a trained model (`load_trained_mlp`), every key it
reads is checked against what the reader expects: present, of the right type, counters
within range (epoch in [0, train.epochs], best epoch, history lengths), every tensor of a
state dict with the shape and dtype of the model it goes into, no key missing or extra,
optimizer state shaped like the optimizer's. A file that fails, or that cannot be read
(damaged, or one that would need pickled code to load), is refused with one line naming
the file and what to do: `<path>: not a usable checkpoint of this run (<why>); delete it to
start afresh`. There are no RNG states to check: the loops draw their randomness from
(seed, epoch), never from a saved generator.

Saving holds Ctrl-C until the file and its ownership record are both written
(`stop_request.held_signals`).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import pickle
import re
import warnings
from pathlib import Path
from typing import Callable

import torch

from toolchain.artifacts import write_bytes
from toolchain.errors import UserError
from toolchain.models.mlp import ACTIVATIONS, MLP
from toolchain.train.stop_request import held_signals

RESUME = ("not a usable checkpoint of this run", "delete it to start afresh")
TRAINED = ("not a usable trained model", "delete it and run `toolchain train` again with this recipe and --out")
MLP_ARCH = {"kind": str, "inputs": int, "hidden": int, "outputs": int, "levels": int, "activation": str}


class Unusable(Exception):
    """What makes a checkpoint unusable, in a few words; the caller names the file and the remedy."""


def save(path: Path, state: dict) -> None:
    # Into memory first: torch's own file writer reports a full disk as a RuntimeError with a
    # C++ trace, where `write_bytes` raises the OSError the CLI turns into one line.
    with held_signals():
        buffer = io.BytesIO()
        torch.save(state, buffer)
        write_bytes(path, buffer.getvalue())


def load(path: Path, kind: tuple[str, str] = ("not a readable toolchain checkpoint",
                                              "delete it and re-run the stage that wrote it")) -> dict:
    """The dict in `path`, read with `weights_only=True`; a missing, unreadable or non-dict file is a
    one-line UserError (`kind`: what the file is not, and the remedy)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no checkpoint here; run `toolchain train` with the same recipe and --out first")
    try:
        with warnings.catch_warnings():      # torch's advice on pickle protocols is not the user's business
            warnings.simplefilter("ignore")
            saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:       # torch raises several types for a damaged or foreign file
        raise refusal(path, _unreadable(exc), kind) from None
    if not isinstance(saved, dict):
        raise refusal(path, f"it holds {_kind(saved)}, not a dict", kind)
    return saved


def refusal(path: Path, why: str, kind: tuple[str, str] = RESUME) -> UserError:
    what, remedy = kind
    return UserError(f"{path}: {what} ({why}); {remedy}")


def resumable(path: Path, run_digest: str, check: Callable[[dict], None] | None = None) -> dict | None:
    """The checkpoint at `path` if a run with `run_digest` should go on from it (same digest, not
    finished), else None (no file, another recipe or data, or a finished run: start afresh).

    `check(saved)` raises `Unusable` for what the loop cannot resume from; that, like an
    unreadable file, is a one-line UserError saying to delete the file.
    """
    path = Path(path)
    if not path.exists():
        return None
    saved = load(path, RESUME)
    try:
        digest_ = value(saved, "digest", str)
        finished = value(saved, "finished", bool)
        if digest_ != run_digest or finished:
            return None
        if check is not None:
            check(saved)
    except Unusable as exc:
        raise refusal(path, str(exc)) from None
    return saved


def digest(*parts) -> str:
    """A short stable hash of JSON-able values (recipe sections, file lists)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- what each reader expects

def expect_classifier(saved: dict, model: torch.nn.Module, optimizer: torch.optim.Optimizer, epochs: int) -> None:
    """What `classifier.fit` resumes from (the dict its `save` writes)."""
    if value(saved, "arch", dict) != model.arch():
        raise Unusable("'arch' is not this run's network")
    epoch = counter(saved, "epoch", 0, epochs)
    like_state(value(saved, "model", dict), model.state_dict(), "model")
    like_state(value(saved, "best_model", dict), model.state_dict(), "best_model")
    like_optimizer(value(saved, "optimizer", dict), optimizer)
    counter(saved, "best_epoch", 0, epoch)
    value(saved, "best_val", (float, int))
    history = value(saved, "history", dict)
    series(history, ("epoch", "train", "val", "test", "val_accuracy"), epoch)
    if history["epoch"] != list(range(1, epoch + 1)):
        raise Unusable("'history' epochs are not 1 to 'epoch'")


def expect_detector(saved: dict, model: torch.nn.Module, optimizer: torch.optim.Optimizer, ema, scaler,
                    epochs: int, steps_per_epoch: int, history: tuple[str, ...], progress: tuple[str, ...]) -> None:
    """What `detector.train_detector` resumes from (the dict its `_save` writes); `ema` and
    `scaler` are the run's (None when it has none), `progress` the names of its Progress."""
    if value(saved, "cfg", str) != model.cfg_text():
        raise Unusable("'cfg' is not this run's network")
    reference = model.state_dict()
    like_state(value(saved, "model", dict), reference, "model")
    like_optimizer(value(saved, "optimizer", dict), optimizer)
    saved_ema = value(saved, "ema", (dict, type(None)))
    if (saved_ema is None) != (ema is None):
        raise Unusable("'ema' is there without an EMA in the run, or missing with one")
    if saved_ema is not None:
        like_state(value(saved_ema, "model", dict), reference, "ema.model")
        counter(saved_ema, "updates", 0, 2 ** 62, "ema.updates")
    saved_scaler = value(saved, "scaler", (dict, type(None)))
    if saved_scaler is not None and not all(isinstance(k, str) and _number(v) for k, v in saved_scaler.items()):
        raise Unusable("'scaler' is not a GradScaler state")
    state = value(saved, "progress", dict)
    if set(state) != set(progress):
        raise Unusable(f"'progress' has keys {_names(state)}, not {_names(progress)}")
    epoch = counter(state, "epoch", 0, epochs, "progress.epoch")
    counter(state, "step", 0, steps_per_epoch - 1 if epoch < epochs else 0, "progress.step")
    counter(state, "images", 0, 2 ** 62, "progress.images")
    if not _number(state["seconds"]) or not state["seconds"] >= 0:
        raise Unusable("'progress.seconds' is not a time")
    sums = value(state, "sums", dict, "progress.sums")
    if set(sums) != {"loss", "box", "obj", "cls"} or not all(_number(v) for v in sums.values()):
        raise Unusable("'progress.sums' are not the four loss sums")
    if value(state, "best_state", (dict, type(None)), "progress.best_state") is not None:
        like_state(state["best_state"], reference, "progress.best_state")
    series(value(saved, "history", dict), history, epoch, allow_none=True)
    if saved["history"]["epoch"] != list(range(1, epoch + 1)):
        raise Unusable("'history' epochs are not 1 to 'progress.epoch'")
    counter(saved, "best_epoch", 0, epoch)
    value(saved, "best_map50", (float, int, type(None)))


def load_trained_mlp(path: Path) -> tuple[MLP, dict]:
    """The trained MLP of `path` (a `train/model.pt`) in eval mode, and the file's dict, both checked.

    The file must hold `arch` (the six plain MLP sizes), `model` (its weights: every tensor of
    the network that `arch` describes, shapes and dtypes as built), `classes` (one distinct
    name per output), `features` (with `parts` and `levels` equal to the network's inputs and
    levels) and `digest`. Anything else is a one-line UserError naming the file and saying to
    delete it and re-run `toolchain train`.
    """
    path = Path(path)
    saved = load(path, TRAINED)
    try:
        arch = value(saved, "arch", dict)
        if set(arch) != set(MLP_ARCH):
            raise Unusable(f"'arch' has keys {_names(arch)}, not {_names(MLP_ARCH)}")
        for key, kind in MLP_ARCH.items():
            value(arch, key, kind, f"arch.{key}")
        if arch["kind"] != "mlp" or arch["activation"] not in ACTIVATIONS:
            raise Unusable(f"'arch' describes a {_short(arch['kind'])} with {_short(arch['activation'])} "
                           f"neurons, not an MLP of {', '.join(ACTIVATIONS)}")
        for key in ("inputs", "hidden", "outputs"):
            counter(arch, key, 1, 1 << 20, f"arch.{key}")
        counter(arch, "levels", 2, 1 << 20, "arch.levels")
        with torch.device("meta"):          # shapes and dtypes only: a bogus arch allocates nothing
            reference = MLP.from_arch(arch).state_dict()
        like_state(value(saved, "model", dict), reference, "model")
        classes = value(saved, "classes", list)
        if (len(classes) != arch["outputs"] or not all(isinstance(c, str) for c in classes)
                or len(set(classes)) != len(classes)):
            raise Unusable(f"'classes' is not {arch['outputs']} distinct names, one per output")
        features = value(saved, "features", dict)
        for key, expected in (("parts", arch["inputs"]), ("levels", arch["levels"])):
            if value(features, key, int, f"features.{key}") != expected:
                raise Unusable(f"'features.{key}' is {_short(features[key])}, the network's is {expected}")
        value(saved, "digest", str)
    except Unusable as exc:
        raise refusal(path, str(exc), TRAINED) from None
    model = MLP.from_arch(arch)
    model.load_state_dict(saved["model"])
    return model.eval(), saved


# ---------------------------------------------------------------- the checks

def value(saved: dict, key: str, kind, name: str | None = None):
    """saved[key], which must be there and be a `kind` (a bool is not an int here)."""
    name = name or key
    if key not in saved:
        raise Unusable(f"no {name!r}")
    found = saved[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(found, kinds) or (isinstance(found, bool) and bool not in kinds):
        raise Unusable(f"{name!r} is {_kind(found)}, not {' or '.join(_type_name(k) for k in kinds)}")
    return found


def counter(saved: dict, key: str, low: int, high: int, name: str | None = None) -> int:
    found = value(saved, key, int, name)
    if not low <= found <= high:
        raise Unusable(f"{name or key!r} is {_short(found)}, outside {low} to {high}")
    return found


def like_state(state: dict, reference: dict, name: str) -> None:
    """`state` has exactly `reference`'s keys, each a tensor of the same shape and dtype."""
    missing = [k for k in reference if k not in state]
    extra = [k for k in state if k not in reference]
    if missing or extra:
        parts = ([f"missing {_names(missing)}"] if missing else []) + ([f"extra {_names(extra)}"] if extra else [])
        raise Unusable(f"{name!r} has {' and '.join(parts)}")
    for key, ref in reference.items():
        found = state[key]
        if not isinstance(found, torch.Tensor) or found.layout != torch.strided:
            raise Unusable(f"{name}[{key!r}] is {_kind(found)}, not a tensor")
        if found.shape != ref.shape or found.dtype != ref.dtype:
            raise Unusable(f"{name}[{key!r}] is {_tensor(found)}, the model's is {_tensor(ref)}")


def like_optimizer(state: dict, optimizer: torch.optim.Optimizer, name: str = "optimizer") -> None:
    """`state` is a state dict of `optimizer`: the same parameter groups, per-parameter state shaped like its parameters."""
    groups = value(state, "param_groups", list, f"{name}.param_groups")
    per_param = value(state, "state", dict, f"{name}.state")
    reference = optimizer.state_dict()["param_groups"]
    if len(groups) != len(reference):
        raise Unusable(f"{name!r} has {len(groups)} parameter groups, the run's optimizer {len(reference)}")
    params = {}
    for mine, (theirs, group) in zip(reference, zip(groups, optimizer.param_groups)):
        if not isinstance(theirs, dict) or theirs.get("params") != mine["params"]:
            raise Unusable(f"{name!r} parameter groups are not the run's")
        for key, ref in mine.items():
            if key != "params" and key in theirs and _number(ref) and not _number(theirs[key]):
                raise Unusable(f"{name!r} group setting {key!r} is {_kind(theirs[key])}, not a number")
        params.update(zip(mine["params"], group["params"]))
    for index, entry in per_param.items():
        if index not in params or not isinstance(entry, dict):
            raise Unusable(f"{name!r} holds state for a parameter the model does not have")
        param = params[index]
        for key, found in entry.items():
            if isinstance(found, torch.Tensor):
                if found.dim() and (found.shape != param.shape or found.dtype != param.dtype):
                    raise Unusable(f"{name!r} {key} is {_tensor(found)}, its parameter {_tensor(param)}")
                if not found.dim() and key == "step" and not float(found) >= 0:
                    raise Unusable(f"{name!r} step count is {float(found):g}")
            elif not (found is None or _number(found)):
                raise Unusable(f"{name!r} {key} is {_kind(found)}")


def series(history: dict, names: tuple[str, ...], length: int, allow_none: bool = False) -> None:
    """`history` has exactly `names`, each a list of `length` numbers (or None where allowed)."""
    if set(history) != set(names):
        raise Unusable(f"'history' has keys {_names(history)}, not {_names(names)}")
    for name in names:
        values = history[name]
        if not isinstance(values, list) or len(values) != length:
            raise Unusable(f"'history.{name}' is {_kind(values)}, not a list of {length} values (one per epoch)")
        if not all(_number(v) or (allow_none and v is None) for v in values):
            raise Unusable(f"'history.{name}' holds something other than numbers")


# ---------------------------------------------------------------- short words for what was found

def _unreadable(exc: Exception) -> str:
    """A few words for why torch could not read a file; never torch's own text (lines of advice
    to load it with weights_only=False, which would run whatever code the file carries)."""
    if isinstance(exc, pickle.UnpicklingError):
        named = re.search(r"GLOBAL ([A-Za-z_][\w.]{0,80})", str(exc))
        if named:
            return f"it would need pickled code to load ({named.group(1)}), which is never run"
        return "damaged, or it would need pickled code to load"
    if isinstance(exc, OSError) and exc.strerror:
        return f"unreadable: {exc.strerror}"
    if isinstance(exc, EOFError):
        return "empty or cut short"
    return f"not a torch archive, or a damaged one ({type(exc).__name__})"


def _number(found) -> bool:
    return isinstance(found, (int, float)) and not isinstance(found, bool)


def _kind(found) -> str:
    if isinstance(found, torch.Tensor):
        return f"a tensor {_tensor(found)}"
    if isinstance(found, (list, tuple, dict)):
        return f"a {type(found).__name__} of {len(found)}"
    if isinstance(found, (str, int, float, bool, type(None))):
        return _short(found)
    return f"a {type(found).__name__}"


def _type_name(kind) -> str:
    return {type(None): "None", float: "a number", int: "an integer", str: "text", bool: "true or false",
            dict: "a dict", list: "a list"}.get(kind, kind.__name__)


def _tensor(t: torch.Tensor) -> str:
    return f"{list(t.shape)} {str(t.dtype).removeprefix('torch.')}"


def _short(found, most: int = 24) -> str:
    text = repr(found) if not isinstance(found, float) or math.isfinite(found) else str(found)
    return text if len(text) <= most else text[:most - 3] + "..."


def _names(keys, most: int = 3) -> str:
    keys = [str(k) for k in keys]
    shown = ", ".join(keys[:most])
    return shown + (f" and {len(keys) - most} more" if len(keys) > most else "") if keys else "none"
