"""Seed 000's multilayer perceptron: slope codes in, one linear output per class, argmax.

16 inputs, 32 tan-sigmoid hidden neurons and 4 linear outputs in the paper; all sizes come
from the recipe. The inputs are the integer codes as they travel on the hardware's input
bus; the network first maps code c of `levels` values to (c - levels/2) / (levels/2) in
[-1, 1), which in hardware is only the code's top bit inverted and read as two's complement.

`arch()` returns the plain description saved beside the weights in a checkpoint, so a
checkpoint rebuilds its network without pickled code (`torch.load(weights_only=True)`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from toolchain.models import mlp_arch

ACTIVATIONS = {name: getattr(torch, function) for name, function in mlp_arch.ACTIVATIONS.items()}


class MLP(nn.Module):
    def __init__(self, inputs: int, hidden: int, outputs: int, levels: int, activation: str = "tansig"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; expected one of {', '.join(ACTIVATIONS)}")
        self.inputs, self.hidden_size, self.outputs = inputs, hidden, outputs
        self.levels, self.activation = levels, activation
        self.hidden = nn.Linear(inputs, hidden)
        self.output = nn.Linear(hidden, outputs)

    def scale_codes(self, codes: torch.Tensor) -> torch.Tensor:
        half = self.levels / 2
        return (codes.to(self.hidden.weight.dtype) - half) / half

    def forward(self, codes: torch.Tensor) -> torch.Tensor:
        return self.output(ACTIVATIONS[self.activation](self.hidden(self.scale_codes(codes))))

    def arch(self) -> dict:
        return {"kind": "mlp", "inputs": self.inputs, "hidden": self.hidden_size, "outputs": self.outputs,
                "levels": self.levels, "activation": self.activation}

    @classmethod
    def from_arch(cls, arch: dict) -> "MLP":
        return cls(arch["inputs"], arch["hidden"], arch["outputs"], arch["levels"], arch["activation"])


def nguyen_widrow_(layer: nn.Linear, generator: torch.Generator) -> None:
    """Nguyen-Widrow initialisation of a sigmoid layer fed inputs in [-1, 1] (MATLAB's initnw).

    Each neuron's weight vector gets length 0.7 * H^(1/I) in a random direction and its
    bias is spread uniformly over the same range, so the active regions of the H neurons
    tile the input space instead of piling up near the origin.
    """
    hidden, inputs = layer.weight.shape
    beta = 0.7 * hidden ** (1.0 / inputs)
    with torch.no_grad():
        w = torch.rand(hidden, inputs, generator=generator) * 2 - 1
        layer.weight.copy_(beta * w / w.norm(dim=1, keepdim=True))
        layer.bias.copy_((torch.rand(hidden, generator=generator) * 2 - 1) * beta)


def small_uniform_(layer: nn.Linear, generator: torch.Generator) -> None:
    """U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases (PyTorch's nn.Linear range)."""
    bound = 1 / math.sqrt(layer.weight.shape[1])
    with torch.no_grad():
        layer.weight.copy_((torch.rand(layer.weight.shape, generator=generator) * 2 - 1) * bound)
        layer.bias.copy_((torch.rand(layer.bias.shape, generator=generator) * 2 - 1) * bound)


def build(arch: dict, init: str, seed: int) -> MLP:
    """A freshly initialised network; the same seed gives the same weights on every machine."""
    model = MLP.from_arch(arch)
    generator = torch.Generator().manual_seed(seed)
    if init == "nguyen_widrow":
        nguyen_widrow_(model.hidden, generator)
    elif init == "uniform":
        small_uniform_(model.hidden, generator)
    else:
        raise ValueError(f"unknown init {init!r}")
    small_uniform_(model.output, generator)
    return model
