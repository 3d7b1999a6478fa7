"""Rendered sorting-platform scenes through the integer front end, as labelled feature rows."""

import numpy as np
import pytest

from toolchain.data import fruit_scenes
from toolchain.errors import UserError
from toolchain.features.fruit_dataset import FEATURES, FrontEnd, labelled_rows, scene_features
from toolchain.train import threshold_classifier


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("fruit") / "lab"
    fruit_scenes.write_dataset(root, 60, 3, touching=0.0, workers=1)
    return root


def test_every_separate_fruit_becomes_one_labelled_row(scenes):
    rows = labelled_rows(scenes, list(fruit_scenes.KINDS), FrontEnd())
    assert rows.misses == [] and rows.unlabelled == []            # no fruit touches another here
    assert rows.values.shape == (len(rows.labels), len(FEATURES)) and len(set(rows.scenes)) == 60
    assert rows.values[:, 3].min() >= 1 and rows.values[:, 3].max() <= 256          # roundness on 1..256


def test_the_classifier_learns_the_rendered_kinds(scenes):
    rows = labelled_rows(scenes, list(fruit_scenes.KINDS), FrontEnd())
    fitted = threshold_classifier.fit(rows.values, rows.labels, list(fruit_scenes.KINDS), list(FEATURES))
    assert (threshold_classifier.predict(rows.values, fitted) == rows.labels).mean() > 0.95


def test_an_empty_platform_has_no_objects_and_sizes_must_match():
    rng = np.random.default_rng(0)
    background, frame, _ = fruit_scenes.render_pair(rng, ["orange"])
    assert scene_features(background, background, FrontEnd()) == []
    assert len(scene_features(background, frame, FrontEnd())) == 1
    with pytest.raises(UserError, match="differ in size"):
        scene_features(background, frame[:100], FrontEnd())
