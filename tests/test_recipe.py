"""Recipes: the shipped ones validate and document every key; errors are collected with places."""

import pytest
import yaml

from toolchain import recipe as recipes
from toolchain.errors import UserError
from toolchain.pipelines import SCHEMAS
from conftest import CHAINCODE_RECIPE, RECIPES as RECIPE_FOLDER

RECIPES = sorted(RECIPE_FOLDER.glob("*.yaml"))


def key_lines(text):
    """key path -> the source line that sets it."""
    lines = text.splitlines()
    found = {}

    def walk(node, prefix):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                found[prefix + k.value] = lines[k.start_mark.line]
                walk(v, prefix + k.value + ".")

    walk(yaml.compose(text), "")
    return found


def test_there_are_recipes():
    assert any(p.name == "chaincode-mlp.yaml" for p in RECIPES)


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_shipped_recipe_is_valid_and_self_documenting(path):
    loaded = recipes.load(path, [], SCHEMAS)
    text = path.read_text()
    head = text.split("\n\n")[0]
    assert head.startswith("# ") and f"toolchain run recipes/{path.name}" in text, "says what it is and how to run it"
    assert "Override" in text, "shows an override example"
    lines = key_lines(text)
    for key in recipes.key_paths(SCHEMAS[loaded.task]):
        if key in lines:
            assert "#" in lines[key], f"{path.name}: {key} has no comment"
    # every key is listed in the recipe or in the recipes it builds on
    listed, chain = set(lines), path
    while "base" in key_lines(chain.read_text()):
        chain = chain.parent / yaml.safe_load(chain.read_text())["base"]
        listed |= set(key_lines(chain.read_text()))
    for key in recipes.key_paths(SCHEMAS[loaded.task]):
        assert key in listed, f"{path.name} leaves out {key}"


def test_chaincode_recipe_is_the_papers_configuration():
    r = recipes.load(CHAINCODE_RECIPE, [], SCHEMAS)
    assert (r.features.parts, r.model.hidden, len(r.data.classes)) == (16, 32, 4)
    assert r.features.levels == 32 and r.model.activation == "tansig"
    assert r.data.split == [0.6, 0.2, 0.2] and r.train.loss == "mse" and r.train.optimizer == "gd"


def write(tmp_path, text):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    return path


def problems(path, overrides=()):
    with pytest.raises(UserError) as info:
        recipes.load(path, list(overrides), SCHEMAS)
    return info.value.problems


def test_all_errors_reported_at_once_with_file_line_and_key(tmp_path):
    path = write(tmp_path, "task: chaincode\nseed: -1\ntrain:\n  lr: fast\n  optimiser: adam\nmodel:\n  hidden: 2.5\n")
    found = problems(path)
    assert len(found) == 4
    assert f"{path}:5: train.optimiser: unknown key; did you mean train.optimizer?" in found
    assert f"{path}:4: train.lr: expected a number, got 'fast'" in found
    assert f"{path}:7: model.hidden: expected an integer, got 2.5" in found
    assert f"{path}:2: seed: must be at least 0, got -1" in found


def test_defaults_fill_missing_keys(tmp_path):
    r = recipes.load(write(tmp_path, "task: chaincode\n"), [], SCHEMAS)
    assert r.train.lr == 0.1 and r.data.path is None and r.features.colour.lower == [170, 70, 30]


def test_overrides_are_parsed_safely_and_type_checked(tmp_path):
    path = write(tmp_path, "task: chaincode\n")
    r = recipes.load(path, ["train.lr=1e-3", "data.classes=[a, b]", "data.path=/x/y", "train.epochs=7"], SCHEMAS)
    assert r.train.lr == 0.001 and r.data.classes == ["a", "b"] and r.data.path == "/x/y" and r.train.epochs == 7
    assert r.overrides == ["train.lr=1e-3", "data.classes=[a, b]", "data.path=/x/y", "train.epochs=7"]
    found = problems(path, ["train.epochs=1.5", "train.epochz=3", "lr=0.1", "seed", "train.lr.x=1",
                            "features.encoding=absolut", "data.split=[1, 2]", "seed=!!python/object/apply:os.system [ls]"])
    assert "override 'train.epochs=1.5': train.epochs: expected an integer, got 1.5" in found
    assert "override 'train.epochz=3': train.epochz: unknown key; did you mean train.epochs?" in found
    assert "override 'lr=0.1': lr: unknown key; did you mean train.lr?" in found
    assert "override 'seed': expected key.sub=value" in found
    assert "override 'train.lr.x=1': train.lr: expected a number, got {'x': 1}" in found
    assert any("features.encoding: expected one of absolute, difference, got 'absolut'; did you mean absolute?" in p
               for p in found)
    assert "override 'data.split=[1, 2]': data.split: expected 3 items, got 2" in found
    # a YAML tag is not executed: safe_load refuses it, so it stays a plain string
    assert "override 'seed=!!python/object/apply:os.system [ls]': seed: expected an integer, " \
           "got '!!python/object/apply:os.system [ls]'" in found
    assert len(found) == 8


def test_bool_is_not_an_integer_and_null_only_where_allowed(tmp_path):
    found = problems(write(tmp_path, "task: chaincode\nseed: true\ndevice: null\ndata:\n  path: null\n"))
    assert any("seed: expected an integer, got True" in p for p in found)
    assert any("device: must not be null" in p for p in found)
    assert not any("data.path" in p for p in found)


def test_unknown_task_and_bad_yaml(tmp_path):
    assert problems(write(tmp_path, "task: chaincod\n")) == [
        f"{tmp_path / 'r.yaml'}:1: task: expected one of {', '.join(SCHEMAS)}, got 'chaincod'; did you mean chaincode?"]
    found = problems(write(tmp_path, "task: chaincode\ntrain: [1,\n"))
    assert len(found) == 1 and found[0].startswith(f"{tmp_path / 'r.yaml'}:") and "not valid YAML" in found[0]
    assert "a recipe must be a mapping" in problems(write(tmp_path, "- 1\n- 2\n"))[0]
    assert "cannot read the recipe" in problems(tmp_path / "missing.yaml")[0]


def test_duplicate_keys_are_an_error(tmp_path):
    found = problems(write(tmp_path, "task: chaincode\ntrain:\n  lr: 0.1\n  lr: 0.2\n"))
    assert found == [f"{tmp_path / 'r.yaml'}:4: train.lr: listed twice"]


def test_base_recipe_supplies_the_keys_a_recipe_leaves_out(tmp_path):
    (tmp_path / "base.yaml").write_text("task: chaincode\ntrain:\n  lr: 0.3\n  epochs: 9\nseed: 4\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ntrain:\n  epochs: 2\n  epoch: 1\n")
    with pytest.raises(UserError) as info:
        recipes.load(tmp_path / "child.yaml", [], SCHEMAS)
    assert info.value.problems == [f"{tmp_path / 'child.yaml'}:4: train.epoch: unknown key; did you mean train.epochs?"]
    (tmp_path / "child.yaml").write_text("base: base.yaml\ntrain:\n  epochs: 2\n")
    r = recipes.load(tmp_path / "child.yaml", ["seed=5"], SCHEMAS)
    assert (r.train.lr, r.train.epochs, r.seed) == (0.3, 2, 5)
    (tmp_path / "base.yaml").write_text("base: child.yaml\ntask: chaincode\n")
    with pytest.raises(UserError, match="leads back to itself"):
        recipes.load(tmp_path / "child.yaml", [], SCHEMAS)


def test_resolved_recipe_round_trips(tmp_path):
    r = recipes.load(CHAINCODE_RECIPE, ["train.epochs=5"], SCHEMAS)
    again = recipes.load(write(tmp_path, r.to_yaml()), [], SCHEMAS)
    assert again.to_dict() == r.to_dict() and again.train.epochs == 5
