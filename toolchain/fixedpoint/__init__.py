"""Fixed-point arithmetic: the format type, exponent search, the integer graph and its engine.

Nothing here knows about training or file formats: quantize builds graphs, export writes
them, verify reads them back and runs the engine.
"""
