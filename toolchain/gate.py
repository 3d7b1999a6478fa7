"""The accuracy gate: a stage fails the build when the figure it delivers falls.

A recipe's `gate` section sets the lowest accepted value of the delivered figure and its
largest drop from a reference: the MLP's deployed (bit-true) accuracy against float, the
pruned detector's mAP@0.5 against the trained model. `check_metric` returns the one-line
reason the gate fails, or None.
"""

from __future__ import annotations


def check_metric(name: str, value: float, reference_name: str, reference: float, minimum: float,
                 minimum_key: str, max_drop: float) -> str | None:
    if value < minimum:
        return f"{name} {value:.4f} is below {minimum_key} {minimum}"
    drop = reference - value
    if drop > max_drop + 1e-12:
        return (f"{name} {value:.4f} is {drop:.4f} below {reference_name} {reference:.4f}, "
                f"more than gate.max_drop {max_drop}")
    return None


def check(report: dict, gate) -> str | None:
    """The chain-code gate: deployed accuracy against the float network's."""
    return check_metric("deployed accuracy", report["deployed_accuracy"], "float", report["float_accuracy"],
                        gate.min_deployed_accuracy, "gate.min_deployed_accuracy", gate.max_drop)
