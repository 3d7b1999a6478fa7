"""Test vectors for the MLP core's HDL test bench, chosen so that they catch real mistakes.

The first N test-split samples make a weak test bench: they are a few shapes, nothing
saturates, no two outputs tie, so a core built from a plausible misreading of the hardware
contract (a ROM read upside down, the wrong rounding, wrap instead of saturate, the tie
rule reversed) answers them all correctly. This module says which misreadings those are and
chooses vectors that tell each of them from the true core.

The mistakes and their equivalence proofs are `hardware_mutants`.

`choose(graph, samples, rng_seed, budget)` returns the vectors to export (the given samples
first, then at most `budget` added vectors) and the coverage report for the export's
metrics.json (`report` computes the same for any vectors). The added vectors come from a
search for what random inputs rarely give:
  - a random population (every input, for a core with few);
  - for each hidden neuron, the two vectors that drive its sum highest and lowest (each code
    at an end, chosen by the sign of its weight), so every neuron's address saturates at both
    ends where it can;
  - local search on single codes (a tabu walk along the decision boundary, then a polish over
    two-code neighbours) that drives the top-two margin of the output sums to 0 (exact ties,
    which the tie rule needs) and 1..NEAR_TIE LSB (which +-1 LSB mistakes such as a bias
    rounding need);
  - the same search aimed at each mutant still uncaught, on its own objective: the margin by
    which the mutant still answers the true class, driven to <= 0;
  - one vector per class the samples lack.
A greedy set cover over all candidates picks the vectors that catch what the samples miss;
then come the ties, near-ties, class vectors and saturating vectors, up to the budget.
Everything is deterministic for a seed. On the paper's 16-32-4 core it takes well under a
second; it runs the engine on one torch thread (restored afterwards), since on batches of a
few thousand vectors a second thread costs more than it saves.

A vector catches a mutant when the mutant's class differs from the true core's class on it.
"""

from __future__ import annotations

import numpy as np

from toolchain.export.hardware_mutants import (CoreOps, Mutant, Runner, address_reach, core_ops, every_input,
                                               mutants, one_thread)
from toolchain.fixedpoint.graph import IntegerGraph

NEAR_TIE = 2            # a near-tie: the two largest output sums differ by 1..NEAR_TIE LSB
TIES_WANTED = 4         # exact ties and near-ties added (each), when the search finds them
POPULATION = 2048       # random code vectors of the search
SEARCH_STARTS = 8       # parallel local searches per goal
SEARCH_STEPS = 40       # coordinate steps per local search
TABU = 3                # a local search leaves an input it just changed alone for this many steps
SEARCH_ROUNDS = 4       # rounds of local searches (fresh starts) before a goal is given up
POLISH = 40000          # two-code neighbours tried around the best vectors of a local search


def _margin_for(keys: np.ndarray, target: np.ndarray, ties: str) -> np.ndarray:
    """Per vector, min over the other classes j of keys[target] - keys[j], plus 1 where a tie
    with j would go to target: >= 1 where the max circuit answers `target`, <= 0 where not."""
    n, outputs = keys.shape
    rows = np.arange(n)
    index = np.arange(outputs)[None, :]
    target_wins_tie = (index > target[:, None]) if ties == "first" else (index < target[:, None])
    lead = keys[rows, target][:, None] - keys + target_wins_tie.astype(np.int64)
    lead[rows, target] = np.iinfo(np.int64).max
    return lead.min(axis=1)


def _top_two_margin(keys: np.ndarray) -> np.ndarray:
    """The largest output sum minus the second largest: 0 is an exact tie."""
    ordered = np.sort(keys, axis=1)
    return ordered[:, -1] - ordered[:, -2]


# -- the search ----------------------------------------------------------------------------

def _neighbours(current: np.ndarray, levels: int) -> np.ndarray:
    """(B, n) -> (B, n * (levels - 1), n): every vector that differs from one in a single code."""
    count, n = current.shape
    which = np.repeat(np.arange(n), levels - 1)
    change = np.tile(np.arange(1, levels), n)
    out = np.repeat(current[:, None, :], len(which), axis=1)
    rows = np.arange(len(which))
    out[:, rows, which] = (current[:, which] + change[None, :]) % levels
    return out


def _pair_neighbours(vector: np.ndarray, levels: int, rng: np.random.Generator, count: int) -> np.ndarray:
    """`count` distinct vectors (at most all of them) that differ from `vector` in exactly two codes."""
    n = len(vector)
    first, second = np.triu_indices(n, 1)
    per_pair = (levels - 1) ** 2
    total = len(first) * per_pair
    pick = np.sort(rng.choice(total, size=min(count, total), replace=False))
    pair, change = np.divmod(pick, per_pair)
    out = np.repeat(vector[None, :], len(pick), axis=0)
    rows = np.arange(len(pick))
    out[rows, first[pair]] = (vector[first[pair]] + 1 + change // (levels - 1)) % levels
    out[rows, second[pair]] = (vector[second[pair]] + 1 + change % (levels - 1)) % levels
    return out


def _search(objective, starts: np.ndarray, rng: np.random.Generator, levels: int, goal: int, collect: int,
            wanted: int, steps: int = SEARCH_STEPS, polish: int = POLISH) -> tuple[np.ndarray, np.ndarray]:
    """Local search on single codes for vectors with objective <= `goal` (an integer objective).

    Each start walks: every step evaluates all its single-code neighbours and moves to the best
    one (random tie-break) whose input was not changed in the last TABU steps, uphill too, so
    it walks along a decision boundary instead of sticking in the first dip. Where the output
    sums move by hundreds of LSB per code step, no single step lands on the exact value, so the
    walk ends with a polish: `polish` random two-code neighbours of the best vectors seen, a
    neighbourhood large enough to hold exact hits. Returns every vector seen with objective <=
    `collect` and its value; stops early once `wanted` of them reach `goal`."""
    current = starts.copy()
    count, n = current.shape
    value = objective(current)
    best, best_value = current.copy(), value.copy()
    seen, values = [current[value <= collect]], [value[value <= collect]]
    hits = int((value <= goal).sum())
    changed = np.full((count, n), -TABU - 1)
    rows = np.arange(count)
    which = np.repeat(np.arange(n), levels - 1)            # the input each neighbour changes
    for step in range(steps):
        if hits >= wanted:
            break
        near = _neighbours(current, levels)
        f = objective(near.reshape(-1, n)).reshape(count, -1)
        keep = f <= collect
        if keep.any():
            seen.append(near[keep][:256])
            values.append(f[keep][:256])
            hits += int((f[keep][:256] <= goal).sum())
        allowed = (step - changed[:, which]) > TABU
        choice = np.argmin(np.where(allowed, f + rng.random(f.shape) * 0.5, np.inf), axis=1)
        changed[rows, which[choice]] = step
        current = near[rows, choice]
        value = f[rows, choice]
        better = value < best_value
        best[better], best_value[better] = current[better], value[better]
    for row in np.argsort(best_value, kind="stable")[:2]:
        if hits >= wanted or polish <= 0:
            break
        near = _pair_neighbours(best[row], levels, rng, polish)
        f = objective(near)
        keep = f <= collect
        seen.append(near[keep][:256])
        values.append(f[keep][:256])
        hits += int((f[keep][:256] <= goal).sum())
    return np.concatenate(seen), np.concatenate(values)


def _hunt(objective, pool: np.ndarray, rng: np.random.Generator, levels: int, goal: int, collect: int,
          wanted: int) -> tuple[np.ndarray, np.ndarray]:
    """Local searches from the pool's best vectors, then from the next best, ... (SEARCH_ROUNDS
    rounds) until `wanted` distinct vectors reach `goal`; what `_search` returns, all rounds."""
    order = np.argsort(objective(pool), kind="stable")
    seen, values = [], []
    for round_ in range(SEARCH_ROUNDS):
        starts = pool[order[round_ * SEARCH_STARTS:(round_ + 1) * SEARCH_STARTS]]
        if not len(starts):
            break
        found, value = _search(objective, starts, rng, levels, goal, collect, wanted)
        seen.append(found)
        values.append(value)
        rows, first = np.unique(np.concatenate(seen), axis=0, return_index=True)
        if int((np.concatenate(values)[first] <= goal).sum()) >= wanted:
            break
    if not seen:
        return np.zeros((0, pool.shape[1]), np.int64), np.zeros(0, np.int64)
    return np.concatenate(seen), np.concatenate(values)


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    """Rows in first-seen order, duplicates dropped."""
    if not len(rows):
        return rows
    _, first = np.unique(rows, axis=0, return_index=True)
    return rows[np.sort(first)]


def _extremes(graph: IntegerGraph, core: CoreOps, levels: int) -> np.ndarray:
    """For each hidden neuron, the codes that drive its sum highest and lowest (by the weights' signs)."""
    weights = graph.param(core.hidden, "weight").words             # (inputs, hidden)
    high = np.where(weights.T >= 0, levels - 1, 0)                 # x grows with the code
    low = levels - 1 - high
    return np.stack([high, low], axis=1).reshape(-1, weights.shape[0]).astype(np.int64)


def _greedy_cover(matrix: np.ndarray) -> list[int]:
    """Columns (vectors) of a greedy set cover of the rows (mutants) any column covers."""
    open_rows = matrix.any(axis=1)
    picks = []
    while open_rows.any():
        gains = matrix[open_rows].sum(axis=0)
        best = int(np.argmax(gains))                # the lowest index of the best: deterministic
        picks.append(best)
        open_rows &= ~matrix[:, best]
    return picks


def _first_catch(matrix: np.ndarray) -> list[int | None]:
    return [int(np.argmax(row)) if row.any() else None for row in matrix]


def choose(graph: IntegerGraph, samples: np.ndarray, rng_seed: int, budget: int) -> tuple[np.ndarray, dict]:
    """The code vectors to export (the samples first, then at most `budget` added ones) and the
    coverage report (see the module text)."""
    with one_thread():
        if budget == 0:                          # nothing to add: only say what the samples cover
            vectors = np.asarray(samples, np.int64).reshape(-1, graph.tensors[graph.inputs[0]].shape[0])
            return vectors, _report(graph, vectors, len(vectors), None)
        return _choose(graph, samples, rng_seed, budget)


def _choose(graph: IntegerGraph, samples: np.ndarray, rng_seed: int, budget: int) -> tuple[np.ndarray, dict]:
    core = core_ops(graph)
    codes_fmt = graph.tensors[graph.inputs[0]].format
    n_inputs = graph.tensors[graph.inputs[0]].shape[0]
    levels = codes_fmt.max_int + 1
    samples = np.asarray(samples, np.int64).reshape(-1, n_inputs)
    if samples.size and (samples.min() < 0 or samples.max() >= levels):
        raise ValueError(f"sample codes must lie in 0..{levels - 1}")
    if budget < 0:
        raise ValueError("budget must be >= 0")
    rng = np.random.default_rng(rng_seed)
    truth = Runner(graph)
    every = mutants(graph)
    live = [m for m in every if m.equivalent is None]
    runners = [Runner(*m.apply(graph)) for m in live]

    def catches(codes: np.ndarray) -> np.ndarray:
        """(mutants, vectors) bool."""
        true_classes = truth.run(codes)[1]
        return np.array([r.run(codes)[1] != true_classes for r in runners]).reshape(len(runners), len(codes))

    sample_catch = catches(samples)
    missed = ~sample_catch.any(axis=1)

    # candidates: a random population and the address extremes
    all_inputs = every_input(graph)
    random = all_inputs if all_inputs is not None and len(all_inputs) <= POPULATION else \
        rng.integers(0, levels, (POPULATION, n_inputs))
    pool = np.concatenate([random, _extremes(graph, core, levels)])
    _, pool_classes, pool_address = truth.run(pool, address=True)
    candidates = [pool]
    pool_catch = catches(pool)

    def true_margin(codes):
        return _top_two_margin(truth.run(codes)[0])

    # ties and near-ties of the true core
    found, found_margin = _hunt(true_margin, pool, rng, levels, goal=0, collect=NEAR_TIE, wanted=TIES_WANTED)
    ties = _unique_rows(found[found_margin == 0])[:TIES_WANTED]
    near = _unique_rows(found[(found_margin > 0) & (found_margin <= NEAR_TIE)])
    near = near[np.argsort(true_margin(near), kind="stable")][:TIES_WANTED]
    extra = _unique_rows(np.concatenate([ties, near]))

    # a search aimed at each mutant that neither the samples nor the candidates catch yet
    caught_so_far = sample_catch.any(axis=1) | pool_catch.any(axis=1)
    for index in np.flatnonzero(~caught_so_far):
        runner = runners[index]
        if (runner.run(extra)[1] != truth.run(extra)[1]).any():
            continue

        def lead(codes, runner=runner):
            return _margin_for(runner.run(codes)[0], truth.run(codes)[1], runner.ties)   # <= 0: caught

        hit, _ = _hunt(lead, pool, rng, levels, goal=0, collect=0, wanted=1)
        extra = _unique_rows(np.concatenate([extra, hit[:2]]))

    # one vector per class the samples lack
    present = set(truth.run(samples)[1].tolist())
    representatives = []
    for k in range(truth.outputs):
        if k in present:
            continue
        if (pool_classes == k).any():
            representatives.append(pool[np.flatnonzero(pool_classes == k)[:1]])
            continue

        def behind(codes, k=k):
            return 1 - _margin_for(truth.run(codes)[0], np.full(len(codes), k), truth.ties)   # <= 0: class k wins

        hit, _ = _hunt(behind, pool, rng, levels, goal=0, collect=0, wanted=1)
        representatives.append(hit[:1])
    candidates += [extra, *representatives]

    # the greedy cover of what the samples miss, then the ties, classes and address extremes
    every_candidate = _unique_rows(np.concatenate(candidates))
    candidate_catch = catches(every_candidate)
    picks = _greedy_cover(candidate_catch & missed[:, None])
    address_fmt = graph.tensors[core.shift.output].format
    extremes = pool[len(random):]
    extreme_address = pool_address[len(random):]
    saturating = extremes[((extreme_address == address_fmt.min_int) | (extreme_address == address_fmt.max_int)).any(1)]
    ordered = [every_candidate[picks], ties, near, *representatives, saturating]
    added, seen = [], {tuple(row) for row in samples.tolist()}
    for block in ordered:
        for row in np.asarray(block, np.int64).reshape(-1, n_inputs).tolist():
            if len(added) < budget and tuple(row) not in seen:
                seen.add(tuple(row))
                added.append(row)
    vectors = np.concatenate([samples, np.asarray(added, np.int64).reshape(-1, n_inputs)])
    return vectors, _report(graph, vectors, len(samples), every)


def report(graph: IntegerGraph, vectors: np.ndarray, samples: int = 0, every: list[Mutant] | None = None) -> dict:
    """The coverage report of a set of code vectors (JSON-ready); `samples`: how many of them
    come first from the test split."""
    with one_thread():
        return _report(graph, vectors, samples, every)


def _report(graph: IntegerGraph, vectors: np.ndarray, samples: int, every: list[Mutant] | None) -> dict:
    core = core_ops(graph)
    every = mutants(graph) if every is None else every
    truth = Runner(graph)
    keys, true_classes, address = truth.run(vectors, address=True)
    address_fmt = graph.tensors[core.shift.output].format
    margin = _top_two_margin(keys) if len(vectors) else np.zeros(0, np.int64)
    names = list(graph.meta.get("classes", [])) or [str(k) for k in range(truth.outputs)]
    live = [m for m in every if m.equivalent is None]
    matrix = np.array([Runner(*m.apply(graph)).run(vectors)[1] != true_classes for m in live],
                      bool).reshape(len(live), len(vectors))
    first = dict(zip((m.name for m in live), _first_catch(matrix)))
    cover = _greedy_cover(matrix)
    return {
        "vectors": int(len(vectors)), "samples": int(samples), "added": int(len(vectors) - samples),
        "classes": {names[k]: int((true_classes == k).sum()) for k in range(truth.outputs)},
        "address_min": int((address == address_fmt.min_int).any(axis=1).sum()),
        "address_max": int((address == address_fmt.max_int).any(axis=1).sum()),
        "address_reachable": [int(v) for v in address_reach(graph, core)],
        "smallest_margin": int(margin.min()) if len(margin) else None,
        "exact_ties": int((margin == 0).sum()),
        "near_ties": int(((margin > 0) & (margin <= NEAR_TIE)).sum()), "near_tie_lsb": NEAR_TIE,
        "descriptions": {m.name: m.description for m in every},
        "mutants": {m.name: (f"equivalent: {m.equivalent}" if m.equivalent is not None else first[m.name])
                    for m in every},
        "uncaught": [name for name, index in first.items() if index is None],
        "vectors_needed": len(cover),
        "cover": sorted(cover),
    }
