"""The detector's accelerator as HLS C++ in the export: the layer table that drives one source.

The accelerator runs a Darknet graph layer by layer (seed 001's Algorithm 1): a conv with its
activation (and, fused, its 2x2 max-pool), a max-pool, an upsample, a route. `layers(graph)`
groups the integer graph's ops into those layers; the ops inside one layer never store their
tensors (a conv's accumulator, a route's aligned sources). Each layer is one row of the table
`hls_layers.h`, which the one C++ source walks (`hls_accelerator.cpp`: no function is made
per layer). Each op's C++ form is a file beside its module in `fixedpoint/ops/` (`conv2d.cpp`,
`leaky.cpp`, ...), its `OpSpec.hls`; they are put together here in `HLS_ORDER`.

The table's arithmetic comes from the exported C header: every shift, rounding, overflow and
word length is written as the header's #define (checked equal to the value here), so the header
and the source cannot disagree; the geometry and the addresses are numbers, each field named:
    fmaps   one word memory of FMAP_BITS words: the image, then every stored map in the order
            the table writes them (offsets in words, C, H, W order)
    blob    weights.bin as exported (offsets in bytes, the manifest's blob index): weights in
            Tcout x Tcin tiles [to][ti][co][ci][ky][kx], a Winograd layer's U' likewise with
            4 x 4 in place of K x K
Files written (`write`): hls_accelerator.h, hls_accelerator.cpp, hls_layers.h, hls_testbench.cpp,
Makefile, CMakeLists.txt, and hls_layer_vectors.mem (`layer_vectors`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import numpy as np

from toolchain import artifacts
from toolchain.export import contract, memory_files, templates
from toolchain.export.source_headers import file_stem
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import conv_pool, leaky, spec
from toolchain.fixedpoint.ops.conv_pool import parts
from toolchain.fixedpoint.ops.spec import identifier

# the ops' C++ forms, in the order a definition comes before its use
HLS_ORDER = ("requantize", "leaky", "maxpool", "upsample", "concat", "conv_pool", "conv2d")
ROUTE_INPUTS = 4                       # a route of more sources is refused
KINDS = {"conv": "LAYER_CONV", "pool": "LAYER_MAXPOOL", "upsample": "LAYER_UPSAMPLE", "route": "LAYER_CONCAT"}


@dataclass(frozen=True)
class Layer:
    """One row of the table: the ops it runs, the stored tensors it reads and the one it writes."""
    name: str
    role: str                  # conv, pool, upsample, route (the first op's `OpSpec.layer`)
    ops: tuple
    inputs: tuple
    output: str


def op_source(kind: str) -> str:
    """The C++ form of an op kind (its `OpSpec.hls` file beside its module)."""
    return resources.files("toolchain.fixedpoint.ops").joinpath(spec(kind).hls).read_text(encoding="utf-8")


def layers(graph: IntegerGraph) -> list[Layer]:
    """The graph's ops grouped into the accelerator's layers, in order: each op whose spec names a
    `layer` starts one, a conv taking the activation that reads it, a route the alignments
    (activations no layer took) before it; a ValueError for an op the accelerator has no place for."""
    readers: dict[str, list] = {}
    for op in graph.ops:
        for name in op.inputs:
            readers.setdefault(name, []).append(op)
    producer = {op.output: op for op in graph.ops}
    grouped, taken, stored = [], set(), set(graph.inputs)
    for op in graph.ops:
        if op.name in taken:
            continue
        role = spec(op.kind).layer
        after = readers.get(op.output, [])
        if role is None:
            if spec(op.kind).activation and after and op.output not in graph.outputs and \
                    all(spec(r.kind).layer == "route" for r in after):
                continue               # a route's alignment: the route's row runs it
            raise ValueError(f"op {op.name} ({op.kind}): the accelerator has no layer for it")
        if role == "conv" and op.kind != conv_pool.KIND:
            if len(after) != 1 or not spec(after[0].kind).activation or op.output in graph.outputs:
                raise ValueError(f"op {op.name}: the accelerator writes a conv through one activation")
            layer = Layer(op.name, role, (op, after[0]), (op.inputs[0],), after[0].output)
            taken.add(after[0].name)
        elif role == "route":
            if len(op.inputs) > ROUTE_INPUTS:
                raise ValueError(f"op {op.name}: a route of {len(op.inputs)} sources (the accelerator takes "
                                 f"{ROUTE_INPUTS})")
            aligns = tuple(producer[name] for name in op.inputs if name not in stored)
            sources = tuple(name if name in stored else producer[name].inputs[0] for name in op.inputs)
            layer = Layer(op.name, role, aligns + (op,), sources, op.output)
        else:
            layer = Layer(op.name, role, (op,), (op.inputs[0],), op.output)
        stored.add(layer.output)
        grouped.append(layer)
    return grouped


WEIGHT_ORDER = ("[to][ti][co][ci][ky][kx]: output-channel tile to, input-channel tile ti, then the Tcout x Tcin "
                "block of K x K kernels, kx fastest (a Winograd layer's U' likewise, 4 x 4 words per kernel)")


def with_contract(graph: IntegerGraph, tiles, pixel_tiles) -> IntegerGraph:
    """The graph with the manifest's `accelerator` statement: the tiles and their nesting, the
    layers and the ops each runs, the parameter each conv reads its weight stream from."""
    rows = []
    for layer in layers(graph):
        row = {"name": layer.name, "kind": layer.role, "ops": [op.name for op in layer.ops],
               "inputs": list(layer.inputs), "output": layer.output}
        if layer.role == "conv":
            attrs, op = _conv_attrs(layer)
            algorithm = attrs.get("algorithm", "direct")
            row |= {"algorithm": algorithm, "fused_pool": op.kind == conv_pool.KIND,
                    "weight_stream": op.params["transformed" if algorithm == "winograd" else "weight"],
                    "bias": op.params["bias"]}
        rows.append(row)
    accelerator = {
        "weight_tiles": [int(t) for t in tiles], "pixel_tiles": [int(t) for t in pixel_tiles],
        "weight_order": WEIGHT_ORDER,
        "feature_maps": ("one memory of words: the image, then each layer's stored map in table order, each (C, H, "
                         "W); the tensors inside a layer (a conv's accumulator and activation before a fused "
                         "pool, a route's aligned sources) are never stored"),
        "layers": rows,
        "source": ("hls_accelerator.cpp runs the rows of hls_layers.h in order; the C simulation test bench "
                   "hls_testbench.cpp runs it on vectors_in.mem and hls_layer_vectors.mem (make check)"),
    }
    return IntegerGraph(graph.inputs, graph.outputs, graph.tensors, graph.params, graph.ops,
                        {**graph.meta, "accelerator": accelerator})


def layer_graph(graph: IntegerGraph, layer: Layer) -> IntegerGraph:
    """One layer as a graph of its own: its inputs, its ops, its output."""
    names = set(layer.inputs) | {layer.output} | {op.output for op in layer.ops}
    params = {p for op in layer.ops for p in op.params.values()}
    return IntegerGraph(list(layer.inputs), [layer.output], {n: graph.tensors[n] for n in names},
                        {p: graph.params[p] for p in params}, list(layer.ops), {})


def fmap_offsets(graph: IntegerGraph, rows: list[Layer]) -> tuple[dict[str, int], int]:
    """Each stored map's first word in the feature-map memory, and the memory's size in words."""
    offsets, total = {}, 0
    for name in [graph.inputs[0]] + [layer.output for layer in rows]:
        offsets[name] = total
        shape = graph.tensors[name].shape
        total += int(shape[0]) * int(shape[1]) * int(shape[2])
    return offsets, total


class _Row:
    """The fields of one layer_t, each a number or the name of the header's #define that holds it
    (a name the header lacks is refused: the compiler would say so only later)."""

    def __init__(self, defines: dict[str, int]):
        self.defines, self.fields = defines, {}

    def put(self, field: str, value: int | str) -> None:
        self.fields[field] = value

    def name(self, field: str, define: str) -> None:
        if define not in self.defines:
            raise ValueError(f"the header has no {define} for the table's {field}")
        self.fields[field] = define


def _geometry(row: _Row, graph, offsets, layer: Layer):
    x, y = graph.tensors[layer.inputs[0]], graph.tensors[layer.output]
    row.put("in_offset", offsets[layer.inputs[0]])
    for key, value in zip(("in_channels", "in_height", "in_width"), x.shape):
        row.put(key, int(value))
    row.put("out_offset", offsets[layer.output])
    for key, value in zip(("out_channels", "out_height", "out_width"), y.shape):
        row.put(key, int(value))
    t = identifier(layer.output)
    for key in ("bits", "signed", "rounding", "overflow"):
        row.name(f"out_{key}", f"{t}_{key.upper()}")


def _conv(row: _Row, graph, layer: Layer, blob: dict):
    sub, (conv, act) = _conv_parts(graph, layer)      # a fused op's constants are its parts', by their names
    row.put("pool", int(layer.ops[0].kind == conv_pool.KIND))
    prefix, act_prefix = f"OP_{identifier(conv.name)}", f"OP_{identifier(act.name)}"
    for key in ("kernel", "stride", "pad_top", "pad_left", "pad_bottom", "pad_right"):
        row.name(key, f"{prefix}_{key.upper()}")
    _, height, width = sub.tensors[conv.output].shape
    row.put("conv_height", int(height))
    row.put("conv_width", int(width))
    winograd = conv.attrs.get("algorithm", "direct") == "winograd"
    weight = blob[conv.params["transformed" if winograd else "weight"]]
    bias = blob[conv.params["bias"]]
    row.put("weight_offset", weight["offset"])
    row.put("weight_bytes", weight["word_bytes"])
    row.put("weight_signed", int(weight["signed"]))
    row.put("bias_offset", bias["offset"])
    row.put("bias_bytes", bias["word_bytes"])
    row.put("bias_signed", int(bias["signed"]))
    for field, key in (("bias_shift", "BIAS_SHIFT"), ("bias_rounding", "PRELOAD_ROUNDING"),
                       ("acc_bits", "PRELOAD_BITS"), ("acc_overflow", "ACC_OVERFLOW"), ("winograd", "WINOGRAD")):
        row.name(field, f"{prefix}_{key}")
    for key in ("u_bits", "v_bits", "m_bits"):
        if winograd:
            row.name(key, f"{prefix}_{key.upper()}")
        else:
            row.put(key, 0)
    if act.kind == leaky.KIND:
        row.put("activation", "ACTIVATION_LEAKY")
        row.name("leaky_multiplier", f"{act_prefix}_MULTIPLIER")
        row.name("leaky_shift", f"{act_prefix}_SLOPE_SHIFT")
    else:
        row.put("activation", "ACTIVATION_LINEAR")
        row.put("leaky_multiplier", 0)
        row.put("leaky_shift", 0)
    row.name("out_shift", f"{act_prefix}_SHIFT")


def table(graph: IntegerGraph, blob_index: list[dict]) -> tuple[list[Layer], list[dict], dict[str, int], int]:
    """The layers, each one's layer_t fields (in the struct's order), the maps' offsets and the
    feature-map memory's size."""
    rows = layers(graph)
    offsets, total = fmap_offsets(graph, rows)
    defines = {name: value for name, value, _ in contract.constants(graph)}
    blob = {entry["name"]: entry for entry in blob_index}
    tables = []
    for layer in rows:
        row = _Row(defines)
        row.put("kind", KINDS[layer.role])
        _geometry(row, graph, offsets, layer)
        if layer.role == "conv":
            _conv(row, graph, layer, blob)
        op = layer.ops[-1]
        prefix = f"OP_{identifier(op.name)}"
        if layer.role == "pool":
            for key in ("size", "stride", "pad_top", "pad_left"):
                row.name(f"pool_{key}", f"{prefix}_{key.upper()}")
        if layer.role == "upsample":
            row.name("up_stride", f"{prefix}_STRIDE")
        route = {"offset": [0] * ROUTE_INPUTS, "channels": [0] * ROUTE_INPUTS, "align": [0] * ROUTE_INPUTS,
                 "shift": [0] * ROUTE_INPUTS}
        if layer.role == "route":
            row.put("route_inputs", len(layer.inputs))
            aligns = {o.output: o for o in layer.ops[:-1]}
            for k, (source, aligned) in enumerate(zip(layer.inputs, op.inputs)):
                route["offset"][k] = offsets[source]
                route["channels"][k] = int(graph.tensors[source].shape[0])
                if aligned in aligns:
                    route["align"][k] = 1
                    define = f"OP_{identifier(aligns[aligned].name)}_SHIFT"
                    if define not in defines:
                        raise ValueError(f"the header has no {define} for {layer.name}'s alignment")
                    route["shift"][k] = define
        fields = {**row.fields}
        tables.append({"layer": layer, "fields": fields, "route": route})
    return rows, tables, offsets, total


# the layer_t fields in the struct's order (hls_accelerator.h), with what a row without them holds
FIELDS = ("kind", "in_offset", "in_channels", "in_height", "in_width", "out_offset", "out_channels", "out_height",
          "out_width", "out_bits", "out_signed", "out_rounding", "out_overflow", "kernel", "stride", "pad_top",
          "pad_left", "pad_bottom", "pad_right", "conv_height", "conv_width", "weight_offset", "weight_bytes",
          "weight_signed", "bias_offset", "bias_bytes", "bias_signed", "bias_shift", "bias_rounding", "acc_bits",
          "acc_overflow", "winograd", "u_bits", "v_bits", "m_bits", "activation", "leaky_multiplier",
          "leaky_shift", "out_shift", "pool", "pool_size", "pool_stride", "pool_pad_top", "pool_pad_left",
          "up_stride", "route_inputs")


def _row_text(entry: dict) -> str:
    layer, fields, route = entry["layer"], entry["fields"], entry["route"]
    lines = [f"    {{   /* {layer.name}: {' + '.join(op.kind for op in layer.ops)}, "
             f"{', '.join(layer.inputs)} -> {layer.output} */"]
    for name in FIELDS:
        value = fields.get(name, 0)
        lines.append(f"        /* {name} */ {value if not isinstance(value, int) or value >= 0 else f'({value})'},")
    for key in ("offset", "channels", "align", "shift"):
        values = ", ".join(str(v) for v in route[key])
        lines.append(f"        /* route_{key} */ {{{values}}},")
    lines[-1] = lines[-1].rstrip(",")
    lines.append("    },")
    return "\n".join(lines)


def _conv_attrs(layer: Layer) -> tuple[dict, object]:
    op = layer.ops[0]
    return (op.attrs["conv"] if op.kind == conv_pool.KIND else op.attrs), op


def _conv_parts(graph: IntegerGraph, layer: Layer) -> tuple[IntegerGraph, tuple]:
    """A conv layer's graph and (conv2d, activation) ops: a fused op's parts, or the layer's own."""
    if layer.ops[0].kind == conv_pool.KIND:
        sub, ops = parts(graph, layer.ops[0])
        return sub, tuple(ops[:2])
    return graph, tuple(layer.ops)


def sizes(graph: IntegerGraph, rows: list[Layer], tiles, pixel_tiles) -> dict[str, int]:
    """The buffers' bounds: tiles from the recipe, the largest kernel, stride, map and channel count."""
    kernel, stride, winograd, pools = 1, 1, False, []
    for layer in rows:
        if layer.role == "conv":
            attrs, op = _conv_attrs(layer)
            kernel = max(kernel, int(graph.params[op.params["weight"]].words.shape[2]))
            stride = max(stride, int(attrs["stride"]))
            winograd |= attrs.get("algorithm", "direct") == "winograd"
        elif layer.role == "pool":
            pools.append(int(layer.ops[0].attrs["size"]))
    shapes = [graph.tensors[n].shape for n in graph.tensors]
    stored = [graph.tensors[n] for n in [graph.inputs[0]] + [r.output for r in rows]]
    tile_rows, tile_cols = (int(t) for t in pixel_tiles)
    return {"TCOUT": int(tiles[0]), "TCIN": int(tiles[1]), "TILE_ROWS": tile_rows, "TILE_COLS": tile_cols,
            "MAX_KERNEL": kernel, "MAX_STRIDE": stride, "WEIGHT_TAPS": max(kernel, 4 if winograd else 1),
            "INPUT_ROWS": max((tile_rows - 1) * stride + kernel, tile_rows + 2 if winograd else 0),
            "INPUT_COLS": max((tile_cols - 1) * stride + kernel, tile_cols + 2 if winograd else 0),
            "MAX_CHANNELS": max(int(s[0]) for s in shapes), "MAX_HEIGHT": max(int(s[1]) for s in shapes),
            "MAX_WIDTH": max(int(s[2]) for s in shapes), "MAX_POOL": max(pools, default=1),
            "ROUTE_INPUTS": ROUTE_INPUTS, "FMAP_BITS": 16 if max(_word_bits(t.format) for t in stored) <= 16 else 32}


# seed 001's board, the XC7Z020, and what its accelerator used (Table 2)
XC7Z020 = {"dsp": 220, "bram36": 140, "bram_kb": 630}
PAPER = {"dsp": 154, "bram36": 96}
BRAM36_BITS = 36 * 1024


def _dsps(a: int, b: int) -> int:
    """DSP48E1 slices of one a x b-bit signed product (25 x 18 each)."""
    a, b = max(a, b), min(a, b)
    return 1 if a <= 25 and b <= 18 else -(-a // 25) * -(-b // 18)


def estimate(graph: IntegerGraph, tiles, pixel_tiles) -> dict:
    """A first-order estimate of the source's multipliers and on-chip buffers for these tiles
    (the HLS tool's report decides): the Tcout x Tcin product array (each product one DSP48E1
    where its words fit 25 x 18 bits), Tcout leaky multipliers (accumulator x m), and the tile
    buffers in 36 Kb block RAMs (WeightBuffer is partitioned into registers, as the paper's
    temporaries are)."""
    rows = layers(graph)
    bounds = sizes(graph, rows, tiles, pixel_tiles)
    x_bits, w_bits, acc_bits, m_bits, uses_leaky = 1, 1, 1, 0, False
    for layer in rows:
        if layer.role != "conv":
            continue
        attrs, op = _conv_attrs(layer)
        sub, ops = _conv_parts(graph, layer)
        x = graph.tensors[op.inputs[0]].format
        x_bits = max(x_bits, _word_bits(x))
        stored = graph.params[op.params["transformed" if attrs.get("algorithm") == "winograd" else "weight"]]
        w_bits = max(w_bits, stored.format.bits)
        acc_bits = max(acc_bits, sub.tensors[ops[0].output].format.bits)
        m_bits = max(m_bits, int(attrs.get("m_bits", 0)))
        uses_leaky |= ops[1].kind == leaky.KIND
    tco, tci = bounds["TCOUT"], bounds["TCIN"]
    products = tco * tci * _dsps(x_bits, w_bits)
    slopes = tco * _dsps(acc_bits, 8) if uses_leaky else 0
    buffers = {"InputPixelBuffer": tci * bounds["INPUT_ROWS"] * bounds["INPUT_COLS"] * x_bits,
               "OutputBuffer": tco * bounds["TILE_ROWS"] * bounds["TILE_COLS"] * acc_bits}
    if m_bits:
        buffers["WinogradSum"] = tco * (bounds["TILE_ROWS"] // 2) * (bounds["TILE_COLS"] // 2) * 16 * m_bits
    bram36 = sum(-(-bits // BRAM36_BITS) for bits in buffers.values())
    return {"multipliers": tco * tci, "product_bits": [x_bits, w_bits], "dsp": products + slopes,
            "dsp_products": products, "dsp_leaky": slopes, "buffer_bits": buffers,
            "weight_buffer_registers": tco * tci * bounds["WEIGHT_TAPS"] ** 2 * w_bits,
            "bram36": bram36, "bram_kb": round(bram36 * 4.5, 1), "device": dict(XC7Z020), "paper": dict(PAPER)}


def resource_lines(estimate: dict) -> list[str]:
    x, w = estimate["product_bits"]
    device, paper = estimate["device"], estimate["paper"]
    return [f"  HLS estimate: {estimate['multipliers']} products of {x} x {w} bits ({estimate['dsp_products']} DSP48E1) "
            f"+ {estimate['dsp_leaky']} DSP for the leaky slopes = {estimate['dsp']} DSP of the XC7Z020's "
            f"{device['dsp']} (seed 001: {paper['dsp']})",
            f"  HLS estimate: tile buffers {sum(estimate['buffer_bits'].values()):,} bits in {estimate['bram36']} "
            f"BRAM36 ({estimate['bram_kb']} KB) of {device['bram36']} ({device['bram_kb']} KB) (seed 001: "
            f"{paper['bram36']}); WeightBuffer in {estimate['weight_buffer_registers']:,} register bits"]


def _word_bits(fmt) -> int:
    """Bits of a signed word that holds every word of the format."""
    return fmt.bits + (0 if fmt.signed else 1)


def hls_problem(graph: IntegerGraph) -> str | None:
    """Why the source cannot run the graph exactly, or None: a stored map past the 32-bit
    feature-map words (an accumulator is a 64-bit register), or a leaky whose x << s or x * m
    could pass 63 bits; a ValueError where it has no layer for an op."""
    rows = layers(graph)
    for name in [graph.inputs[0]] + [layer.output for layer in rows]:
        if _word_bits(graph.tensors[name].format) > 32:
            return (f"{name} is a map of {graph.tensors[name].format} words (the HLS source stores maps in 32-bit "
                    f"signed words)")
    for layer in rows:
        if layer.role != "conv":
            continue
        sub, ops = _conv_parts(graph, layer)
        act = ops[1]
        if act.kind == leaky.KIND:
            acc = sub.tensors[ops[0].output].format
            widest = acc.bits + max(int(act.attrs["shift"]), int(act.attrs["multiplier"]).bit_length())
            if widest > 62:
                return f"{layer.name}: its leaky's products take {widest} bits (the HLS source computes in 64)"
    return None


def layers_header(graph: IntegerGraph, header: str, blob_index: list[dict], weight_bytes: int, tiles,
                  pixel_tiles, vector_cases: int) -> str:
    """hls_layers.h: the sizes, the maps' offsets, the heads, and the layer table."""
    rows, tables, offsets, total = table(graph, blob_index)
    bounds = sizes(graph, rows, tiles, pixel_tiles)
    only = identifier(header.removesuffix(".h")) + "_CONSTANTS_ONLY"
    image = graph.tensors[graph.inputs[0]]
    lines = ["/* The layer table of the detector's accelerator (generated, do not edit): one row per layer, its",
             " * arithmetic as the exported header's #defines, its geometry and addresses as numbers. */",
             "#ifndef HLS_LAYERS_H", "#define HLS_LAYERS_H", "",
             f"#define {only}   /* the header's #defines, not its weight arrays */",
             f'#include "{header}"', ""]
    comments = {"TCOUT": "output channels of a weight tile (export.tiles)",
                "TCIN": "input channels of a weight tile (export.tiles)",
                "TILE_ROWS": "rows of a pixel tile of a conv's map (export.hls.pixel_tiles)",
                "TILE_COLS": "columns of a pixel tile of a conv's map (export.hls.pixel_tiles)",
                "FMAP_BITS": "bits of a feature-map memory word (16 or 32)"}
    for name, value in bounds.items():
        lines.append(f"#define {name} {value}" + (f"   /* {comments[name]} */" if name in comments else ""))
    heads = list(graph.outputs)
    lines += [f"#define LAYER_COUNT {len(rows)}", f"#define FMAP_WORDS {total}   /* words of the feature-map memory */",
              f"#define WEIGHT_BYTES {weight_bytes}   /* bytes of weights.bin */",
              f"#define FMAP_IMAGE_OFFSET {offsets[graph.inputs[0]]}",
              f"#define IMAGE_WORDS {int(image.shape[0]) * int(image.shape[1]) * int(image.shape[2])}",
              f"#define HEAD_COUNT {len(heads)}",
              f"#define LAYER_VECTOR_CASES {vector_cases}   /* cases in hls_layer_vectors.mem */", "",
              '#include "hls_accelerator.h"', ""]
    for name, offset in offsets.items():
        lines.append(f"#define FMAP_{identifier(name)}_OFFSET {offset}")
    lines += ["", "static const int HEAD_OFFSET[HEAD_COUNT] = {" + ", ".join(str(offsets[h]) for h in heads) + "};",
              "static const int HEAD_WORDS[HEAD_COUNT] = {" + ", ".join(
                  str(int(graph.tensors[h].shape[0]) * int(graph.tensors[h].shape[1]) * int(graph.tensors[h].shape[2]))
                  for h in heads) + "};",
              "static const int HEAD_BITS[HEAD_COUNT] = {" + ", ".join(f"{identifier(h)}_BITS" for h in heads) + "};",
              "static const int HEAD_SIGNED[HEAD_COUNT] = {" + ", ".join(f"{identifier(h)}_SIGNED" for h in heads)
              + "};",
              "static const int HEAD_HEIGHT[HEAD_COUNT] = {" + ", ".join(str(int(graph.tensors[h].shape[1]))
                                                                        for h in heads) + "};",
              "static const int HEAD_WIDTH[HEAD_COUNT] = {" + ", ".join(str(int(graph.tensors[h].shape[2]))
                                                                       for h in heads) + "};",
              "#ifndef __SYNTHESIS__",
              "static const char *const HEAD_NAMES[HEAD_COUNT] = {" + ", ".join(f'"{h}"' for h in heads) + "};",
              "static const char *const LAYER_NAMES[LAYER_COUNT] = {" + ", ".join(f'"{r.name}"' for r in rows) + "};",
              "#endif", "", "static const layer_t LAYERS[LAYER_COUNT] = {"]
    lines += [_row_text(entry) for entry in tables]
    lines += ["};", "", "#endif /* HLS_LAYERS_H */", ""]
    return "\n".join(lines)


def accelerator_source(version: str) -> str:
    sources = "\n".join(op_source(kind) for kind in HLS_ORDER)
    return templates.fill("hls_accelerator.cpp", {"VERSION": version, "OP_SOURCES": sources.rstrip("\n")})


def write(graph: IntegerGraph, folder, header: str, blob_index: list[dict], tiles, pixel_tiles,
          cases: list, version: str, name: str) -> dict[str, str]:
    """Write the HLS source, its test bench and build files, and the layer vectors; return
    {file: what it is} for the manifest."""
    last = max(blob_index, key=lambda entry: entry["offset"])
    weight_bytes = last["offset"] + last["bytes"]
    texts = {
        "hls_accelerator.h": templates.fill("hls_accelerator.h", {}),
        "hls_accelerator.cpp": accelerator_source(version),
        "hls_layers.h": layers_header(graph, header, blob_index, weight_bytes, tiles, pixel_tiles, len(cases)),
        "hls_testbench.cpp": templates.fill("hls_testbench.cpp", {"VERSION": version}),
        "Makefile": templates.fill("hls_Makefile", {"VERSION": version, "HEADER": header}),
        "CMakeLists.txt": templates.fill("hls_CMakeLists.txt", {"VERSION": version, "PROJECT": file_stem(name)}),
    }
    for file, text in texts.items():
        artifacts.write_text(folder / file, text)
    write_vectors(folder / "hls_layer_vectors.mem", cases, sizes(graph, layers(graph), tiles, pixel_tiles)["FMAP_BITS"])
    return {"hls_accelerator.h": "HLS C++: the layer record, the types and the top function's declaration",
            "hls_accelerator.cpp": "HLS C++: the accelerator (seed 001's Algorithm 1), one source for every layer",
            "hls_layers.h": "HLS C++: the layer table, buffer sizes and memory offsets, from the C header",
            "hls_testbench.cpp": "C simulation test bench: the network on the test images, the layer vectors",
            "Makefile": "builds and runs the C simulation (make check; CXX=clang++ for clang)",
            "CMakeLists.txt": "the same with CMake and ctest",
            "hls_layer_vectors.mem": (f"layer vectors, {len(cases)} cases: a layer index, the case's geometry, its "
                                      "input words, its output words, as FMAP_BITS-bit two's complement")}


def write_vectors(path, cases: list, bits: int) -> None:
    """Cases (layer index, [input maps (C, H, W) per source], output map, geometry) as one mem
    file of `bits`-bit words (FMAP_BITS, two's complement): per case the layer index, the
    geometry (input rows and columns, output rows and columns, the conv's map rows and columns,
    0 for other layers), the input words, the output words."""
    words = []
    for index, inputs, output, dims in cases:
        words.append(np.asarray([index, *dims], np.int64))
        words += [np.asarray(x, np.int64).reshape(-1) for x in inputs]
        words.append(np.asarray(output, np.int64).reshape(-1))
    flat = Fixed(bits, 0).to_unsigned(np.concatenate(words) if words else np.zeros(0, np.int64))
    memory_files.write(memory_files.Image("hls_layer_vectors", bits, flat.tolist(),
                                          f"{len(cases)} layer vector cases: index, 6 geometry words, inputs, "
                                          "output"), path, "mem")
