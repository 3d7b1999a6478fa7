"""Fixed-point arithmetic: the format type, exponent search, the integer graph, its ops and engine.

Nothing here knows about training or file formats: quantize builds graphs, export writes
them, verify reads them back and runs the engine. Each op kind is one module of `ops/`.
"""
