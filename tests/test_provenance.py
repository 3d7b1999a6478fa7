"""Stage records across toolchain versions: a key added after a record was made, at its `before` value, is no difference."""

import json

import pytest

from toolchain import recipe as recipes
from toolchain.errors import UserError
from toolchain.provenance import Stages
from toolchain.recipe import NOT_ADDED, Key, Section

SCHEMAS = {"toy": Section("a toy pipeline", task=Key(str, "toy", "the family"), train=Section(
    "training", lr=Key(float, 0.1, "learning rate"),
    distill=Key(float, 0.5, "added in a later version; 0 did what the toolchain did before", before=0.0),
    other=Key(int, 0, "added later without saying what it was before"),
    search=Section("a section added later, each key saying what it was before",
                   budget=Key(float, None, "null did what the toolchain did before", nullable=True, before=None),
                   images=Key(int, 100, "any number did the same before", before=100)),
    loose=Section("a section added later with a key that does not say", steps=Key(int, 1, "no before"))))}
STAGES = Stages({"train": ("train",)})


def load(tmp_path, *overrides):
    path = tmp_path / "toy.yaml"
    path.write_text("task: toy\ntrain:\n  lr: 0.2\n")
    return recipes.load(path, list(overrides), SCHEMAS)


def older_record(tmp_path, *later):
    """A train stage recorded by a toolchain that had none of the train keys `later` yet."""
    out = tmp_path / "run"
    (out / "train").mkdir(parents=True)
    STAGES.record(out / "train", "train", load(tmp_path), {}, {})
    record = out / "train" / "stage.json"
    saved = json.loads(record.read_text())
    for key in later:
        del saved["keys"]["train"][key]
    record.write_text(json.dumps(saved))
    return out


def test_a_recipe_knows_what_its_later_keys_were_before(tmp_path):
    recipe = load(tmp_path)
    assert recipe.before("train.distill") == 0.0
    assert all(recipe.before(path) is NOT_ADDED for path in ("train.lr", "train.other", "train.nothing", "train"))


def test_a_key_added_later_at_its_before_value_is_accepted(tmp_path):
    out = older_record(tmp_path, "distill")
    assert set(STAGES.require(out, load(tmp_path, "train.distill=0.0"), "train")) == {"train"}


def test_a_key_added_later_set_otherwise_and_a_changed_key_are_refused(tmp_path):
    out = older_record(tmp_path, "distill", "other")
    # its default (0.5) is not what the record was made with (nothing, that is 0.0)
    for given, says in (([], "0.5"), (["train.distill=1.0"], "1.0")):
        with pytest.raises(UserError) as refused:
            STAGES.require(out, load(tmp_path, "train.other=0", *given), "train")
        assert f"{out / 'train'} was made with train.distill=null, the recipe now says {says}" in str(refused.value)
    # a later key without `before` is a difference even at its default
    with pytest.raises(UserError) as refused:
        STAGES.require(out, load(tmp_path, "train.distill=0.0"), "train")
    assert "train.other=null, the recipe now says 0" in str(refused.value)
    with pytest.raises(UserError) as refused:
        STAGES.require(out, load(tmp_path, "train.lr=0.3", "train.distill=0.0"), "train")
    assert "train.lr=0.2, the recipe now says 0.3" in str(refused.value)


def test_a_section_added_later_is_no_difference_where_every_key_in_it_is_at_its_before_value(tmp_path):
    out = older_record(tmp_path, "search", "loose")
    recipe = load(tmp_path, "train.distill=0.5")
    with pytest.raises(UserError) as refused:           # loose.steps says nothing of what was before
        STAGES.require(out, recipe, "train")
    problems = refused.value.problems
    assert any("train.loose=null, the recipe now says {\"steps\": 1}" in line for line in problems), problems
    assert not any("train.search" in line for line in problems), problems
    with pytest.raises(UserError) as refused:
        STAGES.require(out, load(tmp_path, "train.search.budget=0.01"), "train")
    assert any("train.search=null" in line and "0.01" in line for line in refused.value.problems)
