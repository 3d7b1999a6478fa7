"""Training an integer graph in its own arithmetic: what is trained is what is deployed.

What this proves (`toolchain/fixedpoint/graph_training.py`): on the MLP core and on a chained
CNN graph (conv, leaky, pools, upsample, route), `forward` gives every tensor's words exactly
as the engine gives them on `with_values` (the graph whose parameter words are the trained
values as quantize brings them), before and after optimizer steps, and the gradients reach
every trained weight and bias; a few Adam steps on the MLP core, in the deployed arithmetic,
lower its loss and the deployed graph then decides as the trained one.
"""

import numpy as np
import torch
from conftest import paper_core, random_core
from test_cnn_ops import chained_graph, words_of

from toolchain.fixedpoint import engine, graph_training
from toolchain.hw import mlp_core
from toolchain.models.mlp import build

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}


def assert_deployed_equal(graph, inputs, values):
    words = graph_training.forward(graph, inputs, values)
    deployed = engine.run(graph_training.with_values(graph, values), inputs)
    for name, tensor in words.items():
        assert np.array_equal(tensor.detach().numpy(), deployed.words(name)), name
    return words


def test_the_mlp_cores_trained_words_are_the_deployed_words_and_every_param_gets_a_gradient():
    for seed in range(6):
        rng = np.random.default_rng(seed)
        graph = random_core(rng)
        codes = rng.integers(0, 1 << graph.tensors["codes"].format.bits, (40, graph.tensors["codes"].shape[0]))
        values = graph_training.trainable_values(graph)
        assert sorted(values) == ["bias1", "bias2", "rom1", "rom2"]          # ROM3 is the sigmoid, not trained
        words = assert_deployed_equal(graph, {"codes": codes}, values)
        assert "class" not in words                                          # argmax carries no gradient
        words["acc2"].sum().backward()
        assert all(v.grad is not None and torch.isfinite(v.grad).all() for v in values.values())
        with torch.no_grad():                                                # a step that moves words
            for v in values.values():
                v += torch.as_tensor(rng.normal(0, 1, v.shape)) * v.abs().max().clamp(min=1e-3) * 0.3
        assert_deployed_equal(graph, {"codes": codes}, values)


def test_the_cnn_graphs_trained_words_are_the_deployed_words():
    rng = np.random.default_rng(3)
    graph = chained_graph(rng)
    image = words_of(graph.tensors["image"].format, rng, (2, 3, 12, 12))
    values = graph_training.trainable_values(graph)
    assert sorted(values) == ["b1", "b2", "w1", "w2"]
    words = assert_deployed_equal(graph, {"image": image}, values)
    words["route"].sum().backward()
    assert all(v.grad is not None and v.grad.abs().sum() > 0 for v in values.values())
    with torch.no_grad():
        for v in values.values():
            v.mul_(1.1).add_(0.01)
    assert_deployed_equal(graph, {"image": image}, values)


def test_fine_tuning_in_the_deployed_arithmetic_lowers_the_loss_and_deploys_as_trained():
    """The paper's 16-32-4 core, quantized from a fresh network by the recipe's cascade, learns
    a rule of its inputs through its own integer arithmetic (ROM sigmoid and all)."""
    hardware, quantize = paper_core()
    model = build(ARCH, "nguyen_widrow", 0)
    rng = np.random.default_rng(0)
    codes = rng.integers(0, 32, (400, 16))
    graph = mlp_core.build_graph(model, codes, hardware, quantize, ["a", "b", "c", "d"])
    labels = torch.as_tensor(codes[:, 0] // 8)              # four classes from input 0's code
    values = graph_training.trainable_values(graph)
    step = 2.0 ** -graph.tensors["acc2"].format.exp
    optimizer = torch.optim.Adam(values.values(), lr=0.01)

    def loss():
        logits = graph_training.forward(graph, {"codes": codes}, values, until={"acc2"})["acc2"] * step
        return torch.nn.functional.cross_entropy(logits, labels)

    before = float(loss().detach())
    for _ in range(40):
        optimizer.zero_grad()
        current = loss()
        current.backward()
        optimizer.step()
    after = float(loss().detach())
    assert after < before * 0.8, (before, after)
    deployed = engine.run(graph_training.with_values(graph, values), {"codes": codes})
    trained = graph_training.forward(graph, {"codes": codes}, values)["acc2"].detach()
    assert np.array_equal(deployed.words("acc2"), trained.numpy())
    assert np.array_equal(deployed.words("class"), torch.argmax(trained, dim=1).numpy())
    assert (deployed.words("class") == labels.numpy()).mean() > 0.5
