"""Shared by tests: the paper's MLP core as recipes/chaincode-mlp.yaml sets it, and Darknet
models with random weights and batch-norm statistics."""

from pathlib import Path
from types import SimpleNamespace

import torch

from toolchain import recipe as recipes
from toolchain.models.darknet import DarknetModel
from toolchain.pipelines import SCHEMAS

CHAINCODE_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "chaincode-mlp.yaml"


def paper_core(**tensors):
    """(hardware, quantize) sections of the default recipe, with `quantize.tensors` overrides."""
    recipe = recipes.load(CHAINCODE_RECIPE, [], SCHEMAS)
    return recipe.hardware, SimpleNamespace(**{**recipe.quantize.to_dict(), "tensors": tensors})


def randomised(sections, seed=0) -> DarknetModel:
    """A model of `sections` with random weights and non-trivial BN statistics, in eval mode."""
    torch.manual_seed(seed)
    model = DarknetModel(sections)
    with torch.no_grad():
        for _, layer in model.conv_layers():
            if layer.bn is not None:
                layer.bn.weight.uniform_(0.5, 1.5)
                layer.bn.bias.normal_(0, 0.2)
                layer.bn.running_mean.normal_(0, 0.2)
                layer.bn.running_var.uniform_(0.5, 2.0)
            else:
                layer.conv.bias.normal_(0, 0.2)
    return model.eval()
