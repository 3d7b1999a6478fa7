"""The accuracy gate: the verify stage fails the build when deployed accuracy falls.

A recipe's `gate` section sets the lowest deployed (bit-true) accuracy and the largest drop
from float; `check` returns the one-line reason the gate fails, or None.
"""

from __future__ import annotations


def check(report: dict, gate) -> str | None:
    deployed, floating = report["deployed_accuracy"], report["float_accuracy"]
    if deployed < gate.min_deployed_accuracy:
        return f"deployed accuracy {deployed:.4f} is below gate.min_deployed_accuracy {gate.min_deployed_accuracy}"
    drop = floating - deployed
    if drop > gate.max_drop + 1e-12:
        return f"deployed accuracy {deployed:.4f} is {drop:.4f} below float {floating:.4f}, more than gate.max_drop {gate.max_drop}"
    return None
