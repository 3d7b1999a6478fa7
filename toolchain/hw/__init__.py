"""The circuits: for each family, the hardware its network is quantized for.

Where a trained float network meets the integer ops (`fixedpoint/ops/`): each builder turns a
family's model into the integer graph its circuit runs, so the quantize stage calls one of
them, and the rest describe what that circuit needs or costs.

    mlp_core.py             seed 000's serial-MAC MLP core: its graph from a trained MLP, its clock schedule
    darknet_accelerator.py  seed 001's CNN accelerator: the graph of a Darknet model (Winograd, fused pools)
    fruit_classifier.py     seed 002's threshold classifier: its graph and its feature bus
    rom_layout.py           how a parameter's words sit in a ROM (flat, or the paper's blocks)
    accelerator_cost.py     seed 001's accelerator per layer: multiplications, words, cycles, FPS
    rtl_simulation.py       the exported Verilog core run in Icarus Verilog
"""
