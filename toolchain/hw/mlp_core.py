"""Seed 000's MLP core as a hardware model: the integer graph of a trained MLP, and its timing.

The core (de la Fuente et al. 2010, section IV-B):
  - the input codes arrive one per clock on the 8-bit bus (5 bits used); the core reads a
    code c of `levels` = 2^input_bits values as the signed word c - levels/2 (its top bit
    inverted), the integer form of the network's input scaling;
  - 32 hidden MACs, each pre-loaded with its bias, multiply the input by its weight from
    ROM1 (512 x 12 bits: 16 blocks of 32, one block per input) and accumulate;
  - each accumulator is shifted and saturated into the 8-bit address of ROM3 (256 x 8 bits),
    which holds the pre-computed tan-sigmoid;
  - a 32-to-1 multiplexer feeds the 32 hidden values serially to 4 output MACs, pre-loaded
    with their biases, with weights from ROM2 (128 x 8 bits: 32 blocks of 4);
  - a max circuit turns the 4 sums into the 2-bit class code; on a tie the lower class
    index wins (a comparator that replaces the running maximum only when strictly greater).

Every exponent is chosen by dynamic fixed point (`fixedpoint.exponents`): weights and biases
on their own values, the ROM3 address and the activations on calibration data, with the
upstream layers already quantized so each choice sees the errors before it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from toolchain.errors import UserError
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.exponents import best_exponent
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.hw.mlp_core_tensors import DERIVED_EXPONENTS, OVERRIDABLE, PARAMS
from toolchain.models.mlp import ACTIVATIONS, MLP

BUS_BITS = 8


def bus(inputs: int, input_bits: int, class_bits: int) -> dict:
    """The core's interface words: how a sample arrives and how its answer leaves."""
    return {
        "input": {"width": BUS_BITS, "code_bits": [input_bits - 1, 0],
                  "unused_bits": f"{BUS_BITS - 1}..{input_bits} are 0" if input_bits < BUS_BITS else "none",
                  "words_per_sample": inputs,
                  "word_order": f"input 0 first, then 1, ... {inputs - 1}; the words of one sample back to back, "
                                "samples one after another",
                  "control": "the FSL control bit is 1 with word 0 of each sample and 0 with the others "
                             "(a word with control 1 always starts a new sample)",
                  "handshake": "a word is taken at a clock edge where valid and ready are both 1; ready is 1 "
                               "while idle and while a sample's words arrive, 0 from its last word until the "
                               "class is out",
                  "reset": "synchronous, active high"},
        "output": {"width": class_bits, "bits": [class_bits - 1, 0],
                   "meaning": "the class index (meta.classes order), valid for one clock"},
    }


def cycles(inputs: int, hidden: int) -> dict:
    """Clock cycles of the schedule: each MAC layer takes one cycle per input plus one to fill
    the multiply-accumulate pipeline; ROM3 and the max circuit take one each."""
    layer1, rom3, layer2, maximum = inputs + 1, 1, hidden + 1, 1
    return {"layer1": layer1, "rom3": rom3, "layer2": layer2, "max": maximum,
            "total": layer1 + rom3 + layer2 + maximum}


def build_graph(model: MLP, calibration_codes: np.ndarray, hardware, quantize, classes: list[str]) -> IntegerGraph:
    """Quantize a trained MLP into the core's integer graph.

    `hardware` is the recipe's word lengths, `quantize` its rounding/overflow defaults, error
    norm and per-tensor overrides (`quantize.tensors.<name>`: rounding, overflow, exp).
    """
    levels = model.levels
    if levels != 1 << hardware.input_bits:
        raise UserError(f"hardware.input_bits={hardware.input_bits} carries {1 << hardware.input_bits} codes, "
                        f"but the network was trained on features.levels={levels}")
    unknown = set(quantize.tensors) - set(OVERRIDABLE)
    if unknown:
        raise UserError(f"quantize.tensors: {sorted(unknown)[0]!r} has no format of its own to override; "
                        f"the core's are {', '.join(OVERRIDABLE)}")
    for name in DERIVED_EXPONENTS:
        if quantize.tensors.get(name, {}).get("exp") is not None:
            raise UserError(f"quantize.tensors.{name}.exp: an accumulator's exponent is its input's plus its "
                            f"weights'; set theirs instead")
    w1 = model.hidden.weight.detach().double().numpy().T        # (inputs, hidden): one block per input
    b1 = model.hidden.bias.detach().double().numpy()
    w2 = model.output.weight.detach().double().numpy().T        # (hidden, outputs)
    b2 = model.output.bias.detach().double().numpy()
    activation = ACTIVATIONS[model.activation]
    norm = quantize.norm

    def fmt(name: str, bits: int, values=None, exp=None) -> Fixed:
        """The format of one tensor: recipe defaults, then its override, then the exponent."""
        own = quantize.tensors.get(name, {})
        base = Fixed(bits, 0, True, own.get("rounding") or quantize.rounding, own.get("overflow") or quantize.overflow)
        if own.get("exp") is not None:
            return base.with_(exp=own["exp"])
        return base.with_(exp=exp if exp is not None else best_exponent(values, base, norm))

    def param(name: str, bits: int, values: np.ndarray) -> Param:
        f = fmt(name, bits, values)
        return Param(f, f.quantize(values)[0])

    codes_fmt = Fixed(hardware.input_bits, 0, signed=False, rounding="floor", overflow="saturate")
    x_fmt = Fixed(hardware.input_bits, hardware.input_bits - 1, rounding="floor", overflow="saturate")
    params = {"rom1": param("rom1", hardware.rom1_bits, w1), "bias1": param("bias1", hardware.bias1_bits, b1),
              "rom2": param("rom2", hardware.rom2_bits, w2), "bias2": param("bias2", hardware.bias2_bits, b2)}
    acc1_fmt = fmt("acc1", hardware.acc1_bits, exp=x_fmt.exp + params["rom1"].format.exp)
    tensors = {"codes": Tensor(codes_fmt, (model.inputs,)), "x": Tensor(x_fmt, (model.inputs,)),
               "acc1": Tensor(acc1_fmt, (model.hidden_size,))}
    ops = [Op("centre", "offset", ["codes"], "x", attrs={"offset": levels // 2}),
           Op("hidden", "dense", ["x"], "acc1", {"weight": "rom1", "bias": "bias1"})]

    # Calibrate the ROM3 address on the quantized hidden sums of the training codes.
    partial = IntegerGraph(["codes"], ["acc1"], tensors, params, ops)
    acc1 = acc1_fmt.to_float(engine.run(partial, {"codes": calibration_codes}).words("acc1"))
    address_fmt = fmt("address", hardware.lut_address_bits, acc1)
    address_values = address_fmt.to_float(address_fmt.from_unsigned(np.arange(1 << hardware.lut_address_bits)))
    h_fmt = fmt("h", hardware.lut_bits, activation(torch.from_numpy(acc1)).numpy())
    params["rom3"] = Param(h_fmt, h_fmt.quantize(activation(torch.from_numpy(address_values)).numpy())[0])
    acc2_fmt = fmt("acc2", hardware.acc2_bits, exp=h_fmt.exp + params["rom2"].format.exp)
    class_fmt = Fixed(max(1, math.ceil(math.log2(model.outputs))), 0, signed=False, rounding="floor")
    tensors.update({"address": Tensor(address_fmt, (model.hidden_size,)), "h": Tensor(h_fmt, (model.hidden_size,)),
                    "acc2": Tensor(acc2_fmt, (model.outputs,)), "class": Tensor(class_fmt, ())})
    ops += [Op("shift", "requantize", ["acc1"], "address"),
            Op("sigmoid", "lut", ["address"], "h", {"table": "rom3"}, {"function": model.activation}),
            Op("output", "dense", ["h"], "acc2", {"weight": "rom2", "bias": "bias2"}),
            Op("max", "argmax", ["acc2"], "class", attrs={"ties": "first"})]
    params = {name: params[name] for name in PARAMS}
    n, hidden, outputs = model.inputs, model.hidden_size, model.outputs
    notes = {
        "rom1": f"hidden weights, {n} blocks of {hidden}: flat address i*{hidden}+j (blocked: word i, "
                f"neuron j at bits j*{params['rom1'].format.bits}) is the weight from input i to hidden neuron j",
        "bias1": f"hidden biases, pre-loaded into the {hidden} MACs (aligned to acc1 by a shift)",
        "rom3": f"{model.activation} table: address = the bit pattern of the shifted hidden sum "
                f"(0..{(1 << (address_fmt.bits - 1)) - 1} for sums >= 0, then the negative ones)",
        "rom2": f"output weights, {hidden} blocks of {outputs}: flat address j*{outputs}+k (blocked: word j) "
                f"is the weight from hidden neuron j to output k",
        "bias2": f"output biases, pre-loaded into the {outputs} MACs",
    }
    meta = {"network": model.arch(), "classes": list(classes), "cycles": cycles(n, hidden),
            "bus": bus(n, hardware.input_bits, class_fmt.bits), "param_notes": notes}
    return IntegerGraph(["codes"], ["class"], tensors, params, ops, meta)
