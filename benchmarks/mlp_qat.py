"""The MLP core at narrow ROM words: post-training quantization against fine-tuning in the deployed arithmetic.

    python benchmarks/mlp_qat.py [--out exports/chaincode-mlp] [--bits 4 3 2] [--epochs 20] [--lr 0.001]

Needs a trained run folder (`toolchain run recipes/chaincode-mlp.yaml` makes one). For each
ROM1 = ROM2 word length it quantizes the trained network by the recipe's cascade (as the
quantize stage does, calibrated on the train split), scores the integer graph on the test
split (PTQ), then fine-tunes the graph's weights and biases in its own arithmetic
(`fixedpoint/graph_training.py`: every op's kernel forward, a straight-through gradient;
Adam, batches of 64, cross-entropy on the output accumulators) on the train split and scores
the deployed graph (`with_values`) again, every 5 epochs, with the wall time. The deployed
words are the trained ones by construction; the script checks it on the test split.
A first step of issue 24: the `qat` stage and recipe section are still to come.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from toolchain import recipe as recipes
from toolchain.fixedpoint import engine, graph_training
from toolchain.hw import mlp_core
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.chaincode import encoded_split, float_classes, load_model


def accuracy(graph, codes, labels) -> float:
    return float((engine.run(graph, {"codes": codes}).words("class") == labels).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/chaincode-mlp.yaml")
    parser.add_argument("--out", type=Path, default=Path("exports/chaincode-mlp"))
    parser.add_argument("--bits", type=int, nargs="+", default=[4, 3, 2])
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--lr", type=float, default=0.001)
    args = parser.parse_args()
    torch.manual_seed(0)
    for bits in args.bits:
        recipe = recipes.load(args.recipe, [f"hardware.rom1_bits={bits}", f"hardware.rom2_bits={bits}"], SCHEMAS)
        model, saved = load_model(args.out, recipe)
        train, test = (encoded_split(recipe, args.out, saved["classes"], split) for split in ("train", "test"))
        x, y = train.codes[train.found], np.asarray(train.labels)[train.found]
        xt, yt = test.codes[test.found], np.asarray(test.labels)[test.found]
        graph = mlp_core.build_graph(model, x, recipe.hardware, recipe.quantize, saved["classes"])
        print(f"ROM1 {graph.params['rom1'].format}, ROM2 {graph.params['rom2'].format}: float test "
              f"{(float_classes(model, xt) == yt).mean():.4f}, PTQ test {accuracy(graph, xt, yt):.4f}")
        values = graph_training.trainable_values(graph)
        optimizer = torch.optim.Adam(values.values(), lr=args.lr)
        step, labels, rng = 2.0 ** -graph.tensors["acc2"].format.exp, torch.as_tensor(y), np.random.default_rng(0)
        started = time.perf_counter()
        for epoch in range(1, args.epochs + 1):
            order = rng.permutation(len(x))
            for i in range(0, len(order), 64):
                batch = order[i:i + 64]
                optimizer.zero_grad()
                logits = graph_training.forward(graph, {"codes": x[batch]}, values, until={"acc2"})["acc2"] * step
                torch.nn.functional.cross_entropy(logits, labels[batch]).backward()
                optimizer.step()
            if epoch % 5 == 0 or epoch == args.epochs:
                elapsed = time.perf_counter() - started
                tuned = graph_training.with_values(graph, values)
                trained = graph_training.forward(tuned, {"codes": xt}, graph_training.trainable_values(tuned))
                assert np.array_equal(trained["acc2"].detach().numpy(), engine.run(tuned, {"codes": xt}).words("acc2"))
                print(f"  epoch {epoch:>3}: QAT train {accuracy(tuned, x, y):.4f}, test {accuracy(tuned, xt, yt):.4f}"
                      f"  [{elapsed:.1f} s]")


if __name__ == "__main__":
    main()
