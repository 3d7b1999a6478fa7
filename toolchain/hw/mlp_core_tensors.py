"""The MLP core's integer graph by name: its ops, tensors and parameters (hw/mlp_core.py builds it).

Torch-free, so that a recipe's schema names what `quantize.tensors` may override without
loading the graph builder.
"""

OPS = ("offset", "dense", "requantize", "lut", "dense", "argmax")   # the core's op kinds, in order
TENSORS = ("codes", "x", "acc1", "address", "h", "acc2", "class")
PARAMS = ("rom1", "bias1", "rom3", "rom2", "bias2")
# What `quantize.tensors.<name>` may override. The input formats follow from input_bits,
# ROM3 holds words of h's format, and an accumulator's exponent is input + weight.
OVERRIDABLE = ("rom1", "bias1", "acc1", "address", "h", "rom2", "bias2", "acc2")
DERIVED_EXPONENTS = ("acc1", "acc2")
