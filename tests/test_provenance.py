"""Stage records across toolchain versions: a key added after a record was made, at its default, is no difference."""

import json

import pytest

from toolchain import recipe as recipes
from toolchain.errors import UserError
from toolchain.provenance import Stages
from toolchain.recipe import NO_DEFAULT, Key, Section

SCHEMAS = {"toy": Section("a toy pipeline", task=Key(str, "toy", "the family"), train=Section(
    "training", lr=Key(float, 0.1, "learning rate"), distill=Key(float, 0.0, "a key added in a later version")))}
STAGES = Stages({"train": ("train",)})


def load(tmp_path, *overrides):
    path = tmp_path / "toy.yaml"
    path.write_text("task: toy\ntrain:\n  lr: 0.2\n")
    return recipes.load(path, list(overrides), SCHEMAS)


def older_record(tmp_path):
    """A train stage recorded by a toolchain that had no train.distill yet."""
    out = tmp_path / "run"
    (out / "train").mkdir(parents=True)
    STAGES.record(out / "train", "train", load(tmp_path), {}, {})
    record = out / "train" / "stage.json"
    saved = json.loads(record.read_text())
    del saved["keys"]["train"]["distill"]
    record.write_text(json.dumps(saved))
    return out


def test_a_recipe_knows_its_schemas_defaults(tmp_path):
    recipe = load(tmp_path)
    assert recipe.default("train.distill") == 0.0 and recipe.default("train.lr") == 0.1
    assert recipe.default("train.nothing") is NO_DEFAULT and recipe.default("train") is NO_DEFAULT


def test_a_key_added_later_at_its_default_is_accepted(tmp_path):
    out = older_record(tmp_path)
    assert set(STAGES.require(out, load(tmp_path), "train")) == {"train"}


def test_a_key_added_later_set_otherwise_and_a_changed_key_are_refused(tmp_path):
    out = older_record(tmp_path)
    with pytest.raises(UserError) as refused:
        STAGES.require(out, load(tmp_path, "train.distill=1.0"), "train")
    assert f"{out / 'train'} was made with train.distill=null, the recipe now says 1.0" in str(refused.value)
    with pytest.raises(UserError) as refused:
        STAGES.require(out, load(tmp_path, "train.lr=0.3"), "train")
    assert "train.lr=0.2, the recipe now says 0.3" in str(refused.value)
