"""The per-layer word-length search: greedy narrowing under a budget, written as a quantize cascade.

What this proves (`compress/word_lengths.py`, the detector's `quantize.search`): on a hand-made
score the search keeps exactly the widths a reader works out by hand (weights first, the layer
with the most words first, a quantity stops at its first width over budget), and counts the
memory bits of its choice; on the TYDET smoke run, the cascade it writes (quantize/search.yaml)
is an ordinary recipe section: quantizing with it and no search gives the very graph the search
stage wrote.
"""

import json

import pytest
import yaml
from conftest import run_cli, run_fixtures, smoke_recipe

from toolchain.compress import word_lengths

run_folder, run_copy = run_fixtures("tydet")


def test_the_greedy_search_keeps_the_widths_worked_out_by_hand():
    start = {"a": {"weight_bits": 8, "activation_bits": 8}, "b": {"weight_bits": 8, "activation_bits": 8}}
    words = {"a": {"weight_bits": 100, "activation_bits": 50}, "b": {"weight_bits": 10, "activation_bits": 500}}

    def score(bits):
        a, b = bits["a"], bits["b"]
        return (1 - 0.004 * max(0, 6 - a["weight_bits"]) - 0.004 * max(0, 5 - b["weight_bits"])
                - 0.003 * max(0, 7 - a["activation_bits"]))

    found = word_lengths.search(start, words, [7, 6, 5, 4], score, 0.995)
    # a's weights: 7, 6, 5 kept (1, 1, 0.996), 4 over (0.992); b's weights: 7, 6, 5 kept, 4 over;
    # maps, b first (500 words): 7..4 all kept; a: 7 kept, 6 over (0.993)
    assert found.layers == {"a": {"weight_bits": 5, "activation_bits": 7}, "b": {"weight_bits": 5, "activation_bits": 4}}
    assert [(t["layer"], t["key"][0], t["bits"], t["kept"]) for t in found.trials] == [
        ("a", "w", 7, True), ("a", "w", 6, True), ("a", "w", 5, True), ("a", "w", 4, False),
        ("b", "w", 7, True), ("b", "w", 6, True), ("b", "w", 5, True), ("b", "w", 4, False),
        ("b", "a", 7, True), ("b", "a", 6, True), ("b", "a", 5, True), ("b", "a", 4, True),
        ("a", "a", 7, True), ("a", "a", 6, False)]
    assert word_lengths.memory_bits(found.layers, words) == {"weight_bits": 550, "activation_bits": 2350}
    assert word_lengths.memory_bits(start, words) == {"weight_bits": 880, "activation_bits": 4400}
    assert start["a"]["weight_bits"] == 8                       # the start is not changed


@pytest.mark.slow
def test_the_searched_cascade_is_a_recipe_section_that_gives_the_same_graph(run_copy, capsys):
    recipe = smoke_recipe("tydet")
    search = ["quantize.search.budget=0.5", "quantize.search.widths=[6,4]", "quantize.search.images=4"]
    own = ["quantize.layers.layer0.rounding=floor", "quantize.layers.layer2.bias_bits=12",
           "quantize.layers.layer5.activation_bits=6"]              # the recipe's own entries stay in the cascade
    code, out, err = run_cli(capsys, "quantize", recipe, *search, *own, "--out", run_copy)
    assert code == 0, err
    searched = json.loads((run_copy / "quantize" / "metrics.json").read_text())["search"]
    graph = (run_copy / "quantize" / "graph.npz").read_bytes()
    assert searched["bits_after"]["weight_bits"] < searched["bits_before"]["weight_bits"]
    # each quantity's widths were tried narrowest last, and none after its first that failed
    tried = {}
    for row in searched["trials"]:
        earlier = tried.setdefault((row["layer"], row["key"]), [])
        assert not earlier or (earlier[-1]["kept"] and earlier[-1]["bits"] > row["bits"]), row
        earlier.append(row)
    layers = yaml.safe_load((run_copy / "quantize" / "search.yaml").read_text())["quantize"]["layers"]
    assert set(layers) == {row["layer"] for row in searched["layers"]} | {"layer5"}
    assert layers["layer0"]["rounding"] == "floor" and layers["layer2"]["bias_bits"] == 12
    assert (run_copy / "quantize" / "search.png").stat().st_size > 0

    pasted = [f"quantize.layers.{name}.{key}={bits}" for name, entry in layers.items() for key, bits in entry.items()]
    code, out, err = run_cli(capsys, "quantize", recipe, *pasted, "--out", run_copy)
    assert code == 0, err
    assert (run_copy / "quantize" / "graph.npz").read_bytes() == graph
    assert not (run_copy / "quantize" / "search.yaml").exists()     # an earlier search's, for another graph
