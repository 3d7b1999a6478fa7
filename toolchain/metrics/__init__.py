"""Figures of merit from predictions and labels alone, shared by train, eval and verify.

No model and no image is read here (that is `evaluation/`, which runs a model over a dataset
and calls these), so a float model and its fixed-point twin are scored by the same code.
"""
