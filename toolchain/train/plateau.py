"""The stop rule every training loop shares: stop when the validation score stops improving.

A validation check improves when its score beats the reference by more than `min_delta` (in
the score's own units: mAP@0.5 for the detector, the validation loss for the MLP; higher or
lower is better as `higher` says); the reference is then that score. After `patience`
checks in a row without an improvement the run stops ("plateau"); else it runs to its
budget ("budget": the epoch count, or the images-seen budget turned into epochs). A run
with no validation check at all stops at its budget too ("no validation").

The rule reads only the list of check scores (None where an epoch had no check), which the
checkpoints keep, so a resumed run decides exactly as the straight run did. Which weights a
run ends with is the loops' business: the best score's (strictly better), not the last
reference's.
"""

from __future__ import annotations

from dataclasses import dataclass

REASONS = ("plateau", "budget", "no validation")


@dataclass(frozen=True)
class Plateau:
    patience: int = 0          # checks without an improvement before the run stops; 0: never early
    min_delta: float = 0.0     # how much a check must beat the reference by to count as an improvement
    higher: bool = True        # higher scores are better (mAP); False for a loss

    def improves(self, score: float, reference: float) -> bool:
        return score - reference > self.min_delta if self.higher else reference - score > self.min_delta

    def checks_since_improvement(self, scores: list) -> int:
        """Checks after the last improving one (the first check always improves)."""
        reference, since = None, 0
        for score in scores:
            if score is None:
                continue
            if reference is None or self.improves(score, reference):
                reference, since = score, 0
            else:
                since += 1
        return since

    def stops(self, scores: list) -> bool:
        """True once the last `patience` checks have not improved (never with patience 0)."""
        return self.patience > 0 and self.checks_since_improvement(scores) >= self.patience

    def reason(self, scores: list) -> str:
        """Why a finished run stopped: one of REASONS."""
        if all(score is None for score in scores):
            return "no validation"
        return "plateau" if self.stops(scores) else "budget"
