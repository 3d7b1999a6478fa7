"""Seed 002's threshold classifier as the integer graph the FPGA runs, and its feature bus.

    features   F unsigned words of `feature_bits` bits, exponent 0, on the bus in the order
               of `features.fruit_dataset.FEATURES` (hue in degrees, saturation and value
               0..255, roundness 1..256, eccentricity and body ratio in `fraction_bits`)
    vote       interval_votes: per kind, how many features lie in its trained interval;
               the bounds are the threshold ROMs `threshold_low` and `threshold_high`,
               (kinds, F) words of the feature format; hue's interval may wrap through 0
    class      argmax of the votes, ties to the lowest kind (a priority encoder)
or, with the rule "nearest" (`models.threshold_classifier`):
    distances  interval_distance: per kind, the steps outside each interval times the weight
               ROM `threshold_weight` (about 2^10 / the interval's width), summed, times the
               number of kinds plus the kind's rank by name (ROM `class_rank`: all keys differ)
    class      argmin of the distances: the nearest kind, whatever order the kinds are listed in

The trained intervals are integers already, so quantizing loses nothing: a bound below 0
becomes 0 and one above the largest word becomes the largest word, and a feature value
above the largest word is sent as the largest word (`feature_words`). The graph then
decides exactly as `models.threshold_classifier.predict` on every value the bus can carry
(the pipeline trains and predicts on bus words, so the "nearest" rule's distances are the
hardware's too).

The front end's settings and constants (luma weights, threshold rule, erosion counts,
perimeter constant, light normalisation) go into the graph's `front_end` description, so
the exported manifest and headers tell the hardware engineer everything between the camera
and the feature bus, not only the classifier.
"""

from __future__ import annotations

import numpy as np

from toolchain.features import fruit_vision
from toolchain.features.fruit_dataset import FEATURES, FrontEnd
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.fixedpoint.ops import interval_distance
from toolchain.models import threshold_classifier as tc
from toolchain.models.threshold_classifier import HUE, Intervals

_FOREGROUND = ("Y' = Y, or with smooth 1 the 3x3 sum of Y (zero outside the frame), for frame and background alike; "
               "difference: |Y'_f - Y'_b| * 256 > threshold * Y'_b; shadow (shadow_depth > 0): Y'_f < Y'_b, "
               "(Y'_b - Y'_f) * 256 <= shadow_depth * Y'_b and not chromatic at shadow_chroma on (2 shadow_radius + 1)^2 "
               "sums; chromatic at t: on 3x3 sums (zero outside the frame) F, B of R, G, B some channel c has |F_c sum(B) - B_c sum(F)| * 256 > t * B_c sum(F); foreground = "
               "(difference and not shadow) or (colour > 0 and chromatic at colour)")
_RECLAIM = ("with reclaim > 0, before the separation: label the cleaned mask's 8-connected regions (raster order), "
            "and per region L its chromaticity shift v_L,c = round(4096 (F_c sum(B) - B_c sum(F)) / (sum(F) sum(B))) "
            "(halves up; F, B the frame's and background's sums of R, G, B over the region); then `reclaim` steps: a "
            "pixel of the difference test's foreground outside the mask and without a label, with L the lowest label "
            "among its 8 neighbours before the step, takes L when 8192 sum_c v_L,c (f_c sum(b) - b_c sum(f)) >= "
            "|v_L|^2 sum(f) sum(b) and v_L is not zero (f, b its 3x3 sums of R, G, B, zero outside the frame: its "
            "chromaticity nearer the region's than the background's); the cleaned mask is then every labelled pixel")
_SEPARATION = {
    "dynamics": ("erode the cleaned mask level by level up to `separation` levels (distance octagon: the 4-neighbour "
                 "cross and the 3x3 square in turn; square: 3x3 only); the 8-connected components of the levels form a "
                 "tree; an only child is followed, and where a component splits each child lasting at least `dynamic` "
                 "more levels and reaching level `core` is a fruit of its own; a component with no such child is a "
                 "marker (numbered in raster "
                 "order). Markers are flooded back from the deepest level down: at each level its markers are placed and "
                 "every label grows within that level's mask by 3x3 steps (an unlabelled pixel takes the lowest label "
                 "among its 8 neighbours) until nothing changes"),
    "depth": ("erode the cleaned mask `separation` times, label the cores, grow each core back `separation` 3x3 steps "
              "inside the cleaned mask (a pixel takes a labelled 8-neighbour's label; of several, the lowest)"),
}
_JOIN = ("after the separation (split dynamics, join > 0): within each 8-connected object of the cleaned mask, "
         "every pair of labels a, b with two pixels side by side (4-neighbours) is joined when 100 n >= join * "
         "min(d_a, d_b) and |hue_a - hue_b| (around 360) <= join_hue, |S_a - S_b| <= join_saturation, |V_a - V_b| <= "
         "join_value, where d_L is the deepest erosion level of label L's pixels and n the largest, over the side-by-side "
         "pixel pairs of a and b, of the smaller of their two levels (levels as the separation erodes, counted from 1 "
         "at the mask itself, up to 254 levels, not limited by `separation`), and hue, S, V are each label's colour as `colour` and "
         "`hsv` compute it; joined pairs chain (transitively); the joined labels are renumbered in raster order of "
         "their first pixel and every feature is summed again over them")
_COLOUR = ("per object the sums of R, G, B of the frame and of the background over its interior (its pixels less "
           "`rim` outer rings; all of them when nothing is left); light platform: c = clamp(round(sum_frame_c * "
           "platform_c * Bo_c / (sum_background_c * Fo_c)), 0, 255) with Bo, Fo the sums of background and frame "
           "over the pixels neither foreground nor in the cleaned mask (drift outside; 1 with drift none); light none: c = (sum_frame_c "
           "+ n / 2) / n over the n interior pixels")


def feature_format(bits: int) -> Fixed:
    """The classifier's words: unsigned integers (exponent 0), saturating."""
    return Fixed(bits, 0, signed=False, rounding="floor", overflow="saturate")


def feature_words(values: np.ndarray, bits: int) -> np.ndarray:
    """Feature values (N, F) as bus words: clamped to 0 .. 2^bits - 1."""
    return np.clip(np.asarray(values, np.int64), 0, (1 << bits) - 1)


def front_end(front: FrontEnd) -> dict:
    """Everything the FPGA computes from the two frames to the feature bus, as numbers and rules."""
    fields = {name: (list(value) if isinstance(value, tuple) else value) for name, value in vars(front).items()}
    return {
        "settings": fields,
        "luma": "Y = (77 R + 150 G + 29 B + 128) >> 8",
        "foreground": _FOREGROUND,
        "morphology": "3x3 erosion `erosions` times, then 3x3 dilation `dilations` times (outside the frame is "
                      "background)",
        "reclaim": _RECLAIM if front.reclaim else "none",
        "separation": _SEPARATION[front.split] if front.separation else "none: the plain objects",
        "join": _JOIN if front.join and front.split == "dynamics" and front.separation else "none",
        "objects": "8-connected regions numbered in raster order of their first pixel; fewer than min_area pixels "
                   "dropped",
        "perimeter": f"L = cracks * {fruit_vision.PI_OVER_4} (pi/4 in 8 fraction bits; cracks = pixel edges "
                     f"between the object and anything else)",
        "roundness": f"O = clamp(({fruit_vision.FOUR_PI} * S * 65536 + L^2 / 2) / L^2, 1, 256)   (4 pi in 8 "
                     f"fraction bits; 256 = 1.0)",
        "axes": "H, W = isqrt(8 l * 4^f / S^2), l = S^2-scaled central second moments' eigenvalues (module "
                "features.fruit_vision)",
        "ratio": "f = (H * 2^f + W / 2) / W",
        "eccentricity": "e = (isqrt(H^2 - W^2) * 2^f + H / 2) / H",
        "colour": _COLOUR,
        "hsv": "max, min, delta = max - min; V = max; S = (255 delta + max/2) / max; H = 60 (G-B)/delta (max R), "
               "120 + 60 (B-R)/delta (max G), 240 + 60 (R-G)/delta (max B), rounded half up, mod 360",
        "bus": [f"word {i}: {name}" for i, name in enumerate(FEATURES)],
    }


def build_graph(intervals: Intervals, front: FrontEnd, feature_bits: int) -> IntegerGraph:
    """The classifier's graph: feature words -> interval votes -> priority-encoded kind (rule
    "priority"), or -> interval distances -> the nearest kind (rule "nearest")."""
    if list(intervals.features) != list(FEATURES):
        raise ValueError(f"intervals over {intervals.features}, the bus carries {list(FEATURES)}")
    fmt = feature_format(feature_bits)
    kinds, count = len(intervals.classes), len(FEATURES)
    low = feature_words(intervals.low, feature_bits)
    high = feature_words(intervals.high, feature_bits)
    class_bits = max(1, int(kinds - 1).bit_length())
    tensors = {"features": Tensor(fmt, (count,)), "class": Tensor(feature_format(class_bits), ())}
    params = {"threshold_low": Param(fmt, low), "threshold_high": Param(fmt, high)}
    notes = {"threshold_low": "lowest value of each kind's interval, row = kind, field = feature",
             "threshold_high": "highest value of each kind's interval (hue: below low = through 0)"}
    wrap = [FEATURES.index(HUE)]
    if intervals.rule == "nearest":
        clipped = Intervals(intervals.classes, intervals.features, low, high, intervals.rule)
        weight = tc.weights(clipped)
        params["threshold_weight"] = Param(feature_format(max(1, int(weight.max()).bit_length())), weight)
        notes["threshold_weight"] = (f"each interval's weight, max(1, round(2^{tc.WEIGHT_SHIFT} / width)): a step "
                                     f"outside it costs this much distance")
        params["class_rank"] = Param(feature_format(class_bits), tc.ranks(intervals.classes))
        notes["class_rank"] = "each kind's place when the names are sorted: of equal distances the first name wins"
        op = Op("distance", interval_distance.KIND, ["features"], "distances",
                {"low": "threshold_low", "high": "threshold_high", "weight": "threshold_weight", "rank": "class_rank"},
                {"wrap": wrap, "period": tc.HUE_PERIOD})
        largest = interval_distance.largest_key(op, Tensor(fmt, (count,)), low, weight)
        tensors["distances"] = Tensor(feature_format(max(1, largest.bit_length())), (kinds,))
        ops = [op, Op("decide", "argmin", ["distances"], "class")]
    else:
        tensors["votes"] = Tensor(feature_format(max(1, int(count).bit_length())), (kinds,))
        ops = [Op("vote", "interval_votes", ["features"], "votes",
                  {"low": "threshold_low", "high": "threshold_high"}, {"wrap": wrap}),
               Op("decide", "argmax", ["votes"], "class", attrs={"ties": "first"})]
    meta = {
        "family": "fruit_sorter", "classes": list(intervals.classes), "features": list(FEATURES),
        "rule": intervals.rule, "class_codes": {kind: i for i, kind in enumerate(intervals.classes)},
        "param_notes": notes, "front_end": front_end(front),
    }
    graph = IntegerGraph(["features"], ["class"], tensors, params, ops, meta)
    problem = graph.check()
    if problem:
        raise ValueError(problem)
    return graph
