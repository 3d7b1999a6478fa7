"""The gate: a stage fails the build when the figure it delivers falls.

A recipe's `gate` section sets the lowest accepted value of the delivered figure and its
largest drop from a reference: verify's deployed (bit-true) figure against the float
model's (the MLP's accuracy, the detector's mAP@0.5 or mAP@[.5:.95], through the shared
deployment stage), and prune's mAP@0.5 of the pruned detector against the trained one.
`check_metric` returns the one-line reason the gate fails, or None.
"""

from __future__ import annotations


def check_metric(name: str, value: float, reference_name: str, reference: float, minimum: float,
                 minimum_key: str, max_drop: float, max_drop_key: str = "gate.max_drop") -> str | None:
    if value < minimum:
        return f"{name} {value:.4f} is below {minimum_key} {minimum}"
    drop = reference - value
    if drop > max_drop + 1e-12:
        return (f"{name} {value:.4f} is {drop:.4f} below {reference_name} {reference:.4f}, "
                f"more than {max_drop_key} {max_drop}")
    return None
