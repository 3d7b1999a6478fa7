"""The readings of the detector accelerator's contract: each plausible way to build a layer wrong.

A hardware engineer reads each rule of the manifest and may read it otherwise: a rounding as
another rounding, saturate as wrap, the leaky's slope applied before the requantize as a
separate floor, the weight stream's nesting in another order, a pool's padding as zeros, a
route's sources in another order. Each such choice point of a layer is a `Site` with the
stated reading and its alternatives; `LayerModel.output(inputs, reading)` computes the layer's
stored words under any combination (numpy on exact int64 words, written from the contract:
the tests hold the stated reading to the engine word for word), and `equivalent` proves where an
alternative gives the same words for every input the layer can be given (an exhaustive scan of
the words a rounding or a fit can see, from the accumulator's bound): such a reading is the same
circuit on this export, not a mistake vectors could find. `layer_vectors` chooses inputs until
every other alternative gives a different word somewhere.

Roundings read (`ROUNDING_READINGS`): the four of `fixedpoint.format` and ceil, half_down (ties
toward minus infinity), half_away (ties away from zero) and half_toward_zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from toolchain.fixedpoint import winograd
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.ops import accumulator, attributes, conv_pool, leaky
from toolchain.fixedpoint.ops.conv_pool import parts
from toolchain.hw import rom_layout

ROUNDING_READINGS = ("floor", "ceil", "toward_zero", "half_up", "half_down", "half_even", "half_away",
                     "half_toward_zero")
OVERFLOW_READINGS = ("saturate", "wrap")
WEIGHT_ORDERS = ("[to][ti][co][ci][ky][kx]", "[to][ti][ci][co][ky][kx]", "[ti][to][co][ci][ky][kx]",
                 "[to][ti][co][ci][kx][ky]")
SCAN_CHUNK = 1 << 20
POOL_GRID = 12                 # the weights of a pool tile's four accumulators in steps of 1/POOL_GRID


def quarter_grid(count: int, steps: int) -> list[tuple]:
    """Every `count` non-negative integers summing to `steps` (the weights of a tile's accumulators)."""
    if count == 1:
        return [(steps,)]
    return [(first, *rest) for first in range(steps + 1) for rest in quarter_grid(count - 1, steps - first)]


def shift_reading(values: np.ndarray, shift: int, reading: str) -> np.ndarray:
    """values * 2^-shift rounded by one of ROUNDING_READINGS (shift <= 0: an exact left shift)."""
    values = np.asarray(values, np.int64)
    if shift <= 0:
        return values << -shift
    floor = values >> shift
    rest = values - (floor << shift)
    half = 1 << (shift - 1)
    if reading == "floor":
        return floor
    if reading == "ceil":
        up = rest > 0
    elif reading == "toward_zero":
        up = (rest > 0) & (values < 0)
    elif reading == "half_up":
        up = rest >= half
    elif reading == "half_down":
        up = rest > half
    elif reading == "half_even":
        up = (rest > half) | ((rest == half) & ((floor & 1) == 1))
    elif reading == "half_away":
        up = (rest > half) | ((rest == half) & (values >= 0))
    elif reading == "half_toward_zero":
        up = (rest > half) | ((rest == half) & (values < 0))
    else:
        raise ValueError(f"unknown rounding reading {reading!r}")
    return floor + up


def fit_words(values: np.ndarray, bits: int, signed: bool, overflow: str) -> np.ndarray:
    return Fixed(bits, 0, signed, overflow=overflow).fit(values)[0]


@dataclass(frozen=True)
class Site:
    """A choice point of a layer: its name, the contract's reading and the other readings."""
    name: str
    stated: str
    alternatives: tuple
    what: str


def _readings_for(stated: str, kind: str) -> tuple:
    pool = ROUNDING_READINGS if kind == "rounding" else OVERFLOW_READINGS
    return tuple(r for r in pool if r != stated)


class ConvModel:
    """A conv layer (conv2d + leaky/requantize, or conv_pool): sums, preload, fit, activation, pool."""

    def __init__(self, graph, layer, tiles):
        self.layer, self.tiles = layer, tuple(tiles)
        if layer.ops[0].kind == conv_pool.KIND:
            sub, (conv, act, self.pool) = parts(graph, layer.ops[0])
        else:
            sub, (conv, act), self.pool = graph, layer.ops, None
        self.conv, self.act = conv, act
        self.x_fmt = graph.tensors[conv.inputs[0]].format
        self.acc = sub.tensors[conv.output].format
        self.out = graph.tensors[layer.output].format
        self.weight = sub.param(conv, "weight")
        self.bias = sub.param(conv, "bias")
        self.winograd = conv.attrs.get("algorithm", "direct") == "winograd"
        self.stored = sub.param(conv, "transformed") if self.winograd else self.weight
        self.stride, self.pad = int(conv.attrs["stride"]), attributes.pad(conv)
        self.kernel = int(self.weight.words.shape[2])
        self.leaky = act.kind == leaky.KIND
        self.m, self.s = (int(act.attrs["multiplier"]), int(act.attrs["shift"])) if self.leaky else (1, 0)
        self.out_shift = self.acc.exp + self.s - self.out.exp
        self.bias_shift = self.bias.format.exp - self.acc.exp
        preload = self.acc.requantize(self.bias.words, self.bias.format.exp)[0]
        self.bound = accumulator.conv_bound(self.x_fmt, self.weight, self.bias, self.acc)[2]
        self.preload = preload
        self.cout, self.cin = self.weight.words.shape[:2]
        self.conv_shape = tuple(sub.tensors[conv.output].shape[1:])

    # -- the choice points -------------------------------------------------------------
    def sites(self) -> list[Site]:
        sites = []
        if self.bias_shift > 0:
            sites.append(Site("bias_rounding", self.acc.rounding, _readings_for(self.acc.rounding, "rounding"),
                              "the bias alignment's rounding"))
        sites.append(Site("preload_overflow", self.acc.overflow, _readings_for(self.acc.overflow, "overflow"),
                          "the preload register's overflow"))
        sites.append(Site("acc_overflow", self.acc.overflow, _readings_for(self.acc.overflow, "overflow"),
                          "the written sum's overflow"))
        if self.out_shift > 0:
            sites.append(Site("out_rounding", self.out.rounding, _readings_for(self.out.rounding, "rounding"),
                              f"the {self.act.kind}'s rounding"))
        sites.append(Site("out_overflow", self.out.overflow, _readings_for(self.out.overflow, "overflow"),
                          f"the {self.act.kind}'s overflow"))
        if self.leaky and self.s > 0:
            sites.append(Site("leaky_order", "one_rounding", ("slope_floored_first", "slope_rounded_first"),
                              "x * m brought to x's exponent (floored, or by the output's rounding) before the "
                              "requantize: two roundings"))
        sites.append(Site("weight_order", WEIGHT_ORDERS[0], WEIGHT_ORDERS[1:], "the weight stream's nesting"))
        if self.pool is not None and self.pool_reaches_padding():
            sites.append(Site("pool_padding", "ignored", ("zero",), "the fused pool's padding"))
        return sites

    def stated(self) -> dict:
        return {site.name: site.stated for site in self.sites()}

    def pool_reaches_padding(self) -> bool:
        return window_reaches_padding(self.pool, self.conv_shape)

    # -- the arithmetic ----------------------------------------------------------------
    def sums(self, x: np.ndarray, order: str = WEIGHT_ORDERS[0]) -> np.ndarray:
        """The exact sums without the preload (N, Cout, Hc, Wc), the weights read in `order`."""
        top, left, bottom, right = self.pad
        if order == WEIGHT_ORDERS[0]:
            words = self.stored.words
        else:
            words = misread(self.stored.words, order, self.tiles)
        if self.winograd and order != WEIGHT_ORDERS[0]:
            fmt = Fixed(62, 0)
            y, _ = winograd.conv2d(torch.as_tensor(np.asarray(x, np.int64)), words, np.zeros(self.cout, np.int64),
                                   self.pad, {"u_bits": 62, "v_bits": 62, "m_bits": 62}, fmt)
            return y.to(torch.int64).numpy()
        if self.winograd:
            words = self.weight.words          # exact: U' with bounds-sized registers is the direct sum
        if self.bound < 2 ** 52:      # every partial sum an integer float64 holds exactly
            xt = F.pad(torch.as_tensor(np.asarray(x, np.float64)), (left, right, top, bottom))
            with torch.backends.nnpack.flags(enabled=False):
                out = F.conv2d(xt, torch.as_tensor(np.asarray(words, np.float64)), None, self.stride)
            return out.round().to(torch.int64).numpy()
        xp = np.pad(np.asarray(x, np.int64), ((0, 0), (0, 0), (top, bottom), (left, right)))
        hout = (xp.shape[2] - self.kernel) // self.stride + 1
        wout = (xp.shape[3] - self.kernel) // self.stride + 1
        out = np.zeros((xp.shape[0], self.cout, hout, wout), np.int64)
        for ky in range(self.kernel):
            for kx in range(self.kernel):
                tap = xp[:, :, ky:ky + self.stride * (hout - 1) + 1:self.stride,
                         kx:kx + self.stride * (wout - 1) + 1:self.stride]
                out += np.einsum("nchw,oc->nohw", tap, np.asarray(words, np.int64)[:, :, ky, kx])
        return out

    def unfitted(self, acc: np.ndarray, reading: dict) -> np.ndarray:
        """The activation's words before its overflow rule (where they pass the range, it saturates)."""
        return self.activation(acc, reading, fitted=False)

    def activation(self, acc: np.ndarray, reading: dict, fitted: bool = True) -> np.ndarray:
        """The stored words of accumulator words (already fitted) under `reading`."""
        t, shift = self.slope(acc, reading)
        return self.finish(t, shift, reading, fitted)

    def slope(self, acc: np.ndarray, reading: dict) -> tuple[np.ndarray, int]:
        """The leaky's t (or a linear layer's accumulator) and the right shift that brings it to the output."""
        if not self.leaky:
            return acc, self.out_shift
        order = reading.get("leaky_order", "one_rounding")
        if order == "one_rounding":
            return np.where(acc >= 0, acc << self.s, acc * self.m), self.out_shift
        rounding = "floor" if order == "slope_floored_first" else reading.get("out_rounding", self.out.rounding)
        return np.where(acc >= 0, acc, shift_reading(acc * self.m, self.s, rounding)), self.out_shift - self.s

    def finish(self, t: np.ndarray, shift: int, reading: dict, fitted: bool = True) -> np.ndarray:
        rounded = shift_reading(t, shift, reading.get("out_rounding", self.out.rounding))
        if not fitted:
            return rounded
        return fit_words(rounded, self.out.bits, self.out.signed, reading.get("out_overflow", self.out.overflow))

    def preload_words(self, reading: dict) -> np.ndarray:
        rounding = reading.get("bias_rounding", self.acc.rounding)
        return fit_words(shift_reading(self.bias.words, self.bias_shift, rounding), self.acc.bits, True,
                         reading.get("preload_overflow", self.acc.overflow))

    def accumulate(self, sums: np.ndarray, reading: dict) -> np.ndarray:
        total = sums + self.preload_words(reading)[None, :, None, None]
        return fit_words(total, self.acc.bits, True, reading.get("acc_overflow", self.acc.overflow))

    def pooled(self, y: np.ndarray, reading: dict) -> np.ndarray:
        if self.pool is None:
            return y
        n, c, h, w = y.shape
        top, left, bottom, right = attributes.pad(self.pool)
        low = np.iinfo(np.int64).min if reading.get("pool_padding", "ignored") == "ignored" else 0
        padded = np.full((n, c, h + bottom, w + right), low, np.int64)
        padded[:, :, :h, :w] = y
        return np.maximum.reduce([padded[:, :, dy::2, dx::2][:, :, :(h + bottom) // 2, :(w + right) // 2]
                                  for dy in (0, 1) for dx in (0, 1)])

    def output(self, inputs: list[np.ndarray], reading: dict, sums: np.ndarray | None = None) -> np.ndarray:
        if sums is None or reading.get("weight_order", WEIGHT_ORDERS[0]) != WEIGHT_ORDERS[0]:
            sums = self.sums(inputs[0], reading.get("weight_order", WEIGHT_ORDERS[0]))
        return self.pooled(self.activation(self.accumulate(sums, reading), reading), reading)

    def pool_floor(self) -> int | None:
        """A fused pool's floor: no input makes all four accumulators of a 2x2 tile lower than
        it (for any tile: an interior one has the most taps), so no pooled word comes from an
        accumulator below it. A lower bound of min over inputs of the tile's max accumulator,
        by weak duality: for weights l of the four (l >= 0, sum 1) the max is at least the
        l-weighted mean, whose least value over the input range is exact; the best l of a
        grid of 1/POOL_GRID steps is kept, and the least over the output channels. None without
        a pool."""
        if self.pool is None:
            return None
        k, s = self.kernel, self.stride
        size = s + k
        low, high = self.x_fmt.min_int, self.x_fmt.max_int
        columns = np.zeros((4, self.cout, self.cin, size, size), np.int64)
        for q, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
            columns[q, :, :, dy * s:dy * s + k, dx * s:dx * s + k] = self.weight.words
        best = np.full(self.cout, np.iinfo(np.int64).min)
        for weights in quarter_grid(4, POOL_GRID):
            mean = np.tensordot(np.asarray(weights, np.int64), columns, axes=1).reshape(self.cout, -1)
            least = POOL_GRID * self.preload + np.minimum(mean * low, mean * high).sum(axis=1)
            best = np.maximum(best, -((-least) // POOL_GRID))      # ceil: the accumulators are integers
        return int(best.min())

    # -- the words an activation can see -------------------------------------------------
    def channel_reach(self) -> tuple[np.ndarray, np.ndarray]:
        """Per output channel, the least and the largest accumulator word a window can make: the
        preload plus each product at the end of the input's range that makes it least (largest),
        exact (a tap in the padding is a 0, inside that range)."""
        w = self.weight.words.reshape(self.cout, -1)
        low, high = self.x_fmt.min_int, self.x_fmt.max_int
        return (self.preload + np.minimum(w * low, w * high).sum(axis=1),
                self.preload + np.maximum(w * low, w * high).sum(axis=1))

    def reach(self) -> tuple[int, int]:
        """The least and the largest accumulator word any input can give, over the channels, in range."""
        least, largest = self.channel_reach()
        return max(self.acc.min_int, int(least.min())), min(self.acc.max_int, int(largest.max()))


def window_reaches_padding(op, shape) -> bool:
    """Whether any window of a pool (size, stride, pad) over a map of `shape` (H, W) holds a padded position."""
    size, stride = int(op.attrs["size"]), int(op.attrs["stride"])
    top, left, bottom, right = attributes.pad(op)
    for extent, before, after in ((shape[0], top, bottom), (shape[1], left, right)):
        count = (extent + before + after - size) // stride + 1
        if before > 0 or (count - 1) * stride - before + size > extent:
            return True
    return False


def misread(stored: np.ndarray, order: str, tiles) -> np.ndarray:
    """A (Cout, Cin, T, T) parameter as a reader of the tile stream in `order` would rebuild it."""
    stream = rom_layout.tile_words(stored, *tiles)
    cout, cin, t, _ = stored.shape
    to, ti = -(-cout // tiles[0]), -(-cin // tiles[1])
    if order == WEIGHT_ORDERS[1]:
        blocks = stream.reshape(to, ti, tiles[1], tiles[0], t, t).transpose(0, 1, 3, 2, 4, 5)
    elif order == WEIGHT_ORDERS[2]:
        blocks = stream.reshape(ti, to, tiles[0], tiles[1], t, t).transpose(1, 0, 2, 3, 4, 5)
    elif order == WEIGHT_ORDERS[3]:
        blocks = stream.reshape(to, ti, tiles[0], tiles[1], t, t).transpose(0, 1, 2, 3, 5, 4)
    else:
        raise ValueError(f"unknown weight order {order!r}")
    full = blocks.transpose(0, 2, 1, 3, 4, 5).reshape(to * tiles[0], ti * tiles[1], t, t)
    return np.ascontiguousarray(full[:cout, :cin])


class ConcatModel:
    """A route: each source aligned (a requantize into the concatenation's format), stacked."""

    def __init__(self, graph, layer):
        self.layer = layer
        concat = layer.ops[-1]
        self.out = graph.tensors[layer.output].format
        aligns = {op.output: op for op in layer.ops[:-1]}
        self.sources = []
        for source, aligned in zip(layer.inputs, concat.inputs):
            fmt = graph.tensors[source].format
            self.sources.append((source, fmt, fmt.exp - self.out.exp if aligned in aligns else None))

    def sites(self) -> list[Site]:
        sites = [Site("route_order", "as listed", ("reversed",), "the order of the route's sources")] \
            if len(self.sources) > 1 else []
        for k, (source, fmt, shift) in enumerate(self.sources):
            if shift is None:
                continue
            if shift > 0:
                sites.append(Site(f"align{k}_rounding", self.out.rounding, _readings_for(self.out.rounding, "rounding"),
                                  f"the alignment of {source}: its rounding"))
            sites.append(Site(f"align{k}_overflow", self.out.overflow, _readings_for(self.out.overflow, "overflow"),
                              f"the alignment of {source}: its overflow"))
        return sites

    def stated(self) -> dict:
        return {site.name: site.stated for site in self.sites()}

    def align(self, k: int, words: np.ndarray, reading: dict) -> np.ndarray:
        shift = self.sources[k][2]
        if shift is None:
            return np.asarray(words, np.int64)
        return fit_words(shift_reading(words, shift, reading.get(f"align{k}_rounding", self.out.rounding)),
                         self.out.bits, self.out.signed, reading.get(f"align{k}_overflow", self.out.overflow))

    def output(self, inputs: list[np.ndarray], reading: dict, sums=None) -> np.ndarray:
        parts_ = [self.align(k, x, reading) for k, x in enumerate(inputs)]
        if reading.get("route_order", "as listed") == "reversed":
            parts_ = parts_[::-1]
        return np.concatenate(parts_, axis=1)


class PoolModel:
    """A max-pool (padding ignored) or an upsample; the pool's padding may be read as zeros."""

    def __init__(self, graph, layer):
        self.layer, self.op = layer, layer.ops[0]
        self.fmt = graph.tensors[layer.inputs[0]].format

    def sites(self) -> list[Site]:
        if self.layer.role == "pool":
            return [Site("pool_padding", "ignored", ("zero",), "the max-pool's padding")]
        return []

    def stated(self) -> dict:
        return {site.name: site.stated for site in self.sites()}

    def reaches_padding(self, shape) -> bool:
        return window_reaches_padding(self.op, shape[1:])

    def output(self, inputs: list[np.ndarray], reading: dict, sums=None) -> np.ndarray:
        x = torch.as_tensor(np.asarray(inputs[0], np.float64))
        if self.layer.role == "upsample":
            s = int(self.op.attrs["stride"])
            return np.asarray(x.repeat_interleave(s, 2).repeat_interleave(s, 3), np.int64)
        size, stride = int(self.op.attrs["size"]), int(self.op.attrs["stride"])
        top, left, bottom, right = attributes.pad(self.op)
        value = -float("inf") if reading.get("pool_padding", "ignored") == "ignored" else 0.0
        padded = F.pad(x, (left, right, top, bottom), value=value)
        return F.max_pool2d(padded, size, stride).numpy().astype(np.int64)


def model_for(graph, layer, tiles):
    if layer.role == "conv":
        return ConvModel(graph, layer, tiles)
    if layer.role == "route":
        return ConcatModel(graph, layer)
    return PoolModel(graph, layer)


# -- proofs and witnesses of the activation and alignment sites ----------------------------

def activation_differences(model: ConvModel, site: str, alternatives) -> dict:
    """Per alternative, the accumulator words nearest 0 of each sign where its stored word differs
    from the stated one: {alternative: (a witness >= 0 or None, a witness < 0 or None)}, scanning
    every word the accumulator can hold given the bound (an exhaustive proof where both are None)."""
    low, high = model.reach()
    stated = model.stated()
    found = {a: {} for a in alternatives}
    for sign, start, stop in (("up", 0, high), ("down", -1, low)):
        step = 1 if sign == "up" else -1
        position = start
        while (position <= stop if sign == "up" else position >= stop):
            wanted = [a for a in alternatives if sign not in found[a]]
            if not wanted:
                break
            end = min(position + SCAN_CHUNK - 1, stop) if sign == "up" else max(position - SCAN_CHUNK + 1, stop)
            acc = np.arange(position, end + step, step, dtype=np.int64)
            t, shift = model.slope(acc, stated)
            words = model.finish(t, shift, stated)
            for alternative in wanted:
                reading = stated | {site: alternative}
                other = (model.finish(t, shift, reading) if site != "leaky_order"
                         else model.activation(acc, reading))
                differ = np.flatnonzero(other != words)
                if differ.size:
                    found[alternative][sign] = int(acc[differ[0]])
            position = end + step
    return {a: (found[a].get("up"), found[a].get("down")) for a in alternatives}
