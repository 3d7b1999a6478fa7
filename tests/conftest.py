"""Settings shared by tests: the paper's MLP core as recipes/chaincode-mlp.yaml sets it."""

from pathlib import Path
from types import SimpleNamespace

from toolchain import recipe as recipes
from toolchain.pipelines import SCHEMAS

CHAINCODE_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "chaincode-mlp.yaml"


def paper_core(**tensors):
    """(hardware, quantize) sections of the default recipe, with `quantize.tensors` overrides."""
    recipe = recipes.load(CHAINCODE_RECIPE, [], SCHEMAS)
    return recipe.hardware, SimpleNamespace(**{**recipe.quantize.to_dict(), "tensors": tensors})
