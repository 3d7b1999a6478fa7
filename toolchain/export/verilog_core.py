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

Every size, word length, signedness, shift, rounding and overflow is read from the
`IntegerGraph` (tensors, params, ops) and written into the Verilog as parameters and
localparams; none is fixed in this file. The generated text depends on nothing but the graph,
the name, the layout and the toolchain version, so the same graph gives the same bytes.

`write(graph, folder, name, layout)` writes `<stem>_core.v` (modules `<stem>_requant`,
`<stem>_mac` and `<stem>_core`) and `<stem>_tb.v` (module `<stem>_tb`). The ROMs are
initialised with `$readmemh` from `<param>.mem` (`memory_files`, `rom_layout`: flat or
blocked), the test bench reads `vectors_in.mem` / `vectors_out.mem` (`test_vectors`); all
are named relative to the simulation's working directory, the export folder.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from toolchain import __version__, artifacts
from toolchain.errors import UserError
from toolchain.export import contract, source_headers
from toolchain.export.memory_files import MAGIC
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import mlp_core, rom_layout
from toolchain.hw.mlp_core import OPS as OP_CHAIN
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
    """The pre-load rule of a bias, as `contract.bias_alignment` states it."""
    rule = contract.bias_alignment(bias, acc)
    if rule["direction"] == "right":
        return f"{acc.overflow}(round_{acc.rounding}({name} >> {rule['shift']}))"
    if rule["direction"] == "left":
        return f"{acc.overflow}({name} << {rule['shift']})"
    return f"{acc.overflow}({name})"


def _fill(template: str, values: dict) -> str:
    def one(match):
        key = match.group(1)
        if key not in values:
            raise KeyError(f"template key {key} has no value")
        return str(values[key])
    return re.sub(r"@@(\w+)@@", one, template)


def _comment(lines: list[str]) -> str:
    return "\n".join(("// " + line).rstrip() for line in lines)


def _format_params(prefix: str, fmt: Fixed) -> str:
    return (f"    localparam {prefix}_BITS = {fmt.bits}, {prefix}_SIGNED = {int(fmt.signed)}, "
            f"{prefix}_ROUNDING = {ROUNDING_CODES[fmt.rounding]}, {prefix}_OVERFLOW = {OVERFLOW_CODES[fmt.overflow]};"
            f"  // {fmt}")


# -- the core ----------------------------------------------------------------------------------

def core_header(core: Core, graph: IntegerGraph, name: str, layout: str) -> list[str]:
    n, h, k = core.inputs, core.hidden, core.outputs
    s = core.schedule
    total = s["total"]
    nm = core.names
    b1 = _alignment(nm["bias1"], core.bias1, core.acc1)
    b2 = _alignment(nm["bias2"], core.bias2, core.acc2)
    addr_shift = core.acc1.exp - core.address.exp
    address_rule = (f"round_{core.address.rounding}({nm['acc1']} >> {addr_shift})" if addr_shift > 0 else
                    f"{nm['acc1']} << {-addr_shift}" if addr_shift < 0 else nm["acc1"])
    tie = "strictly greater (the lowest index wins a tie)" if core.ties == "first" else \
        "greater or equal (the highest index wins a tie)"
    lines = [
        f"{name}: the MLP core of seed 000 (de la Fuente et al. 2010), {n}-{h}-{k}, as synthesizable Verilog-2001.",
        f"Generated by toolchain {__version__} from the integer graph (toolchain/export/verilog_core.py); do not edit.",
        "",
        "Ports of module " + source_headers.file_stem(name) + "_core (FSL names in brackets):",
        "  clk                          rising-edge clock",
        "  rst                          synchronous reset, active high",
        f"  {f'in_data[{core.bus_bits - 1}:0]':<29}the input word [FSL_S_Data]: the code in bits "
        f"[{core.codes.bits - 1}:0], the others ignored (send 0)",
        "  in_control                   1 with word 0 of each sample [FSL_S_Control]; a word with control 1 always",
        "                               starts a sample (an idle core drops a word with control 0)",
        "  in_valid                     a word is on the bus [FSL_S_Exists]",
        "  in_ready                     1: the core takes the word at the next rising edge if in_valid is 1",
        "                               [FSL_S_Read = in_valid & in_ready]; 1 while idle and while the",
        "                               words of a sample arrive, 0 from the last word until the answer",
        f"  {f'out_class[{core.klass.bits - 1}:0]':<29}the class index [FSL_M_Data], valid while out_valid is 1",
        "  out_valid                    1 for one clock with each answer [FSL_M_Write]",
        "",
        "Timing. Number the rising clock edges, edge 0 being the one that takes word 0 of a sample",
        "(in_valid = in_ready = in_control = 1). With the words back to back (word i taken at edge i),",
        f"the core registers out_class and out_valid at edge {total - 1}, and the consumer takes the class",
        f"at edge {total} (out_valid = 1 there): TOTAL = {total} clocks from the edge that takes word 0 to the",
        f"edge where out_valid is 1, = mlp_core.cycles({n}, {h})['total'] (each clock in which word 1..{n - 1} is",
        "late adds one). The edges, as the counter `count` (the number of the edge just passed) decodes them:",
        f"  layer1 {s['layer1']:>3} clocks  edges 0..{n - 1}: take word i, register x_i and ROM1 row i (edge 0 also",
        f"                     pre-loads every MAC with its aligned bias); edges 1..{n}: edge i + 1 adds x_i * w[i][j]",
        f"  rom3   {s['rom3']:>3} clock   edge {n + 1}: the {h}-to-1 multiplexer picks {nm['acc1']}[0], "
        f"the shifter registers its ROM3 address",
        f"                     (edges {n + 1}..{n + h}: hidden j = 0..{h - 1})",
        f"  layer2 {s['layer2']:>3} clocks  edges {n + 2}..{n + h + 1}: read ROM3 at address j and ROM2 row j; "
        f"edges {n + 3}..{n + h + 2}: MAC step j",
        f"  max    {s['max']:>3} clock   edge {n + h + 3}: the max circuit registers the class and out_valid",
        f"A {counter_bits(total)}-bit counter (ceil(log2({total}))) runs the controller. One sample is in the core "
        "at a time:",
        f"the next sample's word 0 is taken at edge {total} at the earliest.",
        "",
        "Arithmetic (every rule from the graph; `fit` = saturate or wrap to the target format):",
        f"  x        = fit_{core.x.overflow}({nm['codes']} - {core.offset})",
        f"  {nm['acc1']:<8} = pre-loaded with {b1}",
        f"             then acc = fit_{core.acc1.overflow}(acc + x_i * {nm['rom1']}[i][j]) after every step, i = 0 first",
        f"  address  = fit_{core.address.overflow}({address_rule})",
        f"  h_j      = {nm['rom3']}[the {core.address.bits}-bit two's complement pattern of address_j]",
        f"  {nm['acc2']:<8} = pre-loaded with {b2}",
        f"             then acc = fit_{core.acc2.overflow}(acc + h_j * {nm['rom2']}[j][k]) after every step, j = 0 first",
        f"  class    = the running maximum of {nm['acc2']}, starting at output 0, replaced when {tie}",
        "Roundings: " + "; ".join(f"{code} {mode}" for mode, code in ROUNDING_CODES.items())
        + ". Overflows: " + "; ".join(f"{code} {mode}" for mode, code in OVERFLOW_CODES.items()) + ".",
        "",
        "Formats:",
    ]
    for role in ("codes", "x", "rom1", "bias1", "acc1", "address", "rom3", "rom2", "bias2", "acc2", "class"):
        fmt = {"codes": core.codes, "x": core.x, "rom1": core.rom1, "bias1": core.bias1, "acc1": core.acc1,
               "address": core.address, "rom3": core.rom3, "rom2": core.rom2, "bias2": core.bias2,
               "acc2": core.acc2, "class": core.klass}[role]
        lines.append(f"  {nm[role]:<8} {_describe(fmt)}")
    lines += ["", f"ROMs ($readmemh, layout {layout}; file names relative to the simulator's working directory):"]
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
        lines.append(f"  {nm[role] + '.mem':<10} {depth} x {width} bits, {what}")
    return lines


CORE_TEMPLATE = r"""@@HEADER@@

`timescale 1ns / 1ps
`default_nettype none

// A signed integer brought into a fixed-point word: shifted (right with ROUNDING, or left,
// exactly), then saturated or wrapped to OUT_BITS. Combinational.
module @@STEM@@_requant #(
    parameter IN_W       = 8,  // width of `value`, a two's complement integer
    parameter SHIFT      = 0,  // > 0: right shift by SHIFT with ROUNDING; < 0: exact left shift by -SHIFT
    parameter ROUNDING   = 0,  // 0 floor, 1 half_up, 2 half_even, 3 toward_zero
    parameter OUT_BITS   = 8,
    parameter OUT_SIGNED = 1,  // 1: two's complement word; 0: unsigned word
    parameter OVERFLOW   = 0   // 0 saturate, 1 wrap (keep the low OUT_BITS bits)
) (
    input  wire signed [IN_W-1:0] value,
    output wire [OUT_BITS-1:0]    word
);
    localparam LEFT  = SHIFT < 0 ? -SHIFT : 0;
    localparam RIGHT = SHIFT > 0 ? SHIFT : 0;
    localparam W0 = IN_W + LEFT;
    localparam W1 = W0 > RIGHT ? W0 : RIGHT;
    localparam W2 = W1 > OUT_BITS ? W1 : OUT_BITS;
    localparam W  = W2 + 2;                     // the shifted value and its sign, nothing lost

    wire signed [W-1:0] ext = value;            // sign-extended
    wire signed [W-1:0] shifted;
    generate
        if (SHIFT < 0) begin : left
            assign shifted = ext <<< LEFT;
        end else if (SHIFT == 0) begin : none
            assign shifted = ext;
        end else begin : right
            // value = down * 2^RIGHT + r, 0 <= r < 2^RIGHT; the rounding adds `up` to the floor
            wire signed [W-1:0] down = ext >>> RIGHT;
            wire up;
            if (ROUNDING == 1) begin : half_up          // r >= half
                assign up = ext[RIGHT-1];
            end else if (ROUNDING == 2) begin : half_even
                if (RIGHT == 1) begin : one             // r = half: up when the floor is odd
                    assign up = ext[0] & down[0];
                end else begin : more                   // r > half, or r = half and the floor is odd
                    assign up = ext[RIGHT-1] & ((|ext[RIGHT-2:0]) | down[0]);
                end
            end else if (ROUNDING == 3) begin : toward_zero  // negative and r != 0
                assign up = ext[W-1] & (|ext[RIGHT-1:0]);
            end else begin : floor
                assign up = 1'b0;
            end
            assign shifted = down + {{(W-1){1'b0}}, up};
        end
        if (OVERFLOW == 1) begin : wrap
            assign word = shifted[OUT_BITS-1:0];
        end else if (OUT_SIGNED != 0) begin : saturate_signed
            wire fits = (&shifted[W-1:OUT_BITS-1]) | ~(|shifted[W-1:OUT_BITS-1]);
            wire [OUT_BITS-1:0] most = {OUT_BITS{1'b1}} >> 1;     // 011...1
            assign word = fits ? shifted[OUT_BITS-1:0] : (shifted[W-1] ? ~most : most);
        end else begin : saturate_unsigned
            wire fits = ~(|shifted[W-1:OUT_BITS]);
            assign word = fits ? shifted[OUT_BITS-1:0] : (shifted[W-1] ? {OUT_BITS{1'b0}} : {OUT_BITS{1'b1}});
        end
    endgenerate
endmodule


// One multiply-accumulate unit: pre-loaded with its bias aligned to the accumulator (shift
// B_SHIFT = bias.exp - acc.exp with the accumulator's rounding, then fit), then
// acc <= fit(acc + x * w) on every step: the running sum is saturated or wrapped each clock.
module @@STEM@@_mac #(
    parameter X_BITS = 8, X_SIGNED = 1,
    parameter W_BITS = 8, W_SIGNED = 1,
    parameter B_BITS = 8, B_SIGNED = 1, B_SHIFT = 0,
    parameter ACC_BITS = 16, ACC_SIGNED = 1, ROUNDING = 1, OVERFLOW = 0
) (
    input  wire                clk,
    input  wire                load,   // pre-load the aligned bias (wins over step)
    input  wire                step,   // add x * w
    input  wire [X_BITS-1:0]   x,
    input  wire [W_BITS-1:0]   w,
    input  wire [B_BITS-1:0]   bias,
    output reg  [ACC_BITS-1:0] acc
);
    localparam P_W = X_BITS + W_BITS + 2;                                // the exact product
    localparam S_W = (ACC_BITS + 1 > P_W ? ACC_BITS + 1 : P_W) + 1;      // the exact sum
    wire signed [B_BITS:0] bv = {B_SIGNED != 0 ? bias[B_BITS-1] : 1'b0, bias};
    wire [ACC_BITS-1:0] preload;
    @@STEM@@_requant #(.IN_W(B_BITS + 1), .SHIFT(B_SHIFT), .ROUNDING(ROUNDING),
        .OUT_BITS(ACC_BITS), .OUT_SIGNED(ACC_SIGNED), .OVERFLOW(OVERFLOW)) align (.value(bv), .word(preload));
    reg signed [X_BITS:0]   xv;
    reg signed [W_BITS:0]   wv;
    reg signed [P_W-1:0]    product;
    reg signed [S_W-1:0]    sum;
    reg                     fits;
    localparam [ACC_BITS-1:0] ONES  = {ACC_BITS{1'b1}};
    localparam [ACC_BITS-1:0] MOST  = ACC_SIGNED != 0 ? ONES >> 1 : ONES;          // the largest word
    localparam [ACC_BITS-1:0] LEAST = ACC_SIGNED != 0 ? ~MOST : {ACC_BITS{1'b0}};  // the smallest word
    always @(posedge clk) begin
        if (load) begin
            acc <= preload;
        end else if (step) begin
            xv = {X_SIGNED != 0 ? x[X_BITS-1] : 1'b0, x};
            wv = {W_SIGNED != 0 ? w[W_BITS-1] : 1'b0, w};
            product = xv * wv;
            sum = $signed({ACC_SIGNED != 0 ? acc[ACC_BITS-1] : 1'b0, acc}) + product;
            if (ACC_SIGNED != 0)                  // the bits above the word are copies of its sign
                fits = (&sum[S_W-1:ACC_BITS-1]) | ~(|sum[S_W-1:ACC_BITS-1]);
            else                                  // the bits above the word are 0
                fits = ~(|sum[S_W-1:ACC_BITS]);
            if (OVERFLOW == 1 || fits)            // wrap: keep the low ACC_BITS bits
                acc <= sum[ACC_BITS-1:0];
            else if (sum[S_W-1])                  // saturate below
                acc <= LEAST;
            else                                  // saturate above: the largest word
                acc <= MOST;
        end
    end
endmodule


module @@STEM@@_core #(
    parameter ROM1_FILE  = "@@ROM1_FILE@@",
    parameter BIAS1_FILE = "@@BIAS1_FILE@@",
    parameter ROM3_FILE  = "@@ROM3_FILE@@",
    parameter ROM2_FILE  = "@@ROM2_FILE@@",
    parameter BIAS2_FILE = "@@BIAS2_FILE@@"
) (
    input  wire                    clk,
    input  wire                    rst,
    input  wire [@@BUS_MSB@@:0]              in_data,
    input  wire                    in_control,
    input  wire                    in_valid,
    output wire                    in_ready,
    output reg  [@@CLASS_MSB@@:0]              out_class,
    output reg                     out_valid
);
    // -- sizes and schedule ---------------------------------------------------------------
    localparam INPUTS = @@INPUTS@@, HIDDEN = @@HIDDEN@@, OUTPUTS = @@OUTPUTS@@;
    localparam TOTAL = @@TOTAL@@;                  // clocks from word 0 taken to out_valid (header)
    localparam COUNT_BITS = @@COUNT_BITS@@;              // ceil(log2(TOTAL))
    localparam ROW1_BITS = @@ROW1_BITS@@, ROW2_BITS = @@ROW2_BITS@@;   // ROM1 row (input) and ROM2 row (hidden) indices
    localparam LAST_WORD  = INPUTS - 1;            // count while word i + 1 is awaited: 0 .. LAST_WORD - 1
    localparam MUX_FIRST  = INPUTS;                // count N .. N+H-1: multiplexer + shifter -> address
    localparam READ_FIRST = INPUTS + 1;            // count N+1 .. N+H: read ROM3 and ROM2
    localparam STEP_FIRST = INPUTS + 2;            // count N+2 .. N+H+1: output MAC steps
    localparam MAX_AT     = INPUTS + HIDDEN + 2;   // count N+H+2: the max circuit
    // -- formats (rounding 0 floor 1 half_up 2 half_even 3 toward_zero; overflow 0 saturate 1 wrap)
    localparam CODES_BITS = @@CODES_BITS@@, CODES_SIGNED = @@CODES_SIGNED@@;  // @@CODES_TEXT@@
@@X_PARAMS@@
    localparam OFFSET_W = @@OFFSET_W@@;
    localparam signed [OFFSET_W-1:0] OFFSET = @@OFFSET@@;
    localparam ROM1_BITS = @@ROM1_BITS@@, ROM1_SIGNED = @@ROM1_SIGNED@@, ROM1_WIDTH = @@ROM1_WIDTH@@, ROM1_DEPTH = @@ROM1_DEPTH@@;  // @@ROM1_TEXT@@
    localparam BIAS1_BITS = @@BIAS1_BITS@@, BIAS1_SIGNED = @@BIAS1_SIGNED@@, BIAS1_SHIFT = @@BIAS1_SHIFT@@;  // @@BIAS1_TEXT@@; shift = exp - acc1.exp
@@ACC1_PARAMS@@
@@ADDRESS_PARAMS@@
    localparam ADDRESS_SHIFT = @@ADDRESS_SHIFT@@;          // acc1.exp - address.exp (> 0: right)
    localparam ROM3_BITS = @@ROM3_BITS@@, ROM3_SIGNED = @@ROM3_SIGNED@@, ROM3_DEPTH = @@ROM3_DEPTH@@;  // @@ROM3_TEXT@@
    localparam ROM2_BITS = @@ROM2_BITS@@, ROM2_SIGNED = @@ROM2_SIGNED@@, ROM2_WIDTH = @@ROM2_WIDTH@@, ROM2_DEPTH = @@ROM2_DEPTH@@;  // @@ROM2_TEXT@@
    localparam BIAS2_BITS = @@BIAS2_BITS@@, BIAS2_SIGNED = @@BIAS2_SIGNED@@, BIAS2_SHIFT = @@BIAS2_SHIFT@@;  // @@BIAS2_TEXT@@; shift = exp - acc2.exp
@@ACC2_PARAMS@@
    localparam CLASS_BITS = @@CLASS_BITS@@;

    // -- ROMs ----------------------------------------------------------------------------------
    reg [ROM1_WIDTH-1:0] rom1  [0:ROM1_DEPTH-1];
    reg [BIAS1_BITS-1:0] bias1 [0:HIDDEN-1];
    reg [ROM3_BITS-1:0]  rom3  [0:ROM3_DEPTH-1];
    reg [ROM2_WIDTH-1:0] rom2  [0:ROM2_DEPTH-1];
    reg [BIAS2_BITS-1:0] bias2 [0:OUTPUTS-1];
    initial begin
        $readmemh(ROM1_FILE, rom1);
        $readmemh(BIAS1_FILE, bias1);
        $readmemh(ROM3_FILE, rom3);
        $readmemh(ROM2_FILE, rom2);
        $readmemh(BIAS2_FILE, bias2);
    end

    // -- controller ----------------------------------------------------------------------------
    reg                  busy;      // a sample is in the core
    reg [COUNT_BITS-1:0] count;     // the number of the edge just passed (edge 0 took word 0)
    reg                  x_valid;   // x_reg and the ROM1 row hold a word for the hidden MACs
    wire accept = in_valid & in_ready;
    wire start  = accept & in_control;                   // word 0
    wire take   = accept & ~in_control & busy;           // words 1 .. INPUTS-1
    assign in_ready = ~busy | (count < LAST_WORD);
    wire mux_on  = busy && count >= MUX_FIRST  && count < MUX_FIRST + HIDDEN;
    wire read_on = busy && count >= READ_FIRST && count < READ_FIRST + HIDDEN;
    wire step_on = busy && count >= STEP_FIRST && count < STEP_FIRST + HIDDEN;
    wire finish  = busy && count == MAX_AT;

    always @(posedge clk) begin
        if (rst) begin
            busy <= 1'b0;
            count <= {COUNT_BITS{1'b0}};
            x_valid <= 1'b0;
            out_valid <= 1'b0;
        end else begin
            x_valid <= start | take;
            out_valid <= finish;
            if (start) begin
                busy <= 1'b1;
                count <= {COUNT_BITS{1'b0}};
            end else if (finish) begin
                busy <= 1'b0;
                count <= {COUNT_BITS{1'b0}};
            end else if (busy && (take || count >= LAST_WORD)) begin
                count <= count + 1'b1;
            end
        end
    end

    // -- layer 1: the offset, ROM1 and the hidden MACs -------------------------------------------
    wire [CODES_BITS-1:0] code = in_data[CODES_BITS-1:0];
    wire signed [CODES_BITS:0] code_v = {CODES_SIGNED != 0 ? code[CODES_BITS-1] : 1'b0, code};
    wire signed [OFFSET_W-1:0] centred = code_v - OFFSET;
    wire [X_BITS-1:0] x_word;
    @@STEM@@_requant #(.IN_W(OFFSET_W), .SHIFT(0), .ROUNDING(X_ROUNDING),
        .OUT_BITS(X_BITS), .OUT_SIGNED(X_SIGNED), .OVERFLOW(X_OVERFLOW)) centre (.value(centred), .word(x_word));
    reg [X_BITS-1:0] x_reg;
    wire [ROW1_BITS-1:0] row1 = start ? {ROW1_BITS{1'b0}} : count[ROW1_BITS-1:0] + 1'b1;
    always @(posedge clk) begin
        if (start | take)
            x_reg <= x_word;
    end
@@ROM1_READ@@
    wire [HIDDEN*ACC1_BITS-1:0] acc1_all;
    genvar j;
    generate
        for (j = 0; j < HIDDEN; j = j + 1) begin : hidden_mac
            wire [BIAS1_BITS-1:0] b = bias1[j];
            wire [ACC1_BITS-1:0]  acc;
@@W1_WORD@@            @@STEM@@_mac #(.X_BITS(X_BITS), .X_SIGNED(X_SIGNED), .W_BITS(ROM1_BITS), .W_SIGNED(ROM1_SIGNED),
                .B_BITS(BIAS1_BITS), .B_SIGNED(BIAS1_SIGNED), .B_SHIFT(BIAS1_SHIFT),
                .ACC_BITS(ACC1_BITS), .ACC_SIGNED(ACC1_SIGNED), .ROUNDING(ACC1_ROUNDING), .OVERFLOW(ACC1_OVERFLOW))
                mac (.clk(clk), .load(start), .step(x_valid), .x(x_reg), .w(w), .bias(b), .acc(acc));
            // operand isolation: a sum enters the multiplexer only while it runs, so the MACs'
            // switching in layer 1 stops here
            assign acc1_all[j*ACC1_BITS +: ACC1_BITS] = mux_on ? acc : {ACC1_BITS{1'b0}};
        end
    endgenerate

    // -- the multiplexer, the shifter into the ROM3 address, ROM3 and ROM2 -----------------------
    wire [ROW2_BITS-1:0] mux_j = count - MUX_FIRST;
    wire [ROW2_BITS-1:0] read_j = count - READ_FIRST;
    wire [ACC1_BITS-1:0] acc1_j = acc1_all[mux_j*ACC1_BITS +: ACC1_BITS];
    wire signed [ACC1_BITS:0] acc1_v = {ACC1_SIGNED != 0 ? acc1_j[ACC1_BITS-1] : 1'b0, acc1_j};
    wire [ADDRESS_BITS-1:0] address_word;
    @@STEM@@_requant #(.IN_W(ACC1_BITS + 1), .SHIFT(ADDRESS_SHIFT), .ROUNDING(ADDRESS_ROUNDING),
        .OUT_BITS(ADDRESS_BITS), .OUT_SIGNED(ADDRESS_SIGNED), .OVERFLOW(ADDRESS_OVERFLOW))
        shifter (.value(acc1_v), .word(address_word));
    reg [ADDRESS_BITS-1:0] address;    // the word's bit pattern is the ROM3 address
    reg [ROM3_BITS-1:0]    h;
    always @(posedge clk) begin
        if (mux_on)
            address <= address_word;
        if (read_on)
            h <= rom3[address];
    end
@@ROM2_READ@@
    // -- layer 2: the output MACs ------------------------------------------------------------------
    wire [OUTPUTS*ACC2_BITS-1:0] acc2_all;
    genvar k;
    generate
        for (k = 0; k < OUTPUTS; k = k + 1) begin : output_mac
            wire [BIAS2_BITS-1:0] b = bias2[k];
@@W2_WORD@@            @@STEM@@_mac #(.X_BITS(ROM3_BITS), .X_SIGNED(ROM3_SIGNED), .W_BITS(ROM2_BITS), .W_SIGNED(ROM2_SIGNED),
                .B_BITS(BIAS2_BITS), .B_SIGNED(BIAS2_SIGNED), .B_SHIFT(BIAS2_SHIFT),
                .ACC_BITS(ACC2_BITS), .ACC_SIGNED(ACC2_SIGNED), .ROUNDING(ACC2_ROUNDING), .OVERFLOW(ACC2_OVERFLOW))
                mac (.clk(clk), .load(start), .step(step_on), .x(h), .w(w), .bias(b),
                     .acc(acc2_all[k*ACC2_BITS +: ACC2_BITS]));
        end
    endgenerate

    // -- the max circuit: output 0 first, then a comparator per output (unrolled at synthesis) ---
    integer m;
    reg [CLASS_BITS-1:0]      best;
    reg signed [ACC2_BITS:0]  best_value, value;
    always @(posedge clk) begin
        if (finish) begin
            best = {CLASS_BITS{1'b0}};
            best_value = {ACC2_SIGNED != 0 ? acc2_all[ACC2_BITS-1] : 1'b0, acc2_all[ACC2_BITS-1:0]};
            for (m = 1; m < OUTPUTS; m = m + 1) begin
                value = {ACC2_SIGNED != 0 ? acc2_all[m*ACC2_BITS + ACC2_BITS-1] : 1'b0, acc2_all[m*ACC2_BITS +: ACC2_BITS]};
                if (value @@COMPARE@@ best_value) begin      // @@TIES_TEXT@@
                    best = m;
                    best_value = value;
                end
            end
            out_class <= best;
        end
    end
endmodule

`default_nettype wire
"""

ROM1_READ = {
    "blocked": """    // ROM1 blocked: one word per input, hidden j at bits [j*ROM1_BITS +: ROM1_BITS]; one read feeds every MAC
    reg [ROM1_WIDTH-1:0] rom1_row;
    always @(posedge clk) begin
        if (start | take)
            rom1_row <= rom1[row1];
    end
""",
    "flat": """    // ROM1 flat: word i*HIDDEN + j is the weight from input i to hidden j; one read port per MAC (below)
""",
}
W1_WORD = {
    "blocked": """            wire [ROM1_BITS-1:0] w = rom1_row[j*ROM1_BITS +: ROM1_BITS];
""",
    "flat": """            reg [ROM1_BITS-1:0] w;
            always @(posedge clk) begin
                if (start | take)
                    w <= rom1[row1 * HIDDEN + j];
            end
""",
}
ROM2_READ = {
    "blocked": """    // ROM2 blocked: one word per hidden neuron, output k at bits [k*ROM2_BITS +: ROM2_BITS]
    reg [ROM2_WIDTH-1:0] rom2_row;
    always @(posedge clk) begin
        if (read_on)
            rom2_row <= rom2[read_j];
    end
""",
    "flat": """    // ROM2 flat: word j*OUTPUTS + k is the weight from hidden j to output k; one read port per MAC (below)
""",
}
W2_WORD = {
    "blocked": """            wire [ROM2_BITS-1:0] w = rom2_row[k*ROM2_BITS +: ROM2_BITS];
""",
    "flat": """            reg [ROM2_BITS-1:0] w;
            always @(posedge clk) begin
                if (read_on)
                    w <= rom2[read_j * OUTPUTS + k];
            end
""",
}


def _signed_literal(value: int, width: int) -> str:
    return f"{width}'sd{value}" if value >= 0 else f"-{width}'sd{-value}"


def render_core(graph: IntegerGraph, name: str, layout: str) -> str:
    """The text of `<stem>_core.v`."""
    if layout not in rom_layout.LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {', '.join(rom_layout.LAYOUTS)}")
    core = core_of(graph)
    stem = source_headers.file_stem(name)
    rom1_depth, rom1_width = rom_layout.shape_of((core.inputs, core.hidden), layout, core.rom1.bits)
    rom2_depth, rom2_width = rom_layout.shape_of((core.hidden, core.outputs), layout, core.rom2.bits)
    offset_w = max(core.codes.bits + 1, abs(core.offset).bit_length() + 1) + 1
    nm = core.names
    values = {
        "HEADER": _comment(core_header(core, graph, name, layout)), "STEM": stem,
        "ROM1_FILE": f"{nm['rom1']}.mem", "BIAS1_FILE": f"{nm['bias1']}.mem", "ROM3_FILE": f"{nm['rom3']}.mem",
        "ROM2_FILE": f"{nm['rom2']}.mem", "BIAS2_FILE": f"{nm['bias2']}.mem",
        "BUS_MSB": core.bus_bits - 1, "CLASS_MSB": core.klass.bits - 1,
        "INPUTS": core.inputs, "HIDDEN": core.hidden, "OUTPUTS": core.outputs, "TOTAL": core.schedule["total"],
        "COUNT_BITS": counter_bits(core.schedule["total"]),
        "ROW1_BITS": index_bits(core.inputs), "ROW2_BITS": index_bits(core.hidden),
        "CODES_BITS": core.codes.bits, "CODES_SIGNED": int(core.codes.signed), "CODES_TEXT": str(core.codes),
        "X_PARAMS": _format_params("X", core.x),
        "OFFSET_W": offset_w, "OFFSET": _signed_literal(core.offset, offset_w),
        "ROM1_BITS": core.rom1.bits, "ROM1_SIGNED": int(core.rom1.signed), "ROM1_WIDTH": rom1_width,
        "ROM1_DEPTH": rom1_depth, "ROM1_TEXT": f"{core.rom1}, layout {layout}",
        "BIAS1_BITS": core.bias1.bits, "BIAS1_SIGNED": int(core.bias1.signed),
        "BIAS1_SHIFT": core.bias1.exp - core.acc1.exp, "BIAS1_TEXT": str(core.bias1),
        "ACC1_PARAMS": _format_params("ACC1", core.acc1),
        "ADDRESS_PARAMS": _format_params("ADDRESS", core.address),
        "ADDRESS_SHIFT": core.acc1.exp - core.address.exp,
        "ROM3_BITS": core.rom3.bits, "ROM3_SIGNED": int(core.rom3.signed), "ROM3_DEPTH": 1 << core.address.bits,
        "ROM3_TEXT": str(core.rom3),
        "ROM2_BITS": core.rom2.bits, "ROM2_SIGNED": int(core.rom2.signed), "ROM2_WIDTH": rom2_width,
        "ROM2_DEPTH": rom2_depth, "ROM2_TEXT": f"{core.rom2}, layout {layout}",
        "BIAS2_BITS": core.bias2.bits, "BIAS2_SIGNED": int(core.bias2.signed),
        "BIAS2_SHIFT": core.bias2.exp - core.acc2.exp, "BIAS2_TEXT": str(core.bias2),
        "ACC2_PARAMS": _format_params("ACC2", core.acc2),
        "CLASS_BITS": core.klass.bits,
        "ROM1_READ": ROM1_READ[layout], "ROM2_READ": ROM2_READ[layout],
        "W1_WORD": W1_WORD[layout], "W2_WORD": W2_WORD[layout],
        "COMPARE": ">" if core.ties == "first" else ">=",
        "TIES_TEXT": ("strictly greater: the lowest index wins a tie" if core.ties == "first"
                      else "greater or equal: the highest index wins a tie"),
    }
    return _fill(CORE_TEMPLATE, values)


# -- the test bench ----------------------------------------------------------------------------

BENCH_TEMPLATE = r"""// @@NAME@@: self-checking test bench of @@STEM@@_core (@@INPUTS@@-@@HIDDEN@@-@@OUTPUTS@@); generated by
// toolchain @@VERSION@@ (toolchain/export/verilog_core.py), do not edit. Not synthesizable.
//
// Run in the folder of the ROM files (they are named relative to it), e.g.
//   iverilog -g2001 -Wall -P@@STEM@@_tb.MAX_SAMPLES=200 -s @@STEM@@_tb -o sim.vvp @@STEM@@_core.v @@STEM@@_tb.v
//   vvp -n sim.vvp +samples=200 [+in=vectors_in.mem] [+out=vectors_out.mem] [+answers=rtl_answers.mem]
//                              [+stall=S] [+idle=I]
// It sends every sample's @@INPUTS@@ words (`+in`, @@BUS_BITS@@-bit bus words, sample 0 first), word 0 with
// in_control = 1, each word held until the core takes it (in_valid & in_ready); the next
// sample's word 0 waits on the bus until the core is ready again (no idle clock unless +idle=I
// asks for I). +stall=S holds in_valid low for S clocks between word 0 and word 1 of each sample.
// While in_valid is 0 the data and control lines are x, so a core that reads them fails.
// Each answer (out_valid = 1) is compared with `+out`; a wrong one prints
//   MISMATCH sample=<n> expected=<class> got=<class>
// and every answer goes to `+answers` (a toolchain memory image: one hex word per line).
// The latency of a sample is the number of clocks from the edge that takes its word 0 to the
// edge at which out_valid is 1 (@@TOTAL@@ for back-to-back words). The last line is
//   RESULT samples=<n> mismatches=<m> cycles=<largest latency> cycles_min=<smallest latency>
// then $finish. A core that stops answering prints TIMEOUT and finishes without RESULT.
`timescale 1ns / 1ps
`default_nettype none

module @@STEM@@_tb;
    parameter MAX_SAMPLES = 65536;        // what the vector memories hold (iverilog -P@@STEM@@_tb.MAX_SAMPLES=N)
    localparam INPUTS = @@INPUTS@@, TOTAL = @@TOTAL@@, BUS_BITS = @@BUS_BITS@@, CLASS_BITS = @@CLASS_BITS@@;
    localparam SHOWN = 50;                // mismatch lines printed at most

    reg clk = 1'b0;
    reg rst = 1'b1;
    reg [BUS_BITS-1:0] in_data;
    reg in_control, in_valid;
    wire in_ready;
    wire [CLASS_BITS-1:0] out_class;
    wire out_valid;

    @@STEM@@_core dut (.clk(clk), .rst(rst), .in_data(in_data), .in_control(in_control), .in_valid(in_valid),
        .in_ready(in_ready), .out_class(out_class), .out_valid(out_valid));

    always #5 clk = ~clk;

    reg [BUS_BITS-1:0]   words    [0:MAX_SAMPLES*INPUTS-1];
    reg [CLASS_BITS-1:0] expected [0:MAX_SAMPLES-1];
    reg [8*4096-1:0] in_file, out_file, answers_file;
    integer samples, stall, idle, fd, n, i;
    integer answered, mismatches, clocks, started_at, latency, latency_min, latency_max, last_event, watchdog;
    reg in_flight;

    task quiet;                            // nothing on the bus
        begin
            in_valid = 1'b0;
            in_control = 1'bx;
            in_data = {BUS_BITS{1'bx}};
        end
    endtask

    initial begin
        quiet;
        answered = 0; mismatches = 0; clocks = 0; started_at = 0; last_event = 0; in_flight = 1'b0;
        latency_min = 0; latency_max = 0;
        if (!$value$plusargs("samples=%d", samples)) begin
            $display("ERROR: +samples=N is required (the number of samples in the vector files)");
            $finish;
        end
        if (!$value$plusargs("in=%s", in_file)) in_file = "vectors_in.mem";
        if (!$value$plusargs("out=%s", out_file)) out_file = "vectors_out.mem";
        if (!$value$plusargs("answers=%s", answers_file)) answers_file = "@@ANSWERS@@.mem";
        if (!$value$plusargs("stall=%d", stall)) stall = 0;
        if (!$value$plusargs("idle=%d", idle)) idle = 0;
        if (samples < 1 || samples > MAX_SAMPLES) begin
            $display("ERROR: +samples=%0d is outside 1..%0d (MAX_SAMPLES)", samples, MAX_SAMPLES);
            $finish;
        end
        watchdog = 4 * TOTAL + 100 + stall;
        $readmemh(in_file, words, 0, samples * INPUTS - 1);
        $readmemh(out_file, expected, 0, samples - 1);
        fd = $fopen(answers_file, "w");
        if (fd == 0) begin
            $display("ERROR: cannot write the answers file %0s", answers_file);
            $finish;
        end
        $fwrite(fd, "// @@MAGIC@@: @@ANSWERS@@, %0d x %0d bits, the classes the RTL core answered, in sample order\n",
                samples, CLASS_BITS);
        @(negedge clk);
        @(negedge clk);
        rst = 1'b0;
        for (n = 0; n < samples; n = n + 1) begin
            for (i = 0; i < INPUTS; i = i + 1) begin
                if (i == 1 && stall > 0) begin
                    quiet;
                    repeat (stall) @(negedge clk);
                end
                in_valid = 1'b1;
                in_control = (i == 0);
                in_data = words[n * INPUTS + i];
                @(posedge clk);
                while (!in_ready) @(posedge clk);      // taken at this edge
                @(negedge clk);
            end
            if (idle > 0) begin
                quiet;
                repeat (idle) @(negedge clk);
            end
        end
        quiet;
    end

    // The monitor sees what the core sees: the values just before each rising edge.
    always @(posedge clk) begin
        clocks = clocks + 1;
        if (!rst) begin
            if (out_valid === 1'b1) begin
                if (!in_flight) begin
                    mismatches = mismatches + 1;
                    $display("MISMATCH sample=%0d expected=none got=%0d (an answer without a sample)", answered, out_class);
                end else begin
                    latency = clocks - started_at;
                    if (answered == 0 || latency < latency_min) latency_min = latency;
                    if (answered == 0 || latency > latency_max) latency_max = latency;
                    if (out_class !== expected[answered]) begin
                        mismatches = mismatches + 1;
                        if (mismatches <= SHOWN)
                            $display("MISMATCH sample=%0d expected=%0d got=%0d", answered, expected[answered], out_class);
                    end
                    $fwrite(fd, "%h\n", out_class);
                    answered = answered + 1;
                    in_flight = 1'b0;
                end
                last_event = clocks;
            end
            if (in_valid === 1'b1 && in_ready === 1'b1 && in_control === 1'b1) begin
                in_flight = 1'b1;
                started_at = clocks;
                last_event = clocks;
            end
            if (answered == samples) begin
                $fclose(fd);
                $display("RESULT samples=%0d mismatches=%0d cycles=%0d cycles_min=%0d",
                         samples, mismatches, latency_max, latency_min);
                $finish;
            end
            if (clocks - last_event > watchdog) begin
                $display("TIMEOUT sample=%0d: no answer within %0d clocks", answered, watchdog);
                $fclose(fd);
                $finish;
            end
        end
    end
endmodule

`default_nettype wire
"""


def render_bench(graph: IntegerGraph, name: str) -> str:
    """The text of `<stem>_tb.v`."""
    core = core_of(graph)
    values = {"NAME": name, "STEM": source_headers.file_stem(name), "VERSION": __version__,
              "INPUTS": core.inputs, "HIDDEN": core.hidden, "OUTPUTS": core.outputs,
              "TOTAL": core.schedule["total"], "BUS_BITS": core.bus_bits, "CLASS_BITS": core.klass.bits,
              "MAGIC": MAGIC, "ANSWERS": ANSWERS_NAME}
    return _fill(BENCH_TEMPLATE, values)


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
