"""Channel pruning of a trained Darknet model by its batch-norm layers, as pure edits.

Each function takes a `DarknetModel` (cfg sections + weights) and returns new data; the input
model, its sections and its tensors are never changed. `prune` gives a physically smaller
`DarknetModel`: fewer `filters` in the cfg and the weights sliced to match, so that
`model.cfg_text()` and `darknet.write_darknet_weights` are files Darknet itself loads (its
weight-count check included). Quantization takes whatever this produces.

A conv with batch_normalize=1 computes y = a * conv(x) + b before its activation, with
a = gamma / sqrt(running_var + eps) and b = beta - running_mean * a (`bn_scale_shift`).
`select_channels` decides which output channels go, by one of three rules:

- `ab` (Zhang et al. 2023, TYDET): a channel goes when |a| < 1 / (C x W x H) and |b| < b_limit
  (0.0001 in the paper). The paper leaves open what C, W and H are. Here C is the layer's
  *input* channels and, by default (`threshold_area="kernel"`), W x H is its kernel, so
  C x W x H is the size of one filter (its fan-in), what the paper calls "the size of each
  convolutional layer". Why the kernel by default: the threshold is then a property of the
  trained weights alone, the same whatever input size the network later runs at (with the
  feature map it changes with `set_input_size`); and at 416 x 416 the feature-map reading gives
  thresholds of 1e-7 to 1e-9, which removes only channels whose a is already zero.
  `threshold_area="feature_map"` uses the layer's output map at the [net] size instead.
- `gamma` (network slimming, Liu et al. 2017): |gamma| below a global `percentile` of the
  |gamma| of all prunable layers.
- `a`: |a| below a global `percentile` of |a|: gamma corrected by the channel's variance.

The percentile of `gamma` and `a` is global by default (`scope="global"`, as network
slimming): one threshold over all prunable channels, so layers whose scales sparsity drove
down lose the most. `scope="layer"` applies it to each layer on its own (every prunable
layer loses its lowest `percentile` per cent), which also thins the wide early layers that
hold most of the multiply-accumulates but whose few channels all carry large scales.

Guards, applied after the rule: at least `min_channels` kept per layer and the kept count
rounded up to a multiple of `multiple` (never above the original count); what is added back
is the largest |a| (|gamma| for the `gamma` rule). Never pruned: convs without batch norm,
grouped convs, `protect`ed layers, and convs whose output channels reach, directly or through
maxpool / upsample / route, a [yolo] layer (the head convs keep anchors x (5 + classes)), a
grouped conv, or a [shortcut] (its inputs must keep equal channels; rather than tie the masks
of a shortcut group, this leaves the group whole). A conv read by a grouped route
(`groups`/`group_id`) is pruned with the same pattern in each of its channel groups, so that
the route's slice still selects the same original channels.

`prune_channels` follows channels through the graph (maxpool and upsample pass them through, a
route concatenates its inputs' kept channels in order) and folds what a removed channel leaves
behind: its output is not zero but act(b) wherever a * conv(x) is negligible (exactly, when
gamma = 0), a constant. Its share of a consumer's output channel o is act(b_c) times the sum of
the kernel W[o, c], added to that consumer's bias, or subtracted from its running_mean when the
consumer has batch norm (exact in eval mode; in training the batch mean absorbs it anyway).
That is exact except at the borders: a zero-padded pixel of the consumer sees 0 where the
unpruned network saw act(b_c). `border_effect` measures the difference that leaves.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F

from toolchain.errors import UserError
from toolchain.models.darknet import (
    BN_EPS, MAX_FEATURE_MAP_ELEMENTS, MAX_PARAMETERS, ConvLayer, DarknetModel, MaxPoolLayer, RouteLayer,
    ShortcutLayer, UpsampleLayer, YoloLayer, activate, count_parameters,
)
from toolchain.models.darknet_cfg import (
    darknet_bflops, layer_inputs, layer_sections, layer_shapes, model_size,
)

RULES = ("ab", "gamma", "a")
THRESHOLD_AREAS = ("kernel", "feature_map")


def bn_scale_shift(model: DarknetModel) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Layer index -> (a, b), float64, for every conv with batch_normalize=1."""
    folded = {}
    for index, layer in model.conv_layers():
        if layer.bn is None:
            continue
        gamma, beta, mean, var = (_numpy(t) for t in (layer.bn.weight, layer.bn.bias, layer.bn.running_mean,
                                                       layer.bn.running_var))
        a = gamma / np.sqrt(var + BN_EPS)
        folded[index] = (a, beta - mean * a)
    return folded


# ---------------------------------------------------------------- selection

SCOPES = ("global", "layer")
DEFAULTS = {"threshold_area": "kernel", "percentile": None, "scope": "global", "b_limit": 1e-4, "min_channels": 8,
            "multiple": 8, "protect": ()}


def select_channels(model: DarknetModel, rule: str, **options) -> dict[int, np.ndarray]:
    """Prunable layer index -> boolean keep-mask over its output channels (see the module text).

    Options and their `DEFAULTS`: threshold_area ("kernel"), percentile (0..100, required by the
    `gamma` and `a` rules and refused by `ab`), scope ("global" or "layer": where the percentile
    is taken), b_limit (1e-4), min_channels and multiple (8,
    the FPGA tile width, as `scaled_filters`), protect (layers never pruned).
    """
    return _select(model, rule, **_options(options))[0]


def _options(options: dict) -> dict:
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise UserError(f"unknown pruning options: {', '.join(unknown)}")
    return {**DEFAULTS, **options}


def _select(model, rule, threshold_area, percentile, scope, b_limit, min_channels, multiple, protect):
    """(keep mask per prunable layer, thresholds per batch-normalized layer)."""
    _check_options(rule, threshold_area, percentile, scope, b_limit, min_channels, multiple)
    folded = bn_scale_shift(model)
    ties = _prunable_layers(model, set(protect))
    gammas = {i: np.abs(_numpy(model.layers[i].bn.weight)) for i in folded}
    scores = gammas if rule == "gamma" else {i: np.abs(a) for i, (a, _) in folded.items()}
    thresholds, drop = {}, {}
    if rule == "ab":
        shapes = layer_shapes(model.sections)
        for i, (a, b) in folded.items():
            conv = model.layers[i].conv
            area = math.prod(conv.kernel_size) if threshold_area == "kernel" else shapes[i][1] * shapes[i][2]
            thresholds[i] = {"a": 1.0 / (conv.in_channels * area), "b": b_limit}
            drop[i] = (np.abs(a) < thresholds[i]["a"]) & (np.abs(b) < b_limit)
    elif scope == "layer":
        for i in folded:
            limit = float(np.percentile(scores[i], percentile)) if i in ties else 0.0
            thresholds[i] = {rule: limit}
            drop[i] = scores[i] < limit
    else:
        pooled = np.concatenate([scores[i] for i in ties]) if ties else np.zeros(0)
        # Global, over the layers that may be pruned: a protected layer's values would shift it.
        limit = float(np.percentile(pooled, percentile)) if pooled.size else 0.0
        for i in folded:
            thresholds[i] = {rule: limit}
            drop[i] = scores[i] < limit
    keep = {i: _guarded(drop[i], scores[i], g, min_channels, multiple) for i, g in ties.items()}
    return keep, thresholds


def _check_options(rule, threshold_area, percentile, scope, b_limit, min_channels, multiple) -> None:
    problems = []
    if rule not in RULES:
        problems.append(f"pruning rule {rule!r} is not one of {', '.join(RULES)}")
    if threshold_area not in THRESHOLD_AREAS:
        problems.append(f"threshold_area {threshold_area!r} is not one of {', '.join(THRESHOLD_AREAS)}")
    if rule in ("gamma", "a") and (percentile is None or not 0 <= percentile <= 100):
        problems.append(f"the {rule} rule needs a percentile between 0 and 100, got {percentile}")
    if rule == "ab" and percentile is not None:
        problems.append("percentile is for the gamma and a rules; the ab rule uses its own thresholds")
    if scope not in SCOPES:
        problems.append(f"scope {scope!r} is not one of {', '.join(SCOPES)}")
    if not b_limit >= 0:
        problems.append(f"b_limit must be at least 0, got {b_limit}")
    if min_channels < 1 or multiple < 1:
        problems.append(f"min_channels and multiple must be at least 1, got {min_channels} and {multiple}")
    if problems:
        raise UserError(*problems)


def _guarded(drop: np.ndarray, score: np.ndarray, tie: int, min_channels: int, multiple: int) -> np.ndarray:
    """The rule's keep-mask with the count guards, decided per unit: channel j of each of `tie` groups."""
    units = drop.size // tie
    keep = ~drop.reshape(tie, units).all(axis=0)         # a unit goes only if all its channels may go
    unit_score = score.reshape(tie, units).max(axis=0)
    step = multiple // math.gcd(multiple, tie)           # tie * kept units must be a multiple of `multiple`
    wanted = max(int(keep.sum()), -(-min_channels // tie))
    wanted = min(units, -(-wanted // step) * step)
    for unit in np.argsort(-unit_score, kind="stable"):  # add back the largest first
        if keep.sum() >= wanted:
            break
        keep[unit] = True
    return np.tile(keep, tie)


def _prunable_layers(model: DarknetModel, protect: set[int]) -> dict[int, int]:
    """Convs whose output channels may go -> how many channel groups must share one pattern (1 unless
    a grouped route reads them)."""
    layers = layer_sections(model.sections)
    # carries[j]: the convs whose channels appear in layer j's output; exact[j]: the conv whose
    # channels layer j's output is, unchanged and in order (None after a concatenation or slice).
    carries, exact = [], []
    for j, section in enumerate(layers):
        inputs = [i for i in layer_inputs(section, j) if i >= 0]
        if section.type == "convolutional":
            carries.append({j}), exact.append(j)
        elif section.type in ("shortcut", "yolo"):
            carries.append(set()), exact.append(None)
        else:
            carries.append(set().union(*(carries[i] for i in inputs)))
            grouped = section.type == "route" and section.get_int("groups", 1) > 1
            exact.append(exact[inputs[0]] if len(inputs) == 1 and not grouped else None)
    ties = {i: 1 for i, layer in model.conv_layers()
            if layer.bn is not None and layer.conv.groups == 1 and i not in protect}
    blocked = set()
    for j, section in enumerate(layers):
        groups = section.get_int("groups", 1) if section.type in ("route", "convolutional") else 1
        for i in (i for i in layer_inputs(section, j) if i >= 0):
            for conv in carries[i] & ties.keys():
                if section.type == "route" and groups > 1 and exact[i] == conv:
                    ties[conv] = math.lcm(ties[conv], groups)
                elif groups > 1 or section.type in ("shortcut", "yolo"):
                    # a slice of a concatenation, a grouped conv's input, a shortcut's operand
                    # or a head's filters: removing channels would change what they compute
                    blocked.add(conv)
    return {i: g for i, g in ties.items() if i not in blocked and model.layers[i].conv.out_channels % g == 0}


# ---------------------------------------------------------------- the smaller model

def prune_channels(model: DarknetModel, keep: dict[int, np.ndarray]) -> DarknetModel:
    """A new, smaller model without the channels `keep` marks False (layers not in `keep` stay whole)."""
    keep = _checked_keep(model, keep)
    masks, constants = _channel_flow(model, keep)
    sections = [model.sections[0]] + [s.with_options(filters=int(keep[i].sum())) if i in keep else s
                                      for i, s in enumerate(layer_sections(model.sections))]
    # The pruned model is smaller than the input, so the input's own size is a safe limit.
    size = model_size(model.sections)
    pruned = DarknetModel(sections, max(MAX_PARAMETERS, size.parameters),
                          max(MAX_FEATURE_MAP_ELEMENTS, size.feature_map_elements))
    network_input = (np.ones(model.channels, bool), np.zeros(model.channels))
    with torch.no_grad():
        for i, layer in model.conv_layers():
            in_mask, in_constant = (masks[i - 1], constants[i - 1]) if i else network_input
            _copy_conv(layer, pruned.layers[i], masks[i], in_mask, in_constant)
    return pruned.to(next(model.parameters()).device).train(model.training)


def _checked_keep(model: DarknetModel, keep) -> dict[int, np.ndarray]:
    """The masks that remove something, as numpy booleans, each on a layer that can lose channels."""
    checked = {}
    for index, mask in keep.items():
        mask = np.asarray(mask, dtype=bool)
        layer = model.layers[index] if 0 <= index < len(model.layers) else None
        if not isinstance(layer, ConvLayer) or mask.shape != (layer.conv.out_channels,):
            raise UserError(f"keep mask for layer {index} must have one entry per filter of a [convolutional] layer")
        if mask.all():
            continue
        if not mask.any() or layer.bn is None or layer.conv.groups > 1:
            raise UserError(f"layer {index}: only a batch-normalized, ungrouped conv can lose channels, "
                            f"and it keeps at least one")
        checked[index] = mask
    return checked


def _channel_flow(model: DarknetModel, keep: dict[int, np.ndarray]) -> tuple[list, list]:
    """Per layer output: which original channels remain, and the constant each removed one holds."""
    folded = bn_scale_shift(model)
    masks, constants = [], []
    previous = (np.ones(model.channels, bool), np.zeros(model.channels))
    for j, module in enumerate(model.layers):
        if isinstance(module, ConvLayer):
            if module.conv.groups > 1 and not previous[0].all():
                raise UserError(f"layer {j}: a grouped conv cannot lose input channels")
            mask = keep.get(j, np.ones(module.conv.out_channels, bool))
            constant = np.zeros(mask.size)
            if j in keep:
                b = folded[j][1]
                constant = np.where(mask, 0.0, activate(torch.from_numpy(b), module.activation).numpy())
        elif isinstance(module, UpsampleLayer):
            mask, constant = previous[0], previous[1] * module.scale
        elif isinstance(module, RouteLayer):
            parts = [_route_part(masks[i], constants[i], module, j) for i in module.sources]
            mask, constant = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        elif isinstance(module, (ShortcutLayer, YoloLayer)):
            read = [masks[i] for i in module.sources] if isinstance(module, ShortcutLayer) else []
            if not all(m.all() for m in [previous[0]] + read):
                raise UserError(f"layer {j}: a [shortcut] or [yolo] layer's inputs cannot lose channels")
            mask, constant = previous
        else:  # maxpool: the max of a constant is that constant (-inf padding never wins)
            mask, constant = previous
        masks.append(mask), constants.append(constant)
        previous = (mask, constant)
    return masks, constants


def _route_part(mask: np.ndarray, constant: np.ndarray, route: RouteLayer, index: int):
    if route.groups == 1:
        return mask, constant
    # The pruned route slices the pruned tensor into equal parts: only equal counts per group
    # keep it selecting the same original channels.
    if len(set(mask.reshape(route.groups, -1).sum(axis=1))) != 1:
        raise UserError(f"layer {index}: [route] groups={route.groups} needs the same number of channels kept "
                        f"in each group of its inputs")
    width = mask.size // route.groups
    part = slice(route.group_id * width, (route.group_id + 1) * width)
    return mask[part], constant[part]


def _copy_conv(old: ConvLayer, new: ConvLayer, out_mask, in_mask, in_constant) -> None:
    out = torch.from_numpy(np.flatnonzero(out_mask))
    weight = old.conv.weight.detach().cpu().double()
    # Each removed input channel is a constant map: its share of output o is the constant
    # times the kernel's sum, the same at every interior pixel. (A grouped conv's weight holds
    # in/groups input channels; it never loses inputs, see `_channel_flow`.)
    shift = torch.zeros(weight.shape[0], dtype=weight.dtype)
    if not in_mask.all():
        removed = torch.from_numpy(~in_mask)
        shift = weight[:, removed].sum(dim=(2, 3)) @ torch.from_numpy(in_constant[~in_mask])
        weight = weight[:, torch.from_numpy(in_mask)]
    new.conv.weight.copy_(weight[out])
    if old.bn is None:
        new.conv.bias.copy_(_double(old.conv.bias)[out] + shift[out])
        return
    for name in ("weight", "bias", "running_var"):
        getattr(new.bn, name).copy_(_double(getattr(old.bn, name))[out])
    # BN subtracts the running mean from conv(x): adding the shift to conv(x) = lowering the mean.
    new.bn.running_mean.copy_(_double(old.bn.running_mean)[out] - shift[out])
    new.bn.num_batches_tracked.copy_(old.bn.num_batches_tracked)


def _double(tensor: torch.Tensor) -> torch.Tensor:
    return tensor.detach().cpu().double()


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return _double(tensor).numpy()


# ---------------------------------------------------------------- what pruning changed

def prune(model: DarknetModel, rule: str, **options) -> tuple[DarknetModel, dict]:
    """`select_channels` then `prune_channels`, with a report of what went.

    report["layers"][i] for each batch-normalized conv: channels before/after, the kept channel
    indices, whether it was prunable, |a| per channel and the thresholds (for a plot);
    report["parameters"] and report["bflops"] before/after (BFLOPs at the [net] size).
    """
    keep, thresholds = _select(model, rule, **_options(options))
    pruned = prune_channels(model, keep)
    layers = {}
    for i, (a, _) in bn_scale_shift(model).items():
        mask = keep.get(i, np.ones(a.size, bool))
        layers[i] = {"before": int(a.size), "after": int(mask.sum()), "kept": np.flatnonzero(mask).tolist(),
                     "prunable": i in keep, "abs_a": np.abs(a).tolist(), "thresholds": thresholds[i]}
    report = {
        "rule": rule, "layers": layers,
        "parameters": {"before": count_parameters(model), "after": count_parameters(pruned)},
        "bflops": {"before": darknet_bflops(model.sections), "after": darknet_bflops(pruned.sections)},
    }
    return pruned, report


def border_effect(original: DarknetModel, pruned: DarknetModel, images) -> dict:
    """Max and mean |raw head difference| between the two models on `images` (N, C, H, W),
    separately over the cells a zero-padded border can reach and over the interior.

    A border cell is one whose receptive field holds a padded pixel of a conv that lost input
    channels (traced through the pruned model's layers); with gamma = 0 on the removed
    channels the interior differs by float noise only. Means are None for an empty region.
    """
    x = torch.as_tensor(np.asarray(images), dtype=torch.float32)
    with _evaluating(original, pruned), torch.no_grad():
        want = original(x.to(next(original.parameters()).device))
        got = pruned(x.to(next(pruned.parameters()).device))
    regions = {"border": [], "interior": []}
    heads = []
    for w, g, border in zip(want, got, _border_cells(original, pruned, x.shape[2], x.shape[3])):
        diff = (g.double().cpu() - w.double().cpu()).abs()
        head = {"border_cells": int(border.sum()), "interior_cells": int((~border).sum())}
        for name, cells in (("border", border), ("interior", ~border)):
            values = diff[..., cells].flatten()
            regions[name].append(values)
            head.update(_stats(values, name))
        heads.append(head)
    summary = {"heads": heads}
    for name, parts in regions.items():
        summary.update(_stats(torch.cat(parts), name))
    return summary


def _stats(values: torch.Tensor, name: str) -> dict:
    if not values.numel():
        return {f"{name}_max": None, f"{name}_mean": None}
    return {f"{name}_max": float(values.max()), f"{name}_mean": float(values.mean())}


def _border_cells(original: DarknetModel, pruned: DarknetModel, height: int, width: int) -> list[torch.Tensor]:
    """Per head, (H, W) booleans: the cells that depend on a padded pixel of a conv that lost inputs."""
    maps, heads = [], []
    reached = torch.zeros(1, 1, height, width)
    for j, (old, new) in enumerate(zip(original.layers, pruned.layers)):
        previous = maps[j - 1] if j else reached
        if isinstance(new, ConvLayer):
            (size, _), (stride, _), (pad, _) = new.conv.kernel_size, new.conv.stride, new.conv.padding
            out = F.max_pool2d(F.pad(previous, [pad] * 4), size, stride)   # windows that read a reached pixel
            if pad and new.conv.in_channels < old.conv.in_channels:
                padded = F.pad(torch.zeros_like(previous), [pad] * 4, value=1.0)
                out = torch.maximum(out, F.max_pool2d(padded, size, stride))  # windows that read padding
        elif isinstance(new, MaxPoolLayer):
            out = new(previous)
        elif isinstance(new, UpsampleLayer):
            out = F.interpolate(previous, scale_factor=new.stride, mode="nearest")
        elif isinstance(new, (RouteLayer, ShortcutLayer)):
            sources = [maps[i] for i in new.sources] + ([previous] if isinstance(new, ShortcutLayer) else [])
            out = torch.stack(sources).amax(dim=0)
        else:
            out = previous
        if isinstance(new, YoloLayer):
            heads.append(out[0, 0] > 0)
        maps.append(out)
    return heads


@contextmanager
def _evaluating(*models):
    """Eval mode for the duration (a training-mode forward would update BN statistics)."""
    modes = [m.training for m in models]
    try:
        for m in models:
            m.eval()
        yield
    finally:
        for m, mode in zip(models, modes):
            m.train(mode)
