"""Compression of a trained detector (seed 001's TYDET): pure model edits, each a function
from a model (cfg sections + weights) to a new, smaller one.

    degrade.py   drop [yolo] heads and the branches that only feed them, weights kept
    bn_prune.py  remove conv channels by their batch-norm scale and shift (a, b), weights sliced
"""
