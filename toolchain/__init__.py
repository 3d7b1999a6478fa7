"""toolchain: small neural networks from training to FPGA hardware files.

Recipes (YAML) drive the commands data, train, eval and run; see README.md.
"""

__version__ = "0.1.0"
