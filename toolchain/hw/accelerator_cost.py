"""What the accelerator spends per layer: multiplications, words, cycles, frames per second.

A first-order model of seed 001's accelerator, read from the integer graph alone; each op's
own compute comes from its spec (`cost` in its module of `fixedpoint/ops/`):

- multiplications per image: a direct conv K x K per output word and input channel; a
  Winograd F(2x2, 3x3) conv 16 per 2x2 output tile and input channel (tiles past the edge
  count, the circuit computes them); a fused conv + pool those of the full-size map;
- weight words and bits (the parameters' words x their word length; a Winograd layer stores
  U', 16 words of `u_bits` per kernel), feature-map words in and out;
- cycles: the array has Tcout x Tcin multipliers (`export.tiles`), each doing one product per
  clock, so a layer's compute takes ceil(multiplications / (Tcout x Tcin)) clocks over its
  channel tiles (a partial tile costs a whole one); its memory traffic (weights once,
  feature maps in and out, at the words' byte widths) takes bytes / `bytes_per_cycle` clocks;
  the layer takes the larger of the two (compute and transfers overlap, as the paper's
  double buffers let them);
- frames per second = clock / the sum of the layers' cycles.

Pools, upsampling and routes are counted as memory traffic only. The model leaves out the
processor side (decode, NMS) and the DDR controller's latency, so it bounds what the fabric
can reach; seed 001 measured 1.07 FPS (YOLOv3-tiny) and 2.11 (TYDET) at 150 MHz on its ZYNQ.
"""

from __future__ import annotations

import math

from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import spec


def _bytes(bits: int) -> int:
    return next(n for n in (1, 2, 4, 8) if bits <= 8 * n)


def _words(shape) -> int:
    return math.prod(int(s) for s in shape)


def layer_costs(graph: IntegerGraph, tiles: tuple[int, int], bytes_per_cycle: float) -> list[dict]:
    """One row per op the accelerator runs as a layer (its spec's `cost`; requantize aligns and
    activations are folded into the layer they belong to)."""
    rows = []
    for op in graph.ops:
        cost = spec(op.kind).cost(graph, op, tiles)
        if cost is None:
            continue
        out = graph.tensors[op.output]
        row = {"op": op.name, "kind": op.kind, "output": list(out.shape),
               "in_words": sum(_words(graph.tensors[n].shape) for n in op.inputs), "out_words": _words(out.shape)}
        traffic = sum(_words(graph.tensors[n].shape) * _bytes(graph.tensors[n].format.bits) for n in op.inputs)
        if cost.computes:
            traffic += cost.weight_words * _bytes(cost.word_bits)
            row |= {"form": cost.form, "multiplications": cost.multiplications,
                    "direct_multiplications": cost.direct_multiplications,
                    "weight_words": cost.weight_words, "weight_bits": cost.weight_words * cost.word_bits,
                    "compute_cycles": cost.compute_cycles}
        # the layer's map leaves after its activation, in the activation's format
        stored = next((o.output for o in graph.ops if o.inputs == [op.output] and spec(o.kind).activation),
                      op.output)
        traffic += _words(out.shape) * _bytes(graph.tensors[stored].format.bits)
        row["memory_cycles"] = math.ceil(traffic / bytes_per_cycle)
        row["cycles"] = max(cost.compute_cycles, row["memory_cycles"])
        rows.append(row)
    return rows


def summary(rows: list[dict], clock_mhz: float) -> dict:
    convs = [r for r in rows if "multiplications" in r]
    cycles = sum(r["cycles"] for r in rows)
    return {"multiplications": sum(r["multiplications"] for r in convs),
            "direct_multiplications": sum(r["direct_multiplications"] for r in convs),
            "weight_words": sum(r["weight_words"] for r in convs), "weight_bits": sum(r["weight_bits"] for r in convs),
            "feature_map_words": sum(r["out_words"] for r in rows), "cycles": cycles, "clock_mhz": clock_mhz,
            "fps": clock_mhz * 1e6 / cycles if cycles else None,
            "winograd_saving": (sum(r["direct_multiplications"] for r in convs) /
                                max(1, sum(r["multiplications"] for r in convs)))}


def table(rows: list[dict], total: dict) -> list[str]:
    """The rows as text lines, for the CLI."""
    lines = [f"  {'layer':>14} {'form':>15} {'mult':>12} {'direct':>12} {'weight bits':>12} {'fmap out':>10} "
             f"{'cycles':>10}"]
    for r in rows:
        if "multiplications" not in r:
            continue
        lines.append(f"  {r['op']:>14} {r['form']:>15} {r['multiplications']:>12,} {r['direct_multiplications']:>12,} "
                     f"{r['weight_bits']:>12,} {r['out_words']:>10,} {r['cycles']:>10,}")
    lines.append(f"  {'all layers':>14} {'':>15} {total['multiplications']:>12,} {total['direct_multiplications']:>12,} "
                 f"{total['weight_bits']:>12,} {total['feature_map_words']:>10,} {total['cycles']:>10,}  "
                 f"-> {total['fps']:.1f} FPS at {total['clock_mhz']:g} MHz")
    return lines
