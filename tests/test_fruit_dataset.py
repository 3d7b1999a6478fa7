"""Rendered sorting-platform scenes through the integer front end, as labelled feature rows."""

import json
import shutil

import cv2
import numpy as np
import pytest

from toolchain.data import fruit_scenes
from toolchain.errors import UserError
from toolchain.features.fruit_dataset import FEATURES, FrontEnd, labelled_rows, scene_features
from toolchain.models import threshold_classifier
from toolchain.train.threshold_classifier import fit_intervals


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("fruit") / "lab"
    fruit_scenes.write_dataset(root, 60, 3, touching=0.0, workers=1)
    return root


@pytest.mark.slow
def test_every_separate_fruit_becomes_one_labelled_row(scenes):
    plain = labelled_rows(scenes, list(fruit_scenes.KINDS), FrontEnd(shadow_depth=0))
    assert plain.misses == [] and plain.unlabelled == [] and plain.skipped == []   # no fruit touches another here
    # shadow suppression may take a pale, low-saturation banana for a shadow (here 1 of 60 scenes)
    rows = labelled_rows(scenes, list(fruit_scenes.KINDS), FrontEnd())
    assert len(rows.misses) <= 1 and all("banana" in m for m in rows.misses) and rows.skipped == []
    assert rows.values.shape == (len(rows.labels), len(FEATURES)) and len(set(rows.scenes)) == 60
    assert rows.values[:, 3].min() >= 1 and rows.values[:, 3].max() <= 256          # roundness on 1..256


@pytest.mark.slow
def test_the_classifier_learns_the_rendered_kinds(scenes):
    rows = labelled_rows(scenes, list(fruit_scenes.KINDS), FrontEnd())
    fitted = fit_intervals(rows.values, rows.labels, list(fruit_scenes.KINDS), list(FEATURES))
    assert (threshold_classifier.predict(rows.values, fitted) == rows.labels).mean() > 0.95


def test_an_empty_platform_has_no_objects_and_sizes_must_match():
    rng = np.random.default_rng(0)
    background, frame, _ = fruit_scenes.render_pair(rng, ["orange"])
    assert scene_features(background, background, FrontEnd()) == []
    assert len(scene_features(background, frame, FrontEnd())) == 1
    with pytest.raises(UserError, match="differ in size"):
        scene_features(background, frame[:100], FrontEnd())


@pytest.mark.slow
def test_bad_scenes_are_skipped_and_other_image_formats_read(scenes, tmp_path):
    root = tmp_path / "mixed"
    names = sorted(p.name for p in scenes.iterdir() if p.is_dir())[:7]
    for name in names:
        shutil.copytree(scenes / name, root / name)
    kinds = list(fruit_scenes.KINDS)
    good = labelled_rows(root, kinds, FrontEnd())
    a, b, c, d, e, f, g = names
    (root / a / "frame.jpg").unlink()                                            # missing
    (root / b / "background.jpg").write_bytes(b"not a jpeg")                     # unreadable
    cv2.imwrite(str(root / c / "frame.png"), cv2.imread(str(root / c / "frame.jpg"))[:100])
    (root / c / "frame.jpg").unlink()                                            # of another size
    (root / d / "labels.json").write_text("{")                                   # malformed
    labels = json.loads((root / e / "labels.json").read_text())
    labels["objects"][0]["kind"] = "durian"
    (root / e / "labels.json").write_text(json.dumps(labels))                    # a kind not asked for
    for stem in ("background", "frame"):                                         # .png and .BMP are read
        image = cv2.imread(str(root / f / f"{stem}.jpg"))
        (root / f / f"{stem}.jpg").unlink()
        cv2.imwrite(str(root / f / f"{stem}.png"), image)
        image = cv2.imread(str(root / g / f"{stem}.jpg"))
        (root / g / f"{stem}.jpg").unlink()
        cv2.imwrite(str(root / g / f"{stem}.bmp"), image)
        (root / g / f"{stem}.bmp").rename(root / g / f"{stem}.BMP")
    rows = labelled_rows(root, kinds, FrontEnd())
    reasons = {line.split(": ", 1)[0].rsplit("/", 1)[1]: line.split(": ", 1)[1] for line in rows.skipped}
    assert sorted(reasons) == [a, b, c, d]
    assert "no frame image" in reasons[a] and "not a readable image" in reasons[b]
    assert "differ in size" in reasons[c] and "not a labels file" in reasons[d]
    # the unknown kind's fruit is left out (and said), the scene's other fruits stay
    assert rows.unknown == [(e, "durian")] and e not in reasons
    assert len(labels["objects"]) - 1 == sum(s == e for s in rows.scenes) + sum(m.startswith(e) for m in rows.misses)
    assert {f, g} <= set(rows.scenes) <= {e, f, g}
    kept = [i for i, s in enumerate(good.scenes) if s in (f, g)]
    mine = [i for i, s in enumerate(rows.scenes) if s in (f, g)]
    assert np.array_equal(rows.values[mine], good.values[kept])       # lossless formats of the same pixels


@pytest.mark.slow
def test_every_labelled_fruit_is_a_row_or_a_miss(tmp_path):
    root = tmp_path / "touching"
    fruit_scenes.write_dataset(root, 30, 4, touching=1.0, workers=1)
    kinds = list(fruit_scenes.KINDS)
    fruits = sum(len(json.loads((p / "labels.json").read_text())["objects"]) for p in root.iterdir() if p.is_dir())
    for front in (FrontEnd(separation=0), FrontEnd()):
        rows = labelled_rows(root, kinds, front)
        assert len(rows.labels) + len(rows.misses) == fruits
        assert all(m.endswith("(no object)") or " (merged with " in m for m in rows.misses)
    merged = lambda front: sum("merged" in m for m in labelled_rows(root, kinds, front).misses)
    assert merged(FrontEnd()) < merged(FrontEnd(separation=0, shadow_depth=0))   # separation splits touching fruits


def test_reclaim_gives_a_pale_fruit_its_outer_part_and_leaves_a_shadow_out():
    """A hand-made pair on a grey board (200 each): an ellipse (semi-axes 30 and 20, 1,881
    pixels) of a pale yellow (159, 155, 137), its channels' shares +5.8%, +3.1%, -8.9% of the
    board's (past shadow_chroma 16/256 = 6.25%: not shadow), in a ring (out to 1.6 in the
    ellipse's radius squared, 3,021 pixels in all) of a darker, paler (135, 132, 124), shares
    +3.6%, +1.3%, -4.9% (within 6.25% and 35% darker: shadow to the shadow test, but 0.56 of the
    way to the fruit's chromaticity), and apart from it a neutral shadow band (120 each)."""
    background = np.full((120, 160, 3), 200, np.uint8)
    yy, xx = np.mgrid[:120, :160]
    radius = ((xx - 60) / 30.0) ** 2 + ((yy - 60) / 20.0) ** 2
    frame = background.copy()
    frame[radius <= 1.6] = (135, 132, 124)
    frame[radius <= 1.0] = (159, 155, 137)
    frame[(xx >= 115) & (xx < 135) & (yy >= 30) & (yy < 90)] = 120
    assert ((radius <= 1.0).sum(), (radius <= 1.6).sum()) == (1881, 3021)
    bgr = lambda image: np.ascontiguousarray(image[:, :, ::-1])                  # noqa: E731
    (without,) = scene_features(bgr(background), bgr(frame), FrontEnd(reclaim=0))
    (reclaimed,) = scene_features(bgr(background), bgr(frame), FrontEnd(reclaim=6))
    # without: the core and the one ring whose 3x3 window still holds it
    assert without["area"] == 1989 and without["box"] == [30, 40, 91, 81]
    # with 6 steps: most of the ring (its ends along the long axis are 8 steps deep), no shadow
    assert reclaimed["area"] == 2773 and reclaimed["box"] == [24, 36, 97, 85]
    assert reclaimed["box"][2] < 115                                             # the band stays out


def _shifted_scenes(root, indices):
    """Scenes `indices` of the shifted style, seed 1, as `toolchain data` writes them."""
    for index in indices:
        background, frame, labels = fruit_scenes._render_scene((index, 1, 320, 240, "shifted", fruit_scenes.KINDS,
                                                               (1, 4), 0.2))
        folder = root / f"{index:06d}"
        folder.mkdir(parents=True)
        (folder / "background.jpg").write_bytes(background)
        (folder / "frame.jpg").write_bytes(frame)
        (folder / "labels.json").write_text(json.dumps(labels))


def test_join_and_core_keep_pale_fruits_whole_in_shifted_scenes(tmp_path):
    """Scenes 41 and 101 of the shifted style (seed 1): pale bananas and yellow mangoes that the
    separation cuts at a notch. Without `join` and `core` (and with the older colour test at 48)
    they leave 6 extra objects, and the mango of scene 41 is lost (its centre lies between its
    pieces); with the defaults every fruit is one row and there is no extra object."""
    _shifted_scenes(tmp_path, (41, 101))
    kinds = list(fruit_scenes.KINDS)
    before = labelled_rows(tmp_path, kinds, FrontEnd(join=0, core=0, colour=48))
    after = labelled_rows(tmp_path, kinds, FrontEnd())
    assert len(before.unlabelled) == 6 and before.misses == ["000041: yellow_mango (no object)"]
    assert not after.unlabelled and not after.misses and len(after.labels) == len(before.labels) + 1
    assert FrontEnd().join == 60 and len(labelled_rows(tmp_path, kinds, FrontEnd(join=0)).unlabelled) > 0


def test_front_end_settings_are_checked():
    with pytest.raises(UserError, match="light"):
        FrontEnd(light="sun")
    with pytest.raises(UserError, match="platform"):
        FrontEnd(platform=(1, 2))
    with pytest.raises(UserError, match="separation"):
        FrontEnd(separation=-1)


@pytest.mark.slow
def test_workers_give_the_rows_of_one_process(scenes):
    """Two processes share the scenes; the rows, misses and their kinds come out as from one."""
    kinds = list(fruit_scenes.KINDS)
    one = labelled_rows(scenes, kinds, FrontEnd(), workers=1)
    two = labelled_rows(scenes, kinds, FrontEnd(), workers=2)
    assert two.values.tolist() == one.values.tolist() and two.labels.tolist() == one.labels.tolist()
    assert (two.scenes, two.misses, two.missed_labels.tolist()) == (one.scenes, one.misses, one.missed_labels.tolist())
    assert one.scenes_read == 60 and len(one.missed_labels) == len(one.misses)
