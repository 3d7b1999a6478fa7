"""The wooden-piece scene generator: deterministic, labelled truthfully, readable by the encoder."""

import numpy as np
import pytest

from toolchain.data import image_folder
from toolchain.data.wooden_pieces import SHAPES, STYLES, render, top_face, write_dataset
from toolchain.errors import UserError
from toolchain.features.shape_encoder import encode_image
from toolchain.recipe import load
from toolchain.pipelines import SCHEMAS
from conftest import CHAINCODE_RECIPE


def features():
    return load(CHAINCODE_RECIPE, [], SCHEMAS).features


def test_same_seed_same_pixels_other_seed_other_pixels():
    a = render("square", np.random.default_rng([0, 1, 2]))
    b = render("square", np.random.default_rng([0, 1, 2]))
    c = render("square", np.random.default_rng([0, 1, 3]))
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)


def test_top_faces_have_the_area_of_their_size():
    for shape in SHAPES:
        polygon = top_face(shape, (100, 100), 40.0, 0.7, 2.0)
        x, y = polygon[:, 0], polygon[:, 1]
        area = abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2
        assert area == pytest.approx(1600, rel=0.01), shape


@pytest.mark.parametrize("style", list(STYLES))
def test_encoder_finds_the_target_top_face(style):
    settings = features()
    ious = []
    for i in range(24):
        scene = render(SHAPES[i % 4], np.random.default_rng([5, i]), style=STYLES[style])
        assert scene.image.shape == (240, 320, 3) and scene.image.dtype == np.uint8
        edge = scene.target_mask
        assert not (edge[0].any() or edge[-1].any() or edge[:, 0].any() or edge[:, -1].any())
        result = encode_image(scene.image, settings)
        assert result.codes is not None and result.codes.shape == (16,)
        assert ((0 <= result.codes) & (result.codes < 32)).all()
        ious.append((result.region & scene.target_mask).sum() / (result.region | scene.target_mask).sum())
    assert np.median(ious) > 0.9


def test_write_dataset_layout_and_determinism(tmp_path):
    card = write_dataset(tmp_path / "a", ["circle", "triangle"], 3, 7, 160, 120, "red", (0, 2), "lab", 1)
    write_dataset(tmp_path / "b", ["circle", "triangle"], 3, 7, 160, 120, "red", (0, 2), "lab", 2)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.jpg"))
    assert [str(p) for p in files] == [f"{c}/{c}_{i:05d}.jpg" for c in ("circle", "triangle") for i in range(3)]
    assert all((tmp_path / "a" / p).read_bytes() == (tmp_path / "b" / p).read_bytes() for p in files)
    assert card["classes"] == ["circle", "triangle"] and (tmp_path / "a" / "card.yaml").exists()
    found = image_folder.scan(tmp_path / "a", ["circle", "triangle"])
    assert found.labels == [0, 0, 0, 1, 1, 1]
    assert not list(tmp_path.glob(".*tmp*")), "no temporary folder left behind"


def test_an_unrelated_folder_is_never_replaced(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "photo.jpg").write_bytes(b"precious")
    with pytest.raises(UserError, match="was not written by the toolchain"):
        write_dataset(tmp_path / "mine", ["circle"], 1, 0, 160, 120, "red", (0, 1), "lab", 1)
    assert (tmp_path / "mine" / "photo.jpg").read_bytes() == b"precious"


def test_unknown_class_needs_user_data(tmp_path):
    with pytest.raises(UserError, match="hexagon"):
        write_dataset(tmp_path / "x", ["square", "hexagon"], 1, 0, 160, 120, "red", (0, 1), "lab", 1)
