"""The arithmetic contract: everything a hardware engineer needs to build the core from the files.

`arithmetic(graph)` turns an integer graph into the manifest's `arithmetic` section, where no
rule is left to the reader: every tensor and parameter with its full format (bits, exponent,
signedness, rounding, overflow, range), and every op with each attribute its arithmetic
needs, resolved to integers: the right shift of a requantize and its rounding, the shift
that aligns a bias to its accumulator and that shift's rounding, whether an accumulator can
overflow at all (a bound over every input), the order of the MAC steps, the offset's
semantics, the LUT's addressing and the max circuit's tie rule. `ROUNDING_RULES` and
`OVERFLOW_RULES` spell out each mode as integer operations; the C header and the VHDL package
carry the same constants (`source_headers`).

The CNN's ops (`fixedpoint.cnn_ops`) are described the same way: a conv2d's weight shape,
stride, pad (zeros outside the image), bias alignment, product and accumulator, whose exact
sum saturates or wraps once, when it is written (a wide register, not dense's per-step MACs),
with the bound that says whether it can overflow at all; a leaky's multiplier and shift and
the requantize after it; a maxpool's window (padded positions never win); an upsample's
stride; a concat's inputs in channel order. Each CNN op lists all its inputs under "inputs"
(a list of tensor names; dense's "inputs" is its input count, kept as it was).

The rules are the ones `fixedpoint.format` and `fixedpoint.engine` implement; a test rebuilds
the datapath from this section and the ROM files alone and matches the engine word for word.
"""

from __future__ import annotations

import re

from toolchain.fixedpoint import cnn_ops, conv_pool, engine, winograd
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op

ROUNDING_RULES = {
    "floor": "y = x >> s (arithmetic shift right: toward minus infinity)",
    "half_up": "y = (x + 2^(s-1)) >> s (add half a step, then shift: ties go up)",
    "half_even": "y = x >> s, plus 1 when the dropped bits are above half, or exactly half and x >> s is odd",
    "toward_zero": "y = sign(x) * (|x| >> s) (drop the bits of the magnitude)",
}
OVERFLOW_RULES = {
    "saturate": "a value below the format's min becomes min, above its max becomes max",
    "wrap": "keep the low `bits` bits (two's complement wrap-around)",
}
ROUNDING_CODES = {name: code for code, name in enumerate(ROUNDING_RULES)}   # C / VHDL constants
OVERFLOW_CODES = {name: code for code, name in enumerate(OVERFLOW_RULES)}


def full_format(fmt: Fixed) -> dict:
    return {"bits": fmt.bits, "exp": fmt.exp, "signed": fmt.signed, "rounding": fmt.rounding,
            "overflow": fmt.overflow, "min": fmt.min_int, "max": fmt.max_int, "step": f"2^{-fmt.exp}",
            "text": str(fmt)}


def bias_alignment(bias: Fixed, acc: Fixed) -> dict:
    """How a bias word is pre-loaded into its accumulator: shifted to the accumulator's step."""
    shift = bias.exp - acc.exp                     # > 0: the bias has more fraction bits, shift right
    if shift > 0:
        return {"direction": "right", "shift": shift, "rounding": acc.rounding, "overflow": acc.overflow,
                "rule": f"preload = {acc.overflow}(round_{acc.rounding}(bias >> {shift}))"}
    if shift < 0:
        return {"direction": "left", "shift": -shift, "rounding": "exact", "overflow": acc.overflow,
                "rule": f"preload = {acc.overflow}(bias << {-shift})"}
    return {"direction": "none", "shift": 0, "rounding": "exact", "overflow": acc.overflow,
            "rule": f"preload = {acc.overflow}(bias)"}


def _dense(graph: IntegerGraph, op: Op) -> dict:
    x, acc = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    n_in, n_out = weight.words.shape
    preload = acc.requantize(bias.words, bias.format.exp)[0]
    bound = engine.partial_sum_bound(engine.largest_word(x), weight.words, preload)
    overflow_possible = bound > min(-acc.min_int, acc.max_int)
    return {
        "weight": op.params["weight"], "bias": op.params["bias"], "inputs": n_in, "outputs": n_out,
        "weight_index": f"{op.params['weight']}[i][j] multiplies input i into output j",
        "product": {"bits": x.bits + weight.format.bits, "exp": x.exp + weight.format.exp,
                    "rule": "input word x signed integer product with the weight word, exact"},
        "bias_alignment": bias_alignment(bias.format, acc),
        "mac_order": (f"each of the {n_out} MACs is pre-loaded with its aligned bias, then adds input 0's product, "
                      f"input 1's, ... input {n_in - 1}'s, one input per clock"),
        "accumulator": {"exp_rule": f"exp = {op.inputs[0]}.exp + {op.params['weight']}.exp = {acc.exp}",
                        "overflow": acc.overflow,
                        "when": ("after every step (saturate: the running sum is clamped each clock)"
                                 if acc.overflow == "saturate" else "modulo 2^bits at every step"),
                        "partial_sum_bound": bound, "can_overflow": overflow_possible},
    }


def _requantize(graph: IntegerGraph, op: Op) -> dict:
    source, target = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    shift = source.exp - target.exp
    return {"shift": abs(shift), "direction": "right" if shift > 0 else "left" if shift < 0 else "none",
            "rounding": target.rounding if shift > 0 else "exact", "overflow": target.overflow,
            "rule": (f"{op.output} = {target.overflow}_{target.bits}(round_{target.rounding}({op.inputs[0]} >> {shift}))"
                     if shift > 0 else f"{op.output} = {target.overflow}_{target.bits}({op.inputs[0]} << {-shift})")}


def _offset(graph: IntegerGraph, op: Op) -> dict:
    source, target = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    offset = op.attrs["offset"]
    top_bit = (not source.signed and target.signed and source.bits == target.bits
               and offset == 1 << (source.bits - 1))
    return {"offset": offset, "overflow": target.overflow,
            "rule": (f"{op.output} = {op.inputs[0]} - {offset}, an integer subtraction (the value changes, not "
                     "only its label)" + (f"; for {source.bits}-bit words the same as inverting the top bit and "
                                          "reading the pattern as two's complement" if top_bit else ""))}


def _lut(graph: IntegerGraph, op: Op) -> dict:
    address = graph.tensors[op.inputs[0]].format
    table = op.params["table"]
    depth = 1 << address.bits
    rule = (f"{table}[pattern], pattern = the {address.bits}-bit two's complement pattern of the address word: "
            f"words 0..{address.max_int} read entries 0..{address.max_int}, words {address.min_int}..-1 read "
            f"entries {address.max_int + 1}..{depth - 1}") if address.signed else f"{table}[address]"
    return {"table": table, "depth": depth, "addressing": rule, **({"function": op.attrs["function"]}
                                                                   if "function" in op.attrs else {})}


def _argmax(graph: IntegerGraph, op: Op) -> dict:
    n = graph.tensors[op.inputs[0]].shape[-1]
    ties = op.attrs.get("ties", "first")
    return {"ties": ties, "order": f"outputs 0..{n - 1}",
            "rule": ("the running maximum starts at output 0 and is replaced only by a strictly greater output, "
                     "so of equal maxima the lowest index wins") if ties == "first" else
                    "the running maximum is replaced by a greater or equal output: the highest index wins"}


# -- the CNN's ops (toolchain/fixedpoint/cnn_ops.py states their integer semantics) ---------------

def _window(op: Op, k: int) -> dict:
    """Stride, pad and the output-size rule shared by conv2d and maxpool."""
    stride, pad = int(op.attrs["stride"]), [int(p) for p in op.attrs.get("pad", [0, 0, 0, 0])]
    return {"stride": stride, "pad": pad,
            "pad_order": "[top, left, bottom, right]",
            "output_size": f"Hout = (H + {pad[0]} + {pad[2]} - {k}) // {stride} + 1, "
                           f"Wout = (W + {pad[1]} + {pad[3]} - {k}) // {stride} + 1",
            "position": (f"output (oy, ox) reads input row oy*{stride} - {pad[0]} + ky, "
                         f"column ox*{stride} - {pad[1]} + kx")}


def _conv2d(graph: IntegerGraph, op: Op) -> dict:
    x, acc = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    cout, cin, k, _ = weight.words.shape
    bound = cnn_ops.conv_bound(x, weight, bias, acc)[2]
    w = op.params["weight"]
    return {
        "inputs": list(op.inputs), "weight": w, "bias": op.params["bias"],
        "weight_shape": [int(cout), int(cin), int(k), int(k)], "in_channels": int(cin), "out_channels": int(cout),
        "kernel": int(k), "weight_index": f"{w}[co][ci][ky][kx] multiplies input channel ci into output channel co",
        **_window(op, int(k)), "padding": "positions outside the image are 0",
        "product": {"bits": x.bits + weight.format.bits, "exp": x.exp + weight.format.exp,
                    "rule": "input word x signed integer product with the weight word, exact"},
        "bias_alignment": bias_alignment(bias.format, acc),
        "sum": (f"s[co, oy, ox] = preload[co] + the sum over ci < {cin}, ky < {k}, kx < {k} of "
                f"x[ci, row, column] * {w}[co][ci][ky][kx], exact (in any order)"),
        "accumulator": {"exp_rule": f"exp = {op.inputs[0]}.exp + {w}.exp = {acc.exp}", "overflow": acc.overflow,
                        "when": ("once, when the exact sum is written out: the accumulator is a wide register, "
                                 "no step saturates or wraps (unlike dense's serial MACs)"),
                        "partial_sum_bound": bound, "can_overflow": bound > min(-acc.min_int, acc.max_int)},
        "algorithm": op.attrs.get("algorithm", "direct"),
        **({"winograd": _winograd(op, acc)} if op.attrs.get("algorithm") == "winograd" else {}),
    }


def _winograd(op: Op, acc: Fixed) -> dict:
    """How the F(2x2, 3x3) form computes the same sums (fixedpoint/winograd.py)."""
    return {"G'": winograd.G2.tolist(), "B^T": winograd.BT.tolist(), "A^T": winograd.AT.tolist(),
            "u_bits": op.attrs["u_bits"], "v_bits": op.attrs["v_bits"], "m_bits": op.attrs["m_bits"],
            "overflow": acc.overflow,
            "rule": ("per 2x2 output tile at (2ty, 2tx) and input channel ci: d = the 4x4 input tile from row "
                     "2ty - top, column 2tx - left (0 outside the image); V = B^T d B (v_bits); U' = G' g G'^T "
                     "(u_bits, 4 x the textbook U); M = the sum over ci of U'[co, ci] * V elementwise (m_bits); "
                     "Y' = A^T M A = 4 x the direct sum; s = preload + (Y' >> 2), exact; V and M saturate or wrap "
                     "into their word lengths as the accumulator does")}


def _leaky(graph: IntegerGraph, op: Op) -> dict:
    x, y = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    m, s = int(op.attrs["multiplier"]), int(op.attrs["shift"])
    shift = x.exp + s - y.exp                      # > 0: t has more fraction bits than y, shift right
    xn = op.inputs[0]
    scale = (f"t = {xn} << {s} where {xn} >= 0, {xn} * {m} where {xn} < 0; "
             f"y = requantize(t) from exp {xn}.exp + {s} = {x.exp + s}: ")
    return {"inputs": list(op.inputs), "multiplier": m, "shift": s, "slope": m / 2 ** s, "slope_text": f"{m} / 2^{s}",
            "output_shift": abs(shift), "direction": "right" if shift > 0 else "left" if shift < 0 else "none",
            "rounding": y.rounding if shift > 0 else "exact", "overflow": y.overflow,
            "rule": scale + (f"{op.output} = {y.overflow}_{y.bits}(round_{y.rounding}(t >> {shift}))" if shift > 0
                             else f"{op.output} = {y.overflow}_{y.bits}(t << {-shift})")}


def _maxpool(graph: IntegerGraph, op: Op) -> dict:
    size = int(op.attrs["size"])
    return {"inputs": list(op.inputs), "size": size, **_window(op, size),
            "padding": ("padded positions are ignored (never win): the max is over the window's positions "
                        "inside the image"),
            "rule": f"{op.output}[c, oy, ox] = the largest {op.inputs[0]} word of the window; "
                    "the output format is the input's, no word changes"}


def _upsample(graph: IntegerGraph, op: Op) -> dict:
    stride = int(op.attrs["stride"])
    return {"inputs": list(op.inputs), "stride": stride,
            "rule": f"{op.output}[c, oy, ox] = {op.inputs[0]}[c, oy // {stride}, ox // {stride}] "
                    f"(nearest neighbour: each word repeated {stride} x {stride}; the format is the input's)"}


def _concat(graph: IntegerGraph, op: Op) -> dict:
    channels, first = [], 0
    for name in op.inputs:
        count = int(graph.tensors[name].shape[0])
        channels.append({"input": name, "channels": f"{first}..{first + count - 1}"})
        first += count
    return {"inputs": list(op.inputs), "axis": "channel", "channels": channels,
            "rule": (f"{op.output} = {', '.join(op.inputs)} stacked on the channel axis in this order; every input "
                     "has the output's format (bits, exp, signedness), so no word changes")}


def _conv_pool(graph: IntegerGraph, op: Op) -> dict:
    """The fused conv + leaky + 2x2 max-pool: each part as it is described alone."""
    sub, parts = conv_pool.parts(graph, op)
    return {"inputs": list(op.inputs), "accumulator": op.attrs["accumulator"],
            "parts": [{"name": part.name, "op": part.kind, "input": part.inputs[0], "output": part.output,
                       **DESCRIBE[part.kind](sub, part)} for part in parts],
            "rule": (f"{op.output} = the 2x2 max-pool of leaky of the conv, computed as one op: the activation on "
                     "each accumulator word, then the largest of each 2x2 output tile; the full-size maps "
                     f"({parts[0].output}, {parts[1].output}) are never stored")}


def _interval_votes(graph: IntegerGraph, op: Op) -> dict:
    low = graph.param(op, "low")
    classes, features = low.words.shape
    wrap = list(op.attrs.get("wrap", []))
    return {"low": op.params["low"], "high": op.params["high"], "classes": int(classes), "features": int(features),
            "wrap": wrap, "table_index": f"{op.params['low']}[c][f], {op.params['high']}[c][f]: class c, feature f",
            "rule": (f"{op.output}[c] = the number of features f with low[c][f] <= {op.inputs[0]}[f] <= high[c][f]; for "
                     f"the wrapping features {wrap}, an interval with low > high holds x >= low or x <= high")}


def _argmin(graph: IntegerGraph, op: Op) -> dict:
    n = graph.tensors[op.inputs[0]].shape[-1]
    return {"ties": "first", "order": f"outputs 0..{n - 1}",
            "rule": ("the running minimum starts at output 0 and is replaced only by a strictly smaller output, "
                     "so of equal minima the lowest index wins")}


def _interval_distance(graph: IntegerGraph, op: Op) -> dict:
    low = graph.param(op, "low")
    classes, features = low.words.shape
    wrap, period, x = list(op.attrs.get("wrap", [])), op.attrs.get("period"), op.inputs[0]
    return {"low": op.params["low"], "high": op.params["high"], "weight": op.params["weight"],
            "rank": op.params["rank"], "classes": int(classes), "features": int(features), "wrap": wrap,
            "period": period,
            "table_index": (f"{op.params['low']}[c][f], {op.params['high']}[c][f], {op.params['weight']}[c][f]: "
                            f"class c, feature f; {op.params['rank']}[c]: class c"),
            "rule": (f"out[c][f] = 0 when low[c][f] <= {x}[f] <= high[c][f], else max(low[c][f] - {x}[f], {x}[f] - "
                     f"high[c][f]); for the wrapping features {wrap} (period {period}): 0 when inside (an interval "
                     f"with low > high holds x >= low or x <= high), else min((low - x) mod {period}, (x - high) mod "
                     f"{period}); {op.output}[c] = (sum_f out[c][f] * weight[c][f]) * {classes} + rank[c], exact "
                     f"(the output's width holds the largest sum); then argmin")}


DESCRIBE = {"dense": _dense, "requantize": _requantize, "offset": _offset, "lut": _lut, "argmax": _argmax,
            "argmin": _argmin, "interval_distance": _interval_distance,
            "conv2d": _conv2d, "leaky": _leaky, "maxpool": _maxpool, "upsample": _upsample, "concat": _concat,
            "conv_pool": _conv_pool, "interval_votes": _interval_votes}


def arithmetic(graph: IntegerGraph) -> dict:
    """The manifest's `arithmetic` section for `graph` (see the module text)."""
    ops = [{"name": op.name, "op": op.kind, "input": op.inputs[0], "output": op.output,
            **DESCRIBE[op.kind](graph, op)} for op in graph.ops]
    section = {
        "words": "a word of a signed format is two's complement; it stands for integer * 2^-exp",
        "roundings": ROUNDING_RULES, "overflows": OVERFLOW_RULES,
        "tensors": {name: {**full_format(t.format), "shape": list(t.shape)} for name, t in graph.tensors.items()},
        "params": {name: {**full_format(p.format), "shape": list(p.words.shape)} for name, p in graph.params.items()},
        "ops": ops,
    }
    for key in ("bus", "cycles", "front_end"):
        if key in graph.meta:
            section[key] = graph.meta[key]
    return section


def constants(graph: IntegerGraph) -> list[tuple[str, int, str]]:
    """(name, value, comment) of every number the arithmetic needs, for the C header and the VHDL
    package: the same names in both. Shifts are right shifts; a negative one is a left shift."""
    rows = [(f"ROUNDING_{name.upper()}", code, ROUNDING_RULES[name]) for name, code in ROUNDING_CODES.items()]
    rows += [(f"OVERFLOW_{name.upper()}", code, OVERFLOW_RULES[name]) for name, code in OVERFLOW_CODES.items()]

    def formats(prefix: str, fmt: Fixed):
        return [(f"{prefix}_BITS", fmt.bits, ""), (f"{prefix}_EXP", fmt.exp, "a word w stands for w * 2^-EXP"),
                (f"{prefix}_SIGNED", int(fmt.signed), "1: two's complement"),
                (f"{prefix}_ROUNDING", ROUNDING_CODES[fmt.rounding], fmt.rounding),
                (f"{prefix}_OVERFLOW", OVERFLOW_CODES[fmt.overflow], fmt.overflow),
                (f"{prefix}_MIN", fmt.min_int, ""), (f"{prefix}_MAX", fmt.max_int, "")]

    for name, tensor in graph.tensors.items():
        rows += formats(identifier(name), tensor.format)
    for op, described in zip(graph.ops, arithmetic(graph)["ops"]):
        prefix = f"OP_{identifier(op.name)}"
        if op.kind == "offset":
            rows.append((f"{prefix}_OFFSET", described["offset"], described["rule"]))
        elif op.kind == "requantize":
            signed_shift = described["shift"] * (-1 if described["direction"] == "left" else 1)
            rows.append((f"{prefix}_SHIFT", signed_shift, described["rule"]))
        elif op.kind == "dense":
            alignment = described["bias_alignment"]
            rows += [(f"{prefix}_INPUTS", described["inputs"], ""), (f"{prefix}_OUTPUTS", described["outputs"], ""),
                     (f"{prefix}_BIAS_SHIFT", alignment["shift"] * (-1 if alignment["direction"] == "left" else 1),
                      alignment["rule"]),
                     (f"{prefix}_CAN_OVERFLOW", int(described["accumulator"]["can_overflow"]),
                      f"no partial sum exceeds {described['accumulator']['partial_sum_bound']} in size")]
        elif op.kind == "lut":
            rows.append((f"{prefix}_DEPTH", described["depth"], described["addressing"]))
        elif op.kind == "argmax":
            rows.append((f"{prefix}_TIES_FIRST", int(described["ties"] == "first"), described["rule"]))
        elif op.kind == "argmin":
            rows.append((f"{prefix}_TIES_FIRST", 1, described["rule"]))
        elif op.kind == "interval_distance":
            rows += [(f"{prefix}_CLASSES", described["classes"], ""), (f"{prefix}_FEATURES", described["features"], ""),
                     (f"{prefix}_WRAP_MASK", sum(1 << i for i in described["wrap"]),
                      "bit f set: feature f is an angle (distance around the period)"),
                     (f"{prefix}_PERIOD", described["period"] or 0, "the angle features' period")]
        elif op.kind == "interval_votes":
            rows += [(f"{prefix}_CLASSES", described["classes"], ""), (f"{prefix}_FEATURES", described["features"], ""),
                     (f"{prefix}_WRAP_MASK", sum(1 << i for i in described["wrap"]),
                      "bit f set: feature f's interval with low > high runs through 0")]
        elif op.kind == "conv_pool":
            for part in described["parts"]:
                rows += _cnn_rows(f"OP_{identifier(part['name'])}", part["op"], part)
        else:
            rows += _cnn_rows(prefix, op.kind, described)
    bus = graph.meta.get("bus")
    if bus:
        rows += [("BUS_WIDTH", bus["input"]["width"], "bits of an input bus word"),
                 ("BUS_CODE_BITS", bus["input"]["code_bits"][0] + 1, "the code sits in bits CODE_BITS-1..0"),
                 ("BUS_WORDS_PER_SAMPLE", bus["input"]["words_per_sample"], bus["input"]["word_order"])]
    for kind, code in graph.meta.get("class_codes", {}).items():
        rows.append((f"CLASS_{identifier(kind)}", code, "the class word that names this kind"))
    settings = graph.meta.get("front_end", {}).get("settings", {})
    for key, value in settings.items():
        values = value if isinstance(value, list) else [value]
        for i, item in enumerate(values):
            if isinstance(item, int) and not isinstance(item, bool):
                suffix = f"_{i}" if isinstance(value, list) else ""
                rows.append((f"FRONT_END_{identifier(key)}{suffix}", item, "front end setting (manifest front_end)"))
    if "cycles" in graph.meta:
        rows.append(("CYCLES_TOTAL", graph.meta["cycles"]["total"], "clocks from word 0 taken to the class out"))
    return rows


def _signed_shift(shift: int, direction: str) -> int:
    return -shift if direction == "left" else shift


def _cnn_rows(prefix: str, kind: str, described: dict) -> list[tuple[str, int, str]]:
    """The constants of a CNN op (concat has none: it moves no word)."""
    rows = []
    if kind == "conv2d":
        alignment = described["bias_alignment"]
        rows += [(f"{prefix}_IN_CHANNELS", described["in_channels"], ""),
                 (f"{prefix}_OUT_CHANNELS", described["out_channels"], ""),
                 (f"{prefix}_KERNEL", described["kernel"], "K of the (Cout, Cin, K, K) weight")]
    if kind == "maxpool":
        rows.append((f"{prefix}_SIZE", described["size"], "the window is SIZE x SIZE"))
    if kind in ("conv2d", "maxpool", "upsample"):
        rows.append((f"{prefix}_STRIDE", described["stride"], ""))
    if kind in ("conv2d", "maxpool"):
        rows += [(f"{prefix}_PAD_{side}", pad, described["padding"])
                 for side, pad in zip(("TOP", "LEFT", "BOTTOM", "RIGHT"), described["pad"])]
    if kind == "conv2d":
        rows += [(f"{prefix}_BIAS_SHIFT", _signed_shift(alignment["shift"], alignment["direction"]), alignment["rule"]),
                 (f"{prefix}_CAN_OVERFLOW", int(described["accumulator"]["can_overflow"]),
                  f"no sum exceeds {described['accumulator']['partial_sum_bound']} in size"),
                 (f"{prefix}_WINOGRAD", int(described["algorithm"] == "winograd"), "1: F(2x2, 3x3), see the manifest")]
        if described["algorithm"] == "winograd":
            rows += [(f"{prefix}_{key.upper()}", described["winograd"][key], f"word length of {what}")
                     for key, what in (("u_bits", "U' = G' g G'^T"), ("v_bits", "V = B^T d B"),
                                       ("m_bits", "M, the channel sum"))]
    if kind == "leaky":
        rows += [(f"{prefix}_MULTIPLIER", described["multiplier"], f"slope {described['slope_text']} for x < 0"),
                 (f"{prefix}_SLOPE_SHIFT", described["shift"], "slope = MULTIPLIER / 2^SLOPE_SHIFT; x >= 0 is "
                                                               "shifted left by it"),
                 (f"{prefix}_SHIFT", _signed_shift(described["output_shift"], described["direction"]),
                  described["rule"])]
    return rows


def identifier(text: str) -> str:
    """An upper-case C and VHDL identifier for a tensor, parameter or op name."""
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").upper()
