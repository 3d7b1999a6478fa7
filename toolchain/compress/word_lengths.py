"""Per-layer word lengths under an accuracy budget: a greedy search over a quantize cascade.

The quantize stage runs `search` where the recipe asks (`quantize.search.budget`): each
layer's weight and feature-map word lengths are narrowed, one layer and one quantity at a
time, while the deployed figure (measured by the family's `score` on a graph built with the
trial cascade) stays within the budget of the float model's. Layers go widest memory first
(the most weight words, then the largest maps), so the bits that cost the most block RAM
are tried first; a quantity stops narrowing at its first width that falls below the floor
(a narrower one is not tried). The result is an ordinary `quantize.layers` cascade: every
layer's chosen bits written as its own entry, which a user can read, edit and paste into a
recipe.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

KEYS = ("weight_bits", "activation_bits")


@dataclass
class Search:
    layers: dict[str, dict[str, int]]           # the chosen cascade: layer name -> {weight_bits, activation_bits}
    trials: list[dict] = field(default_factory=list)   # every trial: layer, key, bits, figure, kept


def search(start: dict[str, dict[str, int]], words: dict[str, dict[str, int]], widths: list[int],
           score: Callable[[dict], float], floor: float, on_trial: Callable[[dict], None] | None = None) -> Search:
    """Greedy narrowing from `start` (layer -> its resolved bits of each of KEYS); `words` (layer ->
    how many words each quantity holds) orders the layers; a trial is kept where
    score(cascade) >= floor."""
    chosen = {name: dict(bits) for name, bits in start.items()}
    found = Search(chosen)
    for key in KEYS:
        for name in sorted(chosen, key=lambda n: (-words[n][key], n)):
            for bits in sorted((b for b in widths if b < chosen[name][key]), reverse=True):
                trial = {n: dict(b) for n, b in chosen.items()}
                trial[name][key] = bits
                figure = score(trial)
                row = {"layer": name, "key": key, "bits": bits, "figure": figure, "kept": figure >= floor}
                found.trials.append(row)
                if on_trial is not None:
                    on_trial(row)
                if not row["kept"]:
                    break
                chosen[name][key] = bits
    return found


def memory_bits(bits: dict[str, dict[str, int]], words: dict[str, dict[str, int]]) -> dict[str, int]:
    """The block-RAM bits of each quantity: words x word length, summed over the layers."""
    return {key: sum(words[name][key] * bits[name][key] for name in bits) for key in KEYS}
