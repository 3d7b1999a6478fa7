"""Per-layer test vectors of the detector's accelerator, chosen so that they pin its arithmetic.

Two test images say little about a circuit's arithmetic: they rarely land on a rounding tie,
seldom saturate, and leave most weight words where a wrong word would not change an output.
For each layer of the HLS table (`hls_source.layers`) this module chooses input maps (cases)
and writes them with the words the layer must give (the bit-true engine's, on the layer alone):

  - the first test image's map at the layer (its top-left corner), when the export has test
    images;
  - synthesised maps, at most `budget` per layer, for what the real one leaves untested:
      * every reading of every site of the layer (`accelerator_mutants`: each rounding, wrap
        for saturate, the leaky's slope floored first, the weight stream's other nestings, a
        pool's padding read as zeros, a route's order, each alignment's rounding and overflow)
        must give another word somewhere, unless it is proven to give the same words for every
        input (then it is the same circuit on this export);
      * every activation that can saturate saturates at both ends (where the bound lets it);
      * every stored weight word (a Winograd layer's U') changed by +1 and by -1 changes some
        output word (checked exactly: an accumulator's distance to the next change of its
        output word, up and down, against each product a word makes).
    A conv's targets are accumulator words (a witness of a reading, a saturation, one below or
    at a change of the output word for a weight's coverage) at one output channel and position:
    the input taps of that position's window the earlier targets left free are solved for the
    exact word (`_solve`), the other taps keep small nonzero words, so every tap of the window
    makes a product; a fused pool's target is a tile's top-left word, its tile-mates pushed
    down by their own taps. Whatever a case is meant to do, what it does is measured on its
    words; a goal is only marked met by an output that differs.

A case's map is the layer's, or at most CROP x CROP of it (the same parity, so a pool reaches
its padding where the network's map does): the table's arithmetic runs on any map up to its
own, and the test bench runs the row on the case's geometry. A layer's search ends when every
goal is met, at `budget` cases, or when a case that only chases weight words pins fewer than
SMALL_GAIN of them.

`choose` returns the cases (layer index, input maps, output map, geometry) and the report: per
layer the cases, each site's readings caught, proven equivalent (with why) and left, the
saturations, and the weight words whose +-1 is caught. Everything is deterministic for a seed.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from toolchain.export import hls_source
from toolchain.export.accelerator_mutants import (POOL_GRID, ConcatModel, ConvModel, PoolModel,
                                                  activation_differences, misread, model_for, quarter_grid)
from toolchain.fixedpoint import engine, winograd
from toolchain.fixedpoint.graph import IntegerGraph

NEVER = np.iinfo(np.int64).max // 4          # no change of the output word within reach
CROP = 32                                    # a case's map is at most this many rows and columns
SMALL_GAIN = 0.002                           # a weight-chasing case pinning fewer of the words ends the search
GIVE_UP = 3                                  # positions a target is tried at in a case, cases it is tried in


def choose(graph: IntegerGraph, images: np.ndarray | None, budget: int, seed: int, tiles=(8, 8)):
    """The layer vector cases of every layer and the coverage report (see the module text)."""
    rows = hls_source.layers(graph)
    real = None
    if images is not None and len(images):
        real = engine.run(graph, {graph.inputs[0]: np.asarray(images[:1])},
                          keep=sorted({n for layer in rows for n in (*layer.inputs, layer.output)}))
    cases, report = [], {}
    for index, layer in enumerate(rows):
        rng = np.random.default_rng([seed, index])
        chooser = _Chooser(graph, layer, model_for(graph, layer, tiles), rng)
        if real is not None:
            chooser.add([chooser.cropped(real.words(n)[:1].astype(np.int64)) for n in layer.inputs],
                        "the first test image")
        chooser.synthesise(budget)
        cases += [(index, [x[0] for x in inputs], output[0], chooser.dims(inputs, output))
                  for inputs, output, _ in chooser.cases]
        report[layer.name] = chooser.report()
    return cases, {"layers": report, "cases": len(cases), "summary": summary(report)}


def summary(report: dict) -> dict:
    """Totals over the layers: readings caught / left / equivalent, weight words covered."""
    caught = sum(len(s["caught"]) for r in report.values() for s in r["sites"])
    left = sum(len(s["left"]) for r in report.values() for s in r["sites"])
    equivalent = sum(len(s["equivalent"]) for r in report.values() for s in r["sites"])
    weights = [r["weights"] for r in report.values() if "weights" in r]
    return {"readings_caught": caught, "readings_left": left, "readings_equivalent": equivalent,
            "readings_reproducing": math.prod(1 + len(s["left"]) for r in report.values() for s in r["sites"]),
            "weight_words": sum(w["words"] for w in weights),
            "weight_words_caught": sum(w["both"] for w in weights),
            "saturation_sides_left": sum(len(r.get("saturation", {}).get("left", [])) for r in report.values())}


class _Chooser:
    def __init__(self, graph, layer, model, rng):
        self.graph, self.layer, self.model, self.rng = graph, layer, model, rng
        self.sub = hls_source.layer_graph(graph, layer)
        _, h, w = graph.tensors[layer.inputs[0]].shape
        crop = CROP // 2 if layer.role == "upsample" else CROP        # an upsample doubles its map
        # the layer runs on a map of its own size up to CROP, of the same parity (a pool's padding
        # is reached where the network's map reaches it)
        self.size = tuple(n if n <= crop else crop - (crop - n) % 2 for n in (int(h), int(w)))
        self.shapes = {n: (int(graph.tensors[n].shape[0]),) + self.size for n in layer.inputs}
        self.stated = model.stated()
        self.cases = []
        self.differences, self.boundaries, self.tries = {}, {}, {}
        self.floor = model.pool_floor() if isinstance(model, ConvModel) else None
        self.sites = model.sites()
        self.caught = {(s.name, a): False for s in self.sites for a in s.alternatives}
        self.equivalent = {}
        for site in self.sites:
            for alternative in site.alternatives:
                why = self._equivalence(site.name, alternative)
                if why:
                    self.equivalent[(site.name, alternative)] = why
        self.conv = isinstance(model, ConvModel)
        if self.conv:
            shape = model.stored.words.shape
            self.plus = np.zeros(shape, bool)
            self.minus = np.zeros(shape, bool)
            low, high = model.reach()
            lowest = low if self.floor is None else max(low, self.floor)     # what a pool can pass
            self.sides = {"high": bool(model.unfitted(np.array([high]), self.stated)[0] > model.out.max_int),
                          "low": bool(model.unfitted(np.array([lowest]), self.stated)[0] < model.out.min_int)}
            self.saturated = {"high": False, "low": False}

    # -- proofs --------------------------------------------------------------------------
    def _equivalence(self, site: str, alternative: str) -> str | None:
        m = self.model
        if isinstance(m, ConvModel):
            if site in ("out_rounding", "out_overflow", "leaky_order"):
                up, down = self._difference(site, alternative)
                if up is None and down is None:
                    low, high = m.reach()
                    return f"every accumulator word a window can make ({low}..{high}) gives the same output word"
                if up is None and self.floor is not None and down < self.floor:
                    return (f"the words differ only at accumulators <= {down}, and no input brings all four of a "
                            f"2x2 pool tile below {self.floor}: the pool never passes such a word")
                return None
            if site in ("bias_rounding", "preload_overflow"):
                if np.array_equal(m.preload_words(self.stated), m.preload_words(self.stated | {site: alternative})):
                    return "every output channel's bias gives the same preload"
                return None
            if site == "acc_overflow":
                if m.bound <= min(-m.acc.min_int, m.acc.max_int):
                    return f"no sum passes {m.bound}, inside the {m.acc.bits}-bit accumulator"
                return None
            if site == "weight_order":
                if np.array_equal(misread(m.stored.words, alternative, m.tiles), m.stored.words):
                    return "the stream read in that order gives the same words"
                return None
            if site == "pool_padding" and m.activation(np.array([m.reach()[0]]), self.stated)[0] >= 0:
                return "no output word is negative, so a zero in the padding never wins"
            return None
        if isinstance(m, ConcatModel):
            if site.startswith("align"):
                k = int(site[5:site.index("_")])
                fmt = m.sources[k][1]
                words = np.arange(fmt.min_int, fmt.max_int + 1, dtype=np.int64)
                if np.array_equal(m.align(k, words, self.stated), m.align(k, words, self.stated | {site: alternative})):
                    return f"every word of {m.sources[k][0]} aligns to the same word"
            return None
        if isinstance(m, PoolModel) and site == "pool_padding":
            if m.fmt.min_int >= 0:
                return "an unsigned map: a zero in the padding never beats a word"
            if not m.reaches_padding(self.shapes[self.layer.inputs[0]]):
                return "no window reaches the padding"
        return None

    def _difference(self, site: str, alternative: str):
        if (site, alternative) not in self.differences:
            alternatives = next(s.alternatives for s in self.sites if s.name == site)
            for other, found in activation_differences(self.model, site, alternatives).items():
                self.differences[(site, other)] = found
        return self.differences[(site, alternative)]

    def cropped(self, x: np.ndarray) -> np.ndarray:
        """The top-left corner of a map, of the case size."""
        return np.ascontiguousarray(x[:, :, :self.size[0], :self.size[1]])

    def dims(self, inputs, output) -> tuple[int, ...]:
        """A case's geometry for the test bench: input rows and columns, output's, the conv's map."""
        conv = self._conv_map() if self.conv else (0, 0)
        return (*inputs[0].shape[2:], *output.shape[2:], *conv)

    # -- adding a case ---------------------------------------------------------------------
    def add(self, inputs: list[np.ndarray], why: str) -> None:
        run = engine.run(self.sub, dict(zip(self.layer.inputs, inputs)), keep=[self.layer.output])
        words = run.words(self.layer.output).astype(np.int64)
        sums = self.model.sums(inputs[0]) if self.conv else None
        mine = self.model.output(inputs, self.stated, sums)
        if not np.array_equal(mine, words):
            raise ValueError(f"{self.layer.name}: the reading model differs from the engine (a toolchain fault)")
        for (site, alternative), done in self.caught.items():
            if done or (site, alternative) in self.equivalent:
                continue
            other = self.model.output(inputs, self.stated | {site: alternative}, sums)
            self.caught[(site, alternative)] = other.shape != words.shape or not np.array_equal(other, words)
        if self.conv:
            acc = self.model.accumulate(sums, self.stated)
            unfitted = self.model.unfitted(acc, self.stated)
            self.saturated["high"] |= bool((unfitted > self.model.out.max_int).any())
            self.saturated["low"] |= bool((unfitted < self.model.out.min_int).any())
            self._cover(inputs[0], acc)
        self.cases.append((inputs, words, why))

    # -- which weight words a case covers ------------------------------------------------------
    def _distances(self, acc: np.ndarray):
        """Per accumulator word (N, Cout, Hc, Wc): the least raise and the least drop that change
        the layer's stored output (through a fused pool's max), NEVER where none within reach."""
        m, stated = self.model, self.stated
        y = m.activation(acc, stated)
        if m.pool is not None:
            others = _pool_others(y)
            up_threshold = np.maximum(y, others)
            down_ok = y > others
        else:
            up_threshold, down_ok = y, np.ones_like(y, bool)
        span = 2 * m.bound + 2

        def first(predicate):
            low = np.zeros_like(acc)
            high = np.full_like(acc, span)
            never = ~predicate(high)
            for _ in range(int(span).bit_length() + 1):
                middle = (low + high) // 2
                hit = predicate(middle)
                high = np.where(hit, middle, high)
                low = np.where(hit, low, middle)
            return np.where(never, NEVER, high)

        def value(a):
            return m.activation(np.clip(a, m.acc.min_int, m.acc.max_int), stated)
        up = first(lambda d: value(acc + d) > up_threshold)
        down = first(lambda d: value(acc - d) < y)
        down = np.where(down_ok, down, NEVER)
        return up, down

    def _cover(self, x: np.ndarray, acc: np.ndarray) -> None:
        m = self.model
        if m.acc.overflow == "wrap" or m.out.overflow == "wrap":
            return                     # not monotone: no claim is made (the report says so)
        up, down = self._distances(acc)
        up = torch.as_tensor(up)
        down = torch.as_tensor(down)
        if m.winograd:
            self._cover_winograd(x, up, down)
            return
        top, left, bottom, right = m.pad
        xp = torch.nn.functional.pad(torch.as_tensor(x), (left, right, top, bottom))
        n, cout, hc, wc = acc.shape
        s, k = m.stride, m.kernel
        pooled = m.pool is not None
        for ky in range(k):
            for kx in range(k):
                tap = xp[:, :, ky:ky + s * (hc - 1) + 1:s, kx:kx + s * (wc - 1) + 1:s]     # (N, Cin, Hc, Wc)
                # a fall at one position of a pool tile shows only where no tile-mate rises with it
                plus_alone = ~_mates_any(tap > 0) if pooled else True
                minus_alone = ~_mates_any(tap < 0) if pooled else True
                tap = tap.unsqueeze(1)                                                  # (N, 1, Cin, Hc, Wc)
                u, d = up.unsqueeze(2), down.unsqueeze(2)                               # (N, Cout, 1, Hc, Wc)
                plus = ((tap > 0) & (tap >= u)) | ((tap < 0) & (-tap >= d) & _unsqueezed(plus_alone))
                minus = ((tap > 0) & (tap >= d) & _unsqueezed(minus_alone)) | ((tap < 0) & (-tap >= u))
                self.plus[:, :, ky, kx] |= plus.any(dim=(0, 3, 4)).numpy()
                self.minus[:, :, ky, kx] |= minus.any(dim=(0, 3, 4)).numpy()

    def _cover_winograd(self, x, up, down) -> None:
        """U'[co, ci, i, j] + delta moves output (2ty + a, 2tx + b) by floor(delta * A[a][i] A[b][j] * V / 4)."""
        m = self.model
        top, left, bottom, right = m.pad
        n, cin, h, w = x.shape
        hout, wout = up.shape[2], up.shape[3]
        ty, tx = -(-hout // 2), -(-wout // 2)
        xp = torch.nn.functional.pad(torch.as_tensor(x), (left, right + 2 * tx - wout, top, bottom + 2 * ty - hout))
        d = xp.unfold(2, 4, 2).unfold(3, 4, 2)                                  # (N, Cin, ty, tx, 4, 4)
        bt = torch.as_tensor(winograd.BT)
        v = torch.einsum("ij,nctxjk,lk->nctxil", bt, d, bt)
        upp = torch.full((n, up.shape[1], 2 * ty, 2 * tx), NEVER, dtype=torch.int64)
        dnp = upp.clone()
        upp[:, :, :hout, :wout], dnp[:, :, :hout, :wout] = up, down
        at = winograd.AT
        corners = [(a, b) for a in range(2) for b in range(2)]       # a Winograd tile is a pool tile
        for i in range(4):
            for j in range(4):
                vij = v[..., i, j].unsqueeze(1)                                 # (N, 1, Cin, ty, tx)
                for delta, into in ((1, self.plus), (-1, self.minus)):
                    change = {(a, b): torch.div(delta * int(at[a][i] * at[b][j]) * vij, 4, rounding_mode="floor")
                              for a, b in corners}
                    seen = torch.zeros(up.shape[1], cin, dtype=torch.bool)
                    for a, b in corners:
                        u = upp[:, :, a::2, b::2].unsqueeze(2)                    # (N, Cout, 1, ty, tx)
                        dd = dnp[:, :, a::2, b::2].unsqueeze(2)
                        step = change[(a, b)]
                        # with a fused pool a fall shows only where no tile-mate rises with it
                        alone = ~torch.stack([change[q] > 0 for q in corners if q != (a, b)]).any(dim=0) \
                            if m.pool is not None else True
                        hit = ((step > 0) & (step >= u)) | ((step < 0) & (-step >= dd) & alone)
                        seen |= hit.any(dim=(0, 3, 4))
                    into[:, :, i, j] |= seen.numpy()

    # -- synthesis -------------------------------------------------------------------------------
    def synthesise(self, budget: int) -> None:
        """Cases until every goal is met, `budget` are made, or a case that only chases weight
        words pins fewer than SMALL_GAIN of them (the last few words cost a case each)."""
        for _ in range(budget):
            before = self._pinned()
            chasing = self.conv and not self._open() and all(self.saturated[s] or not self.sides[s]
                                                              for s in self.sides)
            inputs = self._next_case()
            if inputs is None:
                return
            self.add(*inputs)
            if chasing and self._pinned() - before < max(1, SMALL_GAIN * self.plus.size):
                return

    def _pinned(self) -> int:
        return int((self.plus & self.minus).sum()) if self.conv else 0

    def _open(self) -> list:
        return [key for key, done in self.caught.items() if not done and key not in self.equivalent]

    def _next_case(self):
        if isinstance(self.model, ConvModel):
            return self._conv_case()
        if not self._open():
            return None
        if isinstance(self.model, ConcatModel):
            return self._concat_case()
        return self._pool_case()

    def _random_map(self, fmt, shape, scale: float = 1.0) -> np.ndarray:
        low, high = fmt.min_int, fmt.max_int
        span = max(1, int((high - low) * scale) // 2)
        middle = (low + high) // 2 if fmt.min_int >= 0 else 0
        return self.rng.integers(max(low, middle - span), min(high, middle + span) + 1, size=shape, dtype=np.int64)

    def _pool_case(self):
        fmt = self.graph.tensors[self.layer.inputs[0]].format
        shape = (1,) + self.shapes[self.layer.inputs[0]]
        if len(self.cases) == 0:
            return [self._random_map(fmt, shape)], "random words"
        return [np.full(shape, fmt.min_int, np.int64) + self.rng.integers(0, 2, size=shape)], \
            "the lowest words everywhere: a zero in the padding would win"

    def _concat_case(self):
        m = self.model
        inputs = []
        for k, (source, fmt, shift) in enumerate(m.sources):
            shape = (1,) + self.shapes[source]
            x = self._random_map(fmt, shape).reshape(-1)
            # every word of the source's format once (as far as the map holds them): each alignment
            # reading that differs from the stated one differs on one of them
            words = np.arange(fmt.min_int, fmt.max_int + 1, dtype=np.int64)
            self.rng.shuffle(words)
            x[:min(x.size, words.size)] = words[:x.size]
            inputs.append(x.reshape(shape))
        return inputs, "every word of each source's format, shuffled"

    # -- conv cases ------------------------------------------------------------------------------
    def _conv_goals(self) -> list[tuple[int, int, str]]:
        """(output channel, accumulator word to reach, why), most needed first."""
        m, goals = self.model, []
        low, high = m.reach()
        for site, alternative in self._open():
            if site in ("out_rounding", "out_overflow", "leaky_order"):
                up, down = self._difference(site, alternative)
                for witness in (up, down):
                    if witness is not None and (self.floor is None or witness >= self.floor):
                        goals.append((self._channel_for(witness), witness, f"{site}={alternative}"))
            elif site in ("bias_rounding", "preload_overflow"):
                changed = m.preload_words(self.stated | {site: alternative})
                for co in np.flatnonzero(changed != m.preload):
                    witness = _shifted_difference(m, self.stated, int(changed[co] - m.preload[co]))
                    if witness is not None:
                        goals.append((int(co), witness, f"{site}={alternative}"))
                        break
        for side in ("high", "low"):
            if self.sides[side] and not self.saturated[side]:
                witness = _saturating(m, self.stated, side)
                goals.append((self._channel_for(witness), witness, f"saturate {side}"))
        # weight words: a channel's words are covered at once by a target one below (and one at)
        # a change of its output word, through a window of nonzero taps: the channels with the
        # most words left first
        if not (m.acc.overflow == "wrap" or m.out.overflow == "wrap"):
            left = (~self.plus).reshape(m.cout, -1).sum(axis=1) + (~self.minus).reshape(m.cout, -1).sum(axis=1)
            for co in np.argsort(-left, kind="stable"):
                if left[co] == 0:
                    break
                start = int(m.preload[co])
                if start not in self.boundaries:
                    self.boundaries[start] = _change_above(m, self.stated, start)
                boundary = self.boundaries[start]
                if boundary is not None:
                    goals += [(int(co), boundary - 1, f"weights of channel {co} +1"),
                              (int(co), boundary, f"weights of channel {co} -1")]
        return goals

    def _channels_reaching(self, acc_word: int) -> list[int]:
        """Output channels whose full window can make the accumulator word, the widest margin first."""
        low, high = self.model.channel_reach()
        margin = np.minimum(acc_word - low, high - acc_word)
        return [int(c) for c in np.argsort(-margin, kind="stable") if margin[c] >= 0]

    def _channel_for(self, acc_word: int) -> int:
        """The output channel whose window reaches an accumulator word with the widest margin."""
        return (self._channels_reaching(acc_word) or [0])[0]

    def _conv_case(self):
        goals = self._conv_goals()
        if not goals and all(self.caught[k] or k in self.equivalent for k in self.caught):
            return None
        m = self.model
        x_shape = (1,) + self.shapes[self.layer.inputs[0]]
        cin, h, w = x_shape[1:]
        # positive taps, large enough that one word more of a weight often changes some other
        # channel's output word too
        x = self.rng.integers(1, max(1, m.x_fmt.max_int) + 1, size=x_shape, dtype=np.int64)
        fixed = np.zeros(x_shape[1:], bool)
        hc, wc = self._conv_map()
        step = 2 if m.pool is not None else 1
        positions = [(oy, ox) for oy in range(0, hc, step) for ox in range(0, wc, step)]
        if m.pool is not None:         # tile-mates pushed down by taps no target's window holds
            positions = [(oy, ox) for oy, ox in positions if (oy // 2) % 2 == 0 and (ox // 2) % 2 == 0]
        goals = [g for g in goals if self.tries.get(g, 0) < GIVE_UP]
        readings = [g for g in goals if not g[2].startswith("weights")]
        weights = [g for g in goals if g[2].startswith("weights")]
        # a reading's witness at a whole window first (the most taps to solve with); the weights'
        # targets in raster order, where each position still has taps of its own
        whole = sorted(positions, key=lambda p: -len(self._window(*p)))
        placed = self._place_goals(x[0], fixed, readings, whole, pooled=m.pool is not None)
        placed += self._place_goals(x[0], fixed, weights, positions, pooled=False)
        if placed == 0 and len(self.cases) > 0:
            return None
        return [x], f"{placed} targets placed"

    def _place_goals(self, x, fixed, goals, positions, pooled: bool) -> int:
        """Each goal at the next position that takes it (a goal missed at GIVE_UP positions waits
        for the next case); the number placed."""
        placed, misses = 0, 0
        for oy, ox in positions:
            if not goals:
                break
            co, target, why = goals[0]
            weights = why.startswith("weights")
            place = self._place_tile if pooled else self._place
            if why.startswith("saturate"):        # any word past the end will do: the window at its extreme
                place = self._place_extreme
            channels = [co] if weights else [co] + [c for c in self._channels_reaching(target) if c != co][:3]
            if any(place(x, fixed, oy, ox, c, target, positive=weights) for c in channels):
                goals.pop(0)
                placed, misses = placed + 1, 0
            else:
                misses += 1
                if misses >= GIVE_UP:
                    self.tries[goals[0]] = self.tries.get(goals[0], 0) + 1
                    goals.pop(0)
                    misses = 0
        return placed

    def _conv_map(self):
        m = self.model
        h, w = self.size
        top, left, bottom, right = m.pad
        return (h + top + bottom - m.kernel) // m.stride + 1, (w + left + right - m.kernel) // m.stride + 1

    def _window(self, oy, ox):
        m = self.model
        top, left = m.pad[0], m.pad[1]
        h, w = self.size
        taps = []
        for ky in range(m.kernel):
            for kx in range(m.kernel):
                iy, ix = oy * m.stride - top + ky, ox * m.stride - left + kx
                if 0 <= iy < h and 0 <= ix < w:
                    taps.append((ky, kx, iy, ix))
        return taps

    def _place(self, x, fixed, oy, ox, co, target, positive: bool = False) -> bool:
        """Solve the free taps of (oy, ox)'s window for accumulator word `target` at channel co."""
        m = self.model
        weight = m.weight.words[co]
        taps = self._window(oy, ox)
        free, rest = [], int(m.preload[co])
        for ky, kx, iy, ix in taps:
            for ci in range(weight.shape[0]):
                if fixed[ci, iy, ix]:
                    rest += int(weight[ci, ky, kx]) * int(x[ci, iy, ix])
                else:
                    free.append((ci, iy, ix, int(weight[ci, ky, kx])))
        if not free:
            return False
        start = [int(x[f[0], f[1], f[2]]) for f in free]
        values = _solve([f[3] for f in free], target - rest, max(1, m.x_fmt.min_int) if positive else m.x_fmt.min_int,
                        m.x_fmt.max_int, self.rng, start)
        if values is None:
            return False
        for (ci, iy, ix, _), v in zip(free, values):
            x[ci, iy, ix] = v
        for ky, kx, iy, ix in taps:
            fixed[:, iy, ix] = True
        if m.pool is not None:
            self._push_down(x, fixed, oy, ox, co)
        return True

    def _place_tile(self, x, fixed, oy, ox, co, target, positive: bool = False) -> bool:
        """A fused pool's tile: its top-left word at `target` exactly and its three tile-mates low
        enough that the pool's max is the target's word (so a reading that changes it shows): a
        coordinate descent over the taps of the four windows on the target's error and the
        mates' excess, then a repair of the target's last gap."""
        m = self.model
        hc, wc = self._conv_map()
        quads = [(qy, qx) for qy, qx in ((oy, ox), (oy, ox + 1), (oy + 1, ox), (oy + 1, ox + 1)) if qy < hc and qx < wc]
        columns, base = {}, []
        for q, (qy, qx) in enumerate(quads):
            total = int(m.preload[co])
            for ky, kx, iy, ix in self._window(qy, qx):
                for ci in range(m.cin):
                    weight = int(m.weight.words[co, ci, ky, kx])
                    if fixed[ci, iy, ix]:
                        total += weight * int(x[ci, iy, ix])
                    else:
                        columns.setdefault((ci, iy, ix), [0] * len(quads))[q] += weight
            base.append(total)
        if not columns:
            return False
        keys = list(columns)
        c = np.asarray([columns[key] for key in keys], np.int64).T          # (quads, taps)
        low, high = m.x_fmt.min_int, m.x_fmt.max_int
        y_target = m.activation(np.array([target]), self.stated)[0]
        gap = 1
        while gap < 4 * m.bound and m.activation(np.array([target - gap]), self.stated)[0] >= y_target - 1:
            gap *= 2
        limit = target - gap
        mates = c[1:]
        v = np.where(c[0] - (mates.max(axis=0) if len(mates) else 0) > 0, high, low).astype(np.int64)
        base = np.asarray(base, np.int64)

        def cost(acc):
            return (acc[0] - target) ** 2 + (np.maximum(acc[1:] - limit, 0) ** 2).sum()
        acc = base + c @ v
        steps = np.array([1, 2, 4, 8, 16, 32, 64, 128, 256, 1 << 12, 1 << 20], np.int64)
        for _ in range(12):
            before = cost(acc)
            for j in self.rng.permutation(len(keys)):
                column = c[:, j]
                if not column.any():
                    continue
                candidates = np.clip(np.concatenate([v[j] + steps, v[j] - steps, [low, high]]), low, high)
                if column[0]:
                    candidates = np.append(candidates, np.clip(v[j] + (target - acc[0]) // column[0], low, high))
                trials = acc[:, None] + column[:, None] * (candidates[None, :] - v[j])
                costs = (trials[0] - target) ** 2 + (np.maximum(trials[1:] - limit, 0) ** 2).sum(axis=0)
                best = int(np.argmin(costs))
                if costs[best] < cost(acc):
                    acc = trials[:, best]
                    v[j] = candidates[best]
            if cost(acc) == 0 or cost(acc) == before:
                break
        if (acc[1:] > limit).any():
            return False
        if acc[0] != target:
            slack = [j for j in range(len(keys)) if c[0, j] and not c[1:, j].any()] or list(range(len(keys)))
            fixed_v = _repair([int(c[0, j]) for j in slack], [int(v[j]) for j in slack], int(target - acc[0]),
                              low, high)
            if fixed_v is None:
                return False
            trial = v.copy()
            trial[slack] = fixed_v
            acc = base + c @ trial
            if acc[0] != target or (acc[1:] > limit).any():
                return False
            v = trial
        for (ci, iy, ix), value in zip(keys, v):
            x[ci, iy, ix] = value
            fixed[ci, iy, ix] = True
        for qy, qx in quads:
            for _, _, iy, ix in self._window(qy, qx):
                fixed[:, iy, ix] = True
        return True

    def _place_extreme(self, x, fixed, oy, ox, co, target, positive: bool = False) -> bool:
        """The free taps of (oy, ox)'s window (with a fused pool, its tile's four windows) at the end
        of their range that moves the accumulators toward `target`, which all must then pass. For
        a tile, each tap's end follows the sign of a weighted sum of its four coefficients (the
        weights of a grid of quarters, the best kept: the primal side of `pool_floor`'s bound)."""
        m = self.model
        hc, wc = self._conv_map()
        quads = [(oy, ox)] if m.pool is None else [(qy, qx) for qy, qx in
                                                   ((oy, ox), (oy, ox + 1), (oy + 1, ox), (oy + 1, ox + 1))
                                                   if qy < hc and qx < wc]
        pixels = sorted({(iy, ix) for qy, qx in quads for _, _, iy, ix in self._window(qy, qx)})
        index = {p: i for i, p in enumerate(pixels)}
        columns = np.zeros((len(quads), len(pixels), m.cin), np.int64)          # (quad, pixel, ci)
        for q, (qy, qx) in enumerate(quads):
            for ky, kx, iy, ix in self._window(qy, qx):
                columns[q, index[(iy, ix)]] = m.weight.words[co, :, ky, kx]
        current = np.stack([x[:, iy, ix] for iy, ix in pixels])                   # (pixel, ci)
        free = ~np.stack([fixed[:, iy, ix] for iy, ix in pixels])
        up = target > m.preload[co]
        sign = 1 if up else -1                     # maximise the least of sign * accumulator
        best = None
        for weights in quarter_grid(len(quads), POOL_GRID):
            mean = np.tensordot(np.asarray(weights, np.int64), columns, axes=1)
            trial = np.where(free, np.where((mean > 0) == up, m.x_fmt.max_int, m.x_fmt.min_int), current)
            worst = int((sign * (int(m.preload[co]) + (columns * trial[None]).sum(axis=(1, 2)))).min())
            if best is None or worst > best[0]:
                best = (worst, trial)
        trial = best[1]
        if len(quads) > 1 and best[0] < sign * target:
            trial = _balance(columns, trial, free, int(m.preload[co]), sign, m.x_fmt.min_int, m.x_fmt.max_int)
        worst = int((sign * (int(m.preload[co]) + (columns * trial[None]).sum(axis=(1, 2)))).min())
        if worst < sign * target:
            return False
        best = (worst, trial)
        for (iy, ix), values in zip(pixels, best[1]):
            x[:, iy, ix] = values
            fixed[:, iy, ix] = True
        return True

    def _push_down(self, x, fixed, oy, ox, co) -> None:
        """The taps only the target's three tile-mates read, set to lower their words."""
        m = self.model
        mates = [(oy, ox + 1), (oy + 1, ox), (oy + 1, ox + 1)]
        pull = {}
        for my, mx in mates:
            for ky, kx, iy, ix in self._window(my, mx):
                if not fixed[0, iy, ix]:
                    pull.setdefault((iy, ix), np.zeros(m.cin, np.int64))
                    pull[(iy, ix)] += m.weight.words[co, :, ky, kx]
        for (iy, ix), weights in pull.items():
            x[:, iy, ix] = np.where(weights > 0, m.x_fmt.min_int, m.x_fmt.max_int)
            fixed[:, iy, ix] = True

    def report(self) -> dict:
        sites = []
        for site in self.sites:
            sites.append({"site": site.name, "what": site.what, "stated": site.stated,
                          "caught": [a for a in site.alternatives if self.caught[(site.name, a)]],
                          "equivalent": {a: self.equivalent[(site.name, a)] for a in site.alternatives
                                         if (site.name, a) in self.equivalent},
                          "left": [a for a in site.alternatives
                                   if not self.caught[(site.name, a)] and (site.name, a) not in self.equivalent]})
        entry = {"cases": len(self.cases), "synthesised": sum(1 for c in self.cases if c[2] != "the first test image"),
                 "sites": sites}
        if self.conv:
            m = self.model
            entry["saturation"] = {"reachable": [s for s, r in self.sides.items() if r],
                                   "seen": [s for s, r in self.saturated.items() if r],
                                   "left": [s for s, r in self.sides.items() if r and not self.saturated[s]]}
            analysed = not (m.acc.overflow == "wrap" or m.out.overflow == "wrap")
            entry["weights"] = {"param": self.layer.ops[0].params["transformed" if m.winograd else "weight"],
                                "words": int(self.plus.size), "plus": int(self.plus.sum()),
                                "minus": int(self.minus.sum()), "both": int((self.plus & self.minus).sum()),
                                "analysed": analysed}
        return entry


def _balance(columns, x, free, preload, sign, low, high, passes: int = 6):
    """A coordinate ascent of the least of sign * the accumulators over the free taps, each tap
    tried at both ends of its range (an end is where a linear objective's optimum lies)."""
    flat = columns.reshape(columns.shape[0], -1)
    x, free = x.reshape(-1).copy(), free.reshape(-1)
    acc = preload + flat @ x
    for _ in range(passes):
        moved = False
        for j in np.flatnonzero(free):
            for value in (low, high):
                trial = acc + flat[:, j] * (value - x[j])
                if (sign * trial).min() > (sign * acc).min():
                    acc, x[j], moved = trial, value, True
        if not moved:
            break
    return x.reshape(columns.shape[1:])


def _mates_any(flags: torch.Tensor) -> torch.Tensor:
    """Per position of (..., H, W), whether another position of its 2x2 pool tile is flagged."""
    h, w = flags.shape[-2:]
    padded = torch.nn.functional.pad(flags.to(torch.int64), (0, w % 2, 0, h % 2))
    tiles = padded.unfold(-2, 2, 2).unfold(-2, 2, 2)                  # (..., H/2, W/2, 2, 2)
    count = tiles.sum(dim=(-1, -2), keepdim=True).expand_as(tiles) - tiles
    back = count.permute(*range(count.dim() - 4), -4, -2, -3, -1).reshape(padded.shape)
    return back[..., :h, :w] > 0


def _unsqueezed(mask):
    return mask.unsqueeze(1) if isinstance(mask, torch.Tensor) else mask


def _pool_others(y: np.ndarray) -> np.ndarray:
    """Per position, the largest word of the other in-map positions of its 2x2 pool tile."""
    n, c, h, w = y.shape
    low = np.iinfo(np.int64).min
    padded = np.full((n, c, h + h % 2, w + w % 2), low, np.int64)
    padded[:, :, :h, :w] = y
    tiles = padded.reshape(n, c, (h + h % 2) // 2, 2, (w + w % 2) // 2, 2)
    out = np.full_like(tiles, low)
    for dy in (0, 1):
        for dx in (0, 1):
            others = [tiles[:, :, :, a, :, b] for a in (0, 1) for b in (0, 1) if (a, b) != (dy, dx)]
            out[:, :, :, dy, :, dx] = np.maximum.reduce(others)
    return out.reshape(n, c, h + h % 2, w + w % 2)[:, :, :h, :w]


def _shifted_difference(m: ConvModel, stated: dict, delta: int) -> int | None:
    """An accumulator word whose output word changes when it moves by `delta` (a preload read otherwise)."""
    low, high = m.reach()
    for start in range(0, max(high, -low) + 1, 1 << 16):
        for sign in (1, -1):
            acc = sign * np.arange(start, start + (1 << 16), dtype=np.int64)
            acc = acc[(acc >= low) & (acc <= high) & (acc + delta >= m.acc.min_int) & (acc + delta <= m.acc.max_int)]
            if not acc.size:
                continue
            differ = np.flatnonzero(m.activation(acc, stated) != m.activation(acc + delta, stated))
            if differ.size:
                return int(acc[differ[0]])
    return None


def _saturating(m: ConvModel, stated: dict, side: str) -> int:
    """The accumulator word nearest 0 whose activation passes the output's range on `side`."""
    low, high = m.reach()
    lo, hi = (0, high) if side == "high" else (0, -low)
    sign = 1 if side == "high" else -1

    def passes(a):
        value = m.unfitted(np.array([sign * a], np.int64), stated)[0]
        return value > m.out.max_int if side == "high" else value < m.out.min_int
    while lo < hi:
        middle = (lo + hi) // 2
        if passes(middle):
            hi = middle
        else:
            lo = middle + 1
    return sign * lo


def _change_above(m: ConvModel, stated: dict, start: int) -> int | None:
    """The first accumulator word above `start` whose output word differs from the one below it
    (and passes no end of the range)."""
    low, high = m.reach()
    for first in range(start, high + 1, 1 << 16):
        acc = np.arange(first, min(first + (1 << 16), high + 1), dtype=np.int64)
        y = m.activation(acc, stated)
        below = m.activation(acc - 1, stated)
        inside = (m.unfitted(acc, stated) <= m.out.max_int) & (m.unfitted(acc - 1, stated) >= m.out.min_int)
        hit = np.flatnonzero((y != below) & inside)
        if hit.size:
            return int(acc[hit[0]])
    return None


def _solve(weights: list[int], target: int, low: int, high: int, rng, start: list[int]) -> list[int] | None:
    """Integers x in [low, high] (nonzero where the range allows) with sum w * x = target, or None:
    a greedy pass over the taps, largest weight first, then a repair of the last gap."""
    w = [int(v) for v in weights]
    if not any(w):
        return None if target else list(start)
    n = len(w)
    for attempt in range(4):
        x = [int(v) for v in start] if attempt == 0 else [int(v) for v in rng.integers(low, high + 1, size=n)]
        order = sorted(range(n), key=lambda j: -abs(w[j])) if attempt == 0 else [int(j) for j in rng.permutation(n)]
        total = sum(a * b for a, b in zip(w, x))
        for _ in range(2):
            for j in order:
                if w[j] == 0:
                    continue
                rest = target - total + w[j] * x[j]
                value = min(high, max(low, int(np.floor(rest / w[j] + 0.5))))
                if value == 0 and low < 0 < high and rest != 0:
                    value = 1 if rest * w[j] > 0 else -1
                total += w[j] * (value - x[j])
                x[j] = value
            if total == target:
                return x
        fixed = _repair(w, x, target - total, low, high)
        if fixed is not None:
            return fixed
    return None


def _repair(w, x, gap, low, high):
    """One or two taps moved by small steps to close the gap exactly."""
    for j, wj in enumerate(w):
        if wj and gap % wj == 0 and low <= x[j] + gap // wj <= high:
            return x[:j] + [x[j] + gap // wj] + x[j + 1:]
    by_product = {}
    for j, wj in enumerate(w):
        for a in (-4, -3, -2, -1, 1, 2, 3, 4):
            if wj and low <= x[j] + a <= high:
                by_product.setdefault(a * wj, (j, a))
    for j, wj in enumerate(w):
        for a in (-4, -3, -2, -1, 1, 2, 3, 4):
            if not (wj and low <= x[j] + a <= high):
                continue
            other = by_product.get(gap - a * wj)
            if other is not None and other[0] != j:
                y = list(x)
                y[j] += a
                y[other[0]] += other[1]
                return y
    return None
