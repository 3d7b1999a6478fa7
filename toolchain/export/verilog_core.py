"""A synthesizable Verilog-2001 model of seed 000's MLP core, generated from its integer graph,
and a self-checking test bench for it.

What it is for: the ROM images, the C header and the VHDL package say *what* the core
computes; this is a register-transfer model that computes it the way the paper's hardware
does (de la Fuente et al. 2010, section IV-B; `toolchain.hw.mlp_core`), clock by clock, so
that a simulator (Icarus Verilog, `toolchain.hw.rtl_simulation`) can check the exported ROM
files, the arithmetic contract and the schedule against the bit-true engine, and so that a
hardware engineer has a working starting point to synthesize:

  - the input codes arrive one per clock on the 8-bit FSL bus; x = code - offset;
  - the hidden MACs (32 in the paper), pre-loaded with their aligned bias, multiply x_i by the
    ROM1 word for (input i, neuron j), input 0 first, saturating or wrapping after every step;
  - a 32-to-1 multiplexer and a shifter turn each hidden sum into a ROM3 address (the address
    format's rounding, then saturation or wrap-around);
  - ROM3 (the activation table) feeds the hidden values serially, j = 0 first, to the
    output MACs (ROM2 weights, bias2 pre-loaded);
  - the max circuit answers the class (the running maximum starting at output 0, replaced
    only by a strictly greater output: the lowest index wins a tie).

It takes `mlp_core.cycles(inputs, hidden)["total"]` clocks (52 for 16-32-4) from the rising
edge that takes word 0 of a sample to the rising edge at which out_valid is 1 (the generated
header spells out every edge), counted by a ceil(log2(total))-bit counter as in the paper.

The Verilog itself is `templates/mlp_core.v` (the three modules and the header comment),
`templates/mlp_core_tb.v` (the test bench) and the few lines that differ between the ROM
layouts (`templates/mlp_core_<layout>_rom<n>_read.v` / `_word.v`); this module fills them.
Every size, word length, signedness, shift, rounding and overflow is read from the
`IntegerGraph` (tensors, params, ops) and written into the Verilog as parameters and
localparams; none is fixed in the templates. The generated text depends on nothing but the
graph, the name, the layout and the toolchain version, so the same graph gives the same bytes.

`write(graph, folder, name, layout)` writes `<stem>_core.v` (modules `<stem>_requant`,
`<stem>_mac` and `<stem>_core`) and `<stem>_tb.v` (module `<stem>_tb`). The ROMs are
initialised with `$readmemh` from `<param>.mem` (`memory_files`, `rom_layout`: flat or
blocked), the test bench reads `vectors_in.mem` / `vectors_out.mem` (`test_vectors`); all
are named relative to the simulation's working directory, the export folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from toolchain import __version__, artifacts
from toolchain.errors import UserError
from toolchain.export import contract, source_headers, templates
from toolchain.export.memory_files import MAGIC
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops.accumulator import bias_alignment
from toolchain.hw import mlp_core, rom_layout
from toolchain.hw.mlp_core_tensors import OPS as OP_CHAIN
from toolchain.hw.rtl_simulation import ANSWERS_NAME, BENCH_SUFFIX, CORE_SUFFIX

ROUNDING_CODES = contract.ROUNDING_CODES  # floor 0, half_up 1, half_even 2, toward_zero 3
OVERFLOW_CODES = contract.OVERFLOW_CODES  # saturate 0, wrap 1


@dataclass(frozen=True)
class Core:
    """The MLP core as the graph describes it: sizes, formats and parameter names."""
    inputs: int
    hidden: int
    outputs: int
    codes: Fixed
    x: Fixed
    offset: int
    rom1: Fixed
    bias1: Fixed
    acc1: Fixed
    address: Fixed
    rom3: Fixed
    rom2: Fixed
    bias2: Fixed
    acc2: Fixed
    klass: Fixed
    ties: str
    names: dict            # role (codes, x, rom1, ..., class) -> the graph's tensor or parameter name
    schedule: dict         # mlp_core.cycles(inputs, hidden)
    bus_bits: int


def _bad(problem: str) -> UserError:
    return UserError(f"verilog core: {problem}")


def core_of(graph: IntegerGraph) -> Core:
    """Read the core's sizes and formats from `graph`; refuse a graph the RTL cannot build."""
    ops = graph.ops
    if tuple(op.kind for op in ops) != OP_CHAIN:
        raise _bad(f"the graph's ops are {', '.join(op.kind for op in ops) or 'none'}; the MLP core needs "
                   f"{', '.join(OP_CHAIN)}, each reading the one before")
    for before, op in zip(ops, ops[1:]):
        if op.inputs != [before.output]:
            raise _bad(f"op {op.name} reads {op.inputs}, not {before.output} (the ops must form a chain)")
    centre, hidden_op, shift, lut, output_op, maximum = ops
    if graph.inputs != centre.inputs or graph.outputs != [maximum.output]:
        raise _bad(f"the graph maps {graph.inputs} -> {graph.outputs}; the core maps "
                   f"{centre.inputs} -> [{maximum.output!r}]")
    t = {name: graph.tensors[name].format for name in graph.tensors}
    names = {"codes": centre.inputs[0], "x": centre.output, "acc1": hidden_op.output, "address": shift.output,
             "h": lut.output, "acc2": output_op.output, "class": maximum.output,
             "rom1": hidden_op.params["weight"], "bias1": hidden_op.params["bias"], "rom3": lut.params["table"],
             "rom2": output_op.params["weight"], "bias2": output_op.params["bias"]}
    p = {role: graph.params[names[role]] for role in ("rom1", "bias1", "rom3", "rom2", "bias2")}
    if p["rom1"].words.ndim != 2 or p["rom2"].words.ndim != 2:
        raise _bad("the weights must be matrices (inputs x outputs)")
    inputs, hidden = p["rom1"].words.shape
    hidden2, outputs = p["rom2"].words.shape
    codes, x, acc1, address = t[names["codes"]], t[names["x"]], t[names["acc1"]], t[names["address"]]
    h, acc2, klass = t[names["h"]], t[names["acc2"]], t[names["class"]]
    bus_bits = int(graph.meta.get("bus", {}).get("input", {}).get("width", mlp_core.BUS_BITS))
    checks = [
        (hidden2 == hidden, f"{names['rom2']} has {hidden2} rows but {names['rom1']} feeds {hidden} hidden neurons"),
        (p["bias1"].words.shape == (hidden,),
         f"{names['bias1']} has shape {p['bias1'].words.shape}, expected ({hidden},)"),
        (p["bias2"].words.shape == (outputs,),
         f"{names['bias2']} has shape {p['bias2'].words.shape}, expected ({outputs},)"),
        (p["rom3"].words.shape == (1 << address.bits,),
         f"{names['rom3']} has {p['rom3'].words.size} words; a {address.bits}-bit address needs {1 << address.bits}"),
        (acc1.exp == x.exp + p["rom1"].format.exp, f"{names['acc1']}.exp {acc1.exp} is not x.exp + weight.exp"),
        (acc2.exp == h.exp + p["rom2"].format.exp, f"{names['acc2']}.exp {acc2.exp} is not h.exp + weight.exp"),
        ((h.bits, h.signed, h.exp) == (p["rom3"].format.bits, p["rom3"].format.signed, p["rom3"].format.exp),
         f"{names['h']} ({h}) is not the word format of {names['rom3']} ({p['rom3'].format})"),
        (codes.bits <= bus_bits, f"{codes.bits}-bit codes do not fit the {bus_bits}-bit input bus"),
        (outputs <= 1 << klass.bits and not klass.signed,
         f"the class word {klass} cannot hold the indices 0..{outputs - 1}"),
        (maximum.attrs.get("ties", "first") in ("first", "last"),
         f"argmax ties {maximum.attrs.get('ties')!r}: the max circuit knows 'first' and 'last'"),
        (isinstance(centre.attrs.get("offset"), int), "the offset op has no integer attrs.offset"),
    ]
    for ok, problem in checks:
        if not ok:
            raise _bad(problem)
    schedule = mlp_core.cycles(inputs, hidden)
    if "cycles" in graph.meta and dict(graph.meta["cycles"]) != schedule:
        raise _bad(f"meta.cycles {graph.meta['cycles']} is not the schedule this RTL implements, {schedule}")
    return Core(inputs, hidden, outputs, codes, x, int(centre.attrs["offset"]), p["rom1"].format, p["bias1"].format,
                acc1, address, p["rom3"].format, p["rom2"].format, p["bias2"].format, acc2, klass,
                maximum.attrs.get("ties", "first"), names, schedule, bus_bits)


# -- helpers -----------------------------------------------------------------------------------

def index_bits(count: int) -> int:
    """Bits of an index 0..count-1 (at least 1)."""
    return max(1, (count - 1).bit_length())


def counter_bits(total: int) -> int:
    """The controller's counter: ceil(log2(total)) bits (6 for the paper's 52 clocks)."""
    return max(1, math.ceil(math.log2(total)))


def _describe(fmt: Fixed) -> str:
    return (f"{fmt}: {'signed' if fmt.signed else 'unsigned'} {fmt.bits} bits, step 2^{-fmt.exp}, "
            f"{fmt.rounding}, {fmt.overflow}, words {fmt.min_int}..{fmt.max_int}")


def _alignment(name: str, bias: Fixed, acc: Fixed) -> str:
    """The pre-load rule of a bias, as the contract states it (`ops.accumulator.bias_alignment`)."""
    rule = bias_alignment(bias, acc)
    if rule["direction"] == "right":
        return f"{acc.overflow}(round_{acc.rounding}({name} >> {rule['shift']}))"
    if rule["direction"] == "left":
        return f"{acc.overflow}({name} << {rule['shift']})"
    return f"{acc.overflow}({name})"


def _comment(lines: list[str]) -> str:
    return "\n".join(("// " + line).rstrip() for line in lines)


def _format_values(prefix: str, fmt: Fixed) -> dict:
    """A format's localparams (<prefix>_BITS, _SIGNED, _ROUNDING, _OVERFLOW as codes) and its text."""
    return {f"{prefix}_BITS": fmt.bits, f"{prefix}_SIGNED": int(fmt.signed),
            f"{prefix}_ROUNDING": ROUNDING_CODES[fmt.rounding], f"{prefix}_OVERFLOW": OVERFLOW_CODES[fmt.overflow],
            f"{prefix}_TEXT": str(fmt)}


def _layout_piece(layout: str, part: str) -> str:
    """The lines of the core that differ between the ROM layouts (`templates/mlp_core_<layout>_<part>.v`)."""
    return templates.fill(f"mlp_core_{layout}_{part}.v", {}).removesuffix("\n")


# -- the core ----------------------------------------------------------------------------------

def _header_values(core: Core, graph: IntegerGraph, layout: str) -> dict:
    """What the header comment of `templates/mlp_core.v` states: the ports, the schedule edge by
    edge, the arithmetic, every format and every ROM file."""
    n, h, k = core.inputs, core.hidden, core.outputs
    s = core.schedule
    nm = core.names
    addr_shift = core.acc1.exp - core.address.exp
    address_rule = (f"round_{core.address.rounding}({nm['acc1']} >> {addr_shift})" if addr_shift > 0 else
                    f"{nm['acc1']} << {-addr_shift}" if addr_shift < 0 else nm["acc1"])
    formats = {"codes": core.codes, "x": core.x, "rom1": core.rom1, "bias1": core.bias1, "acc1": core.acc1,
               "address": core.address, "rom3": core.rom3, "rom2": core.rom2, "bias2": core.bias2,
               "acc2": core.acc2, "class": core.klass}
    roms = []
    for role in ("rom1", "bias1", "rom3", "rom2", "bias2"):
        param = graph.params[nm[role]]
        lay = layout if param.words.ndim == 2 else "flat"
        depth, width = rom_layout.shape_of(param.words.shape, lay, param.format.bits)
        what = {"rom1": f"word i*{h}+j: input i -> hidden j" if lay == "flat" else
                f"word i: input i, hidden j at bits [j*{param.format.bits} +: {param.format.bits}]",
                "rom2": f"word j*{k}+k: hidden j -> output k" if lay == "flat" else
                f"word j: hidden j, output k at bits [k*{param.format.bits} +: {param.format.bits}]",
                "bias1": "word j: hidden j", "bias2": "word k: output k",
                "rom3": "word = address pattern"}[role]
        roms.append(f"  {nm[role] + '.mem':<10} {depth} x {width} bits, {what}")
    return {
        "IN_DATA_PORT": f"{f'in_data[{core.bus_bits - 1}:0]':<29}", "CODES_MSB": core.codes.bits - 1,
        "OUT_CLASS_PORT": f"{f'out_class[{core.klass.bits - 1}:0]':<29}",
        "ANSWER_EDGE": s["total"] - 1, "LAST_INPUT": n - 1, "LAST_HIDDEN": h - 1,
        "LAYER1_CLOCKS": f"{s['layer1']:>3}", "ROM3_CLOCKS": f"{s['rom3']:>3}",
        "LAYER2_CLOCKS": f"{s['layer2']:>3}", "MAX_CLOCKS": f"{s['max']:>3}",
        "MUX_EDGE": n + 1, "LAST_MUX_EDGE": n + h, "READ_EDGE": n + 2, "LAST_READ_EDGE": n + h + 1,
        "STEP_EDGE": n + 3, "LAST_STEP_EDGE": n + h + 2, "MAX_EDGE": n + h + 3,
        "CODES": nm["codes"], "OFFSET_VALUE": core.offset, "ACC1": nm["acc1"], "ACC2": nm["acc2"],
        "ROM1": nm["rom1"], "ROM2": nm["rom2"], "ROM3": nm["rom3"],
        "ACC1_COLUMN": f"{nm['acc1']:<8}", "ACC2_COLUMN": f"{nm['acc2']:<8}",
        "X_OVERFLOW_MODE": core.x.overflow, "ACC1_OVERFLOW_MODE": core.acc1.overflow,
        "ADDRESS_OVERFLOW_MODE": core.address.overflow, "ACC2_OVERFLOW_MODE": core.acc2.overflow,
        "BIAS1_PRELOAD": _alignment(nm["bias1"], core.bias1, core.acc1),
        "BIAS2_PRELOAD": _alignment(nm["bias2"], core.bias2, core.acc2),
        "ADDRESS_RULE": address_rule,
        "TIE_RULE": ("strictly greater (the lowest index wins a tie)" if core.ties == "first" else
                     "greater or equal (the highest index wins a tie)"),
        "ROUNDING_CODES": "; ".join(f"{code} {mode}" for mode, code in ROUNDING_CODES.items()),
        "OVERFLOW_CODES": "; ".join(f"{code} {mode}" for mode, code in OVERFLOW_CODES.items()),
        "FORMAT_LINES": _comment([f"  {nm[role]:<8} {_describe(fmt)}" for role, fmt in formats.items()]),
        "LAYOUT": layout, "ROM_LINES": _comment(roms),
    }


def _signed_literal(value: int, width: int) -> str:
    return f"{width}'sd{value}" if value >= 0 else f"-{width}'sd{-value}"


def render_core(graph: IntegerGraph, name: str, layout: str) -> str:
    """The text of `<stem>_core.v`: `templates/mlp_core.v` filled from the graph."""
    if layout not in rom_layout.LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {', '.join(rom_layout.LAYOUTS)}")
    core = core_of(graph)
    rom1_depth, rom1_width = rom_layout.shape_of((core.inputs, core.hidden), layout, core.rom1.bits)
    rom2_depth, rom2_width = rom_layout.shape_of((core.hidden, core.outputs), layout, core.rom2.bits)
    offset_w = max(core.codes.bits + 1, abs(core.offset).bit_length() + 1) + 1
    nm = core.names
    values = {
        **_header_values(core, graph, layout),
        "NAME": name, "VERSION": __version__, "STEM": source_headers.file_stem(name),
        "ROM1_FILE": f"{nm['rom1']}.mem", "BIAS1_FILE": f"{nm['bias1']}.mem", "ROM3_FILE": f"{nm['rom3']}.mem",
        "ROM2_FILE": f"{nm['rom2']}.mem", "BIAS2_FILE": f"{nm['bias2']}.mem",
        "BUS_MSB": core.bus_bits - 1, "CLASS_MSB": core.klass.bits - 1,
        "INPUTS": core.inputs, "HIDDEN": core.hidden, "OUTPUTS": core.outputs, "TOTAL": core.schedule["total"],
        "COUNT_BITS": counter_bits(core.schedule["total"]),
        "ROW1_BITS": index_bits(core.inputs), "ROW2_BITS": index_bits(core.hidden),
        "CODES_BITS": core.codes.bits, "CODES_SIGNED": int(core.codes.signed), "CODES_TEXT": str(core.codes),
        **_format_values("X", core.x),
        "OFFSET_W": offset_w, "OFFSET": _signed_literal(core.offset, offset_w),
        "ROM1_BITS": core.rom1.bits, "ROM1_SIGNED": int(core.rom1.signed), "ROM1_WIDTH": rom1_width,
        "ROM1_DEPTH": rom1_depth, "ROM1_TEXT": f"{core.rom1}, layout {layout}",
        "BIAS1_BITS": core.bias1.bits, "BIAS1_SIGNED": int(core.bias1.signed),
        "BIAS1_SHIFT": core.bias1.exp - core.acc1.exp, "BIAS1_TEXT": str(core.bias1),
        **_format_values("ACC1", core.acc1),
        **_format_values("ADDRESS", core.address),
        "ADDRESS_SHIFT": core.acc1.exp - core.address.exp,
        "ROM3_BITS": core.rom3.bits, "ROM3_SIGNED": int(core.rom3.signed), "ROM3_DEPTH": 1 << core.address.bits,
        "ROM3_TEXT": str(core.rom3),
        "ROM2_BITS": core.rom2.bits, "ROM2_SIGNED": int(core.rom2.signed), "ROM2_WIDTH": rom2_width,
        "ROM2_DEPTH": rom2_depth, "ROM2_TEXT": f"{core.rom2}, layout {layout}",
        "BIAS2_BITS": core.bias2.bits, "BIAS2_SIGNED": int(core.bias2.signed),
        "BIAS2_SHIFT": core.bias2.exp - core.acc2.exp, "BIAS2_TEXT": str(core.bias2),
        **_format_values("ACC2", core.acc2),
        "CLASS_BITS": core.klass.bits,
        **{f"ROM{n}_{part.upper()}": _layout_piece(layout, f"rom{n}_{part}")
           for n in (1, 2) for part in ("read", "word")},
        "COMPARE": ">" if core.ties == "first" else ">=",
        "TIES_TEXT": ("strictly greater: the lowest index wins a tie" if core.ties == "first"
                      else "greater or equal: the highest index wins a tie"),
    }
    return templates.fill("mlp_core.v", values)


# -- the test bench ----------------------------------------------------------------------------

def render_bench(graph: IntegerGraph, name: str) -> str:
    """The text of `<stem>_tb.v`: `templates/mlp_core_tb.v` filled from the graph."""
    core = core_of(graph)
    values = {"NAME": name, "STEM": source_headers.file_stem(name), "VERSION": __version__,
              "INPUTS": core.inputs, "HIDDEN": core.hidden, "OUTPUTS": core.outputs,
              "TOTAL": core.schedule["total"], "BUS_BITS": core.bus_bits, "CLASS_BITS": core.klass.bits,
              "MAGIC": MAGIC, "ANSWERS": ANSWERS_NAME}
    return templates.fill("mlp_core_tb.v", values)


def write(graph: IntegerGraph, folder: Path, name: str, layout: str) -> dict[str, str]:
    """Write `<stem>_core.v` and `<stem>_tb.v` into `folder`; return {file name: what it is}."""
    folder = Path(folder)
    stem = source_headers.file_stem(name)
    if not stem:
        raise UserError(f"verilog core: the name {name!r} has no letters or digits for a module name")
    if stem[0].isdigit():
        stem = f"m_{stem}"
        name = stem
    core_text, bench_text = render_core(graph, name, layout), render_bench(graph, name)
    core = core_of(graph)
    core_path, bench_path = folder / f"{stem}{CORE_SUFFIX}", folder / f"{stem}{BENCH_SUFFIX}"
    artifacts.write_text(core_path, core_text)
    artifacts.write_text(bench_path, bench_text)
    return {core_path.name: (f"Verilog-2001 model of the {core.inputs}-{core.hidden}-{core.outputs} MLP core "
                             f"({layout} ROMs from the .mem files, {core.schedule['total']} clocks per sample)"),
            bench_path.name: "self-checking Verilog test bench: vectors_in.mem -> the core -> vectors_out.mem"}
