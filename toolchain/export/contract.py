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

Each op's entry is written by the op itself (`describe` in its module of `fixedpoint/ops/`)
and so are its header constants (`constants`): a conv2d's weight shape, stride, pad, bias
alignment, product and accumulator, whose exact sum saturates or wraps once, when it is
written, with the bound that says whether it can overflow at all; a leaky's multiplier and
shift; a maxpool's window; and so on. Each CNN op lists all its inputs under "inputs" (a
list of tensor names; dense's "inputs" is its input count, kept as it was).

The rules are the ones `fixedpoint.format` and `fixedpoint.engine` implement; a test rebuilds
the datapath from this section and the ROM files alone and matches the engine word for word.
"""

from __future__ import annotations

from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import spec
from toolchain.fixedpoint.ops.spec import identifier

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


def arithmetic(graph: IntegerGraph) -> dict:
    """The manifest's `arithmetic` section for `graph` (see the module text)."""
    ops = [{"name": op.name, "op": op.kind, "input": op.inputs[0], "output": op.output,
            **spec(op.kind).describe(graph, op)} for op in graph.ops]
    section = {
        "words": "a word of a signed format is two's complement; it stands for integer * 2^-exp",
        "roundings": ROUNDING_RULES, "overflows": OVERFLOW_RULES,
        "tensors": {name: {**full_format(t.format), "shape": list(t.shape)} for name, t in graph.tensors.items()},
        "params": {name: {**full_format(p.format), "shape": list(p.words.shape)} for name, p in graph.params.items()},
        "ops": ops,
    }
    for key in ("bus", "cycles", "front_end", "accelerator"):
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
        rows += spec(op.kind).constants(f"OP_{identifier(op.name)}", described)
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
    accelerator = graph.meta.get("accelerator")
    if accelerator:
        order = accelerator["weight_order"]
        rows += [("WEIGHT_TILE_COUT", accelerator["weight_tiles"][0], f"Tcout; weights.bin holds {order}"),
                 ("WEIGHT_TILE_CIN", accelerator["weight_tiles"][1], "Tcin; a partial tile is zero-padded"),
                 ("PIXEL_TILE_ROWS", accelerator["pixel_tiles"][0], "rows of a conv's map per pixel tile"),
                 ("PIXEL_TILE_COLS", accelerator["pixel_tiles"][1], "columns of a conv's map per pixel tile")]
    if "cycles" in graph.meta:
        rows.append(("CYCLES_TOTAL", graph.meta["cycles"]["total"], "clocks from word 0 taken to the class out"))
    return rows
