"""Fruit sorting-platform scene pairs (seed 002): determinism, the paper's Table 2/3 appearance,
touching or separated fruits, background = frame without fruits, and the shifted style."""

import json

import cv2
import numpy as np
import pytest
import yaml

from toolchain.data import fruit_scenes as fs
from toolchain.data.fruit_scenes import KINDS, TABLE2, TABLE3, measure, render_pair, write_dataset

SAMPLES = 10


def folder_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    card = write_dataset(tmp_path / "a", 4, 5, 200, 150, "lab", workers=1)
    write_dataset(tmp_path / "b", 4, 5, 200, 150, "lab", workers=2)
    write_dataset(tmp_path / "c", 4, 6, 200, 150, "lab", workers=1)
    a, b, c = (folder_bytes(tmp_path / n) for n in "abc")
    assert a == b
    assert a.keys() == c.keys() and all(a[k] != c[k] for k in a if k.endswith(".jpg"))
    assert "000003/background.jpg" in a and "000003/frame.jpg" in a
    labels = json.loads(a["000002/labels.json"])
    assert labels["objects"] and set(labels["objects"][0]) == {"kind", "box", "centre"}
    frame = cv2.imdecode(np.frombuffer(a["000002/frame.jpg"], np.uint8), cv2.IMREAD_COLOR)
    assert frame.shape == (150, 200, 3)
    on_disk = yaml.safe_load(a["card.yaml"])
    assert on_disk["objects"] == card["objects"] and sum(card["objects"].values()) == sum(
        len(json.loads(a[f"{i:06d}/labels.json"])["objects"]) for i in range(4))


@pytest.fixture(scope="module")
def lab_samples():
    out = {}
    for k, kind in enumerate(KINDS):
        rows = []
        for i in range(SAMPLES):
            background, frame, objects = render_pair(np.random.default_rng([11, k, i]), [kind], 320, 240, "lab")
            assert len(objects) == 1 and objects[0]["kind"] == kind
            rows.append(measure(objects[0]["mask"], frame))
        out[kind] = rows
    return out


def fraction(rows, test):
    return np.mean([bool(test(r)) for r in rows])


@pytest.mark.parametrize("kind", KINDS)
def test_colour_inside_table2(lab_samples, kind):
    hues, saturation, value = TABLE2[kind]
    rows = lab_samples[kind]
    assert fraction(rows, lambda r: fs.hue_inside(r["hue"], hues)) >= 0.8
    assert fraction(rows, lambda r: fs.inside(r["saturation"], saturation)) >= 0.8
    assert fraction(rows, lambda r: fs.inside(r["value"], value)) >= 0.8


# Exceptions to Table 3, each with its reason (also in fs.SHAPE_EXCEPTIONS):
# * green/yellow pear, fig, mangosteen print a body ratio < 1, impossible for long/short; only its
#   reciprocal agrees with the same row's eccentricity, so 1/interval is what is drawn and checked.
RECIPROCAL_RATIO = ("green_pear", "yellow_pear", "fig", "mangosteen")
# * banana (0.01-0.09 at ratio 5-6) and the mangoes (0.31-0.37, 0.39-0.43 at ratios 2.5-3.2, 1.9-2.1)
#   cannot reach the table's roundness with a plausible outline; what the smooth shapes measure instead:
ROUNDNESS_INSTEAD = {"banana": (0.30, 0.50), "yellow_mango": (0.60, 0.80), "green_mango": (0.75, 0.90)}


@pytest.mark.parametrize("kind", KINDS)
def test_shape_inside_table3(lab_samples, kind):
    roundness, eccentricity, body_ratio = TABLE3[kind]
    rows = lab_samples[kind]
    if kind in RECIPROCAL_RATIO:
        assert body_ratio[1] < 1
        body_ratio = (1 / body_ratio[1], 1 / body_ratio[0])
    assert fs.body_ratio_interval(kind) == pytest.approx(body_ratio)
    assert fraction(rows, lambda r: fs.inside(r["body_ratio"], body_ratio)) >= 0.8
    assert fraction(rows, lambda r: fs.inside(r["eccentricity"], eccentricity)) >= 0.8
    if kind in ROUNDNESS_INSTEAD:
        assert set(ROUNDNESS_INSTEAD) == set(fs.ROUNDNESS_NOT_DRAWN)
        assert fraction(rows, lambda r: fs.inside(r["roundness"], ROUNDNESS_INSTEAD[kind])) >= 0.8
        assert fraction(rows, lambda r: fs.inside(r["roundness"], roundness)) == 0
    else:
        assert fraction(rows, lambda r: fs.inside(r["roundness"], roundness)) >= 0.8


def test_measure_of_a_disc_and_an_ellipse():
    disc = np.zeros((100, 100), np.uint8)
    cv2.circle(disc, (50, 50), 30, 1, -1)
    m = measure(disc)
    assert m["roundness"] == pytest.approx(1, abs=0.02) and m["body_ratio"] == pytest.approx(1, abs=0.02)
    ellipse = np.zeros((100, 140), np.uint8)
    cv2.ellipse(ellipse, (70, 50), (60, 20), 30, 0, 360, 1, -1)
    m = measure(ellipse)
    assert m["body_ratio"] == pytest.approx(3, rel=0.03)
    assert m["eccentricity"] == pytest.approx(np.sqrt(8) / 3, abs=0.01)
    assert m["roundness"] == pytest.approx(0.663, abs=0.015)   # 4 pi S / L^2 of a 3:1 ellipse (Ramanujan L)


def scenes(touching, count=6, style="lab"):
    kinds = ["green_apple", "orange", "fig", "kiwifruit"]
    return [render_pair(np.random.default_rng([21, i]), kinds, 320, 240, style, touching) for i in range(count)]


def test_touching_masks_touch_and_separate_ones_do_not():
    kernel = np.ones((3, 3), np.uint8)
    for touching in (True, False):
        for _, _, objects in scenes(touching):
            assert len(objects) == 4
            masks = [o["mask"] for o in objects]
            assert sum(m.sum() for m in masks) == np.logical_or.reduce(masks).sum()    # never overlapping
            for i, m in enumerate(masks):
                grown = cv2.dilate(m.astype(np.uint8), kernel).astype(bool)
                touches = any((grown & other).any() for j, other in enumerate(masks) if j != i)
                assert touches == touching


def test_background_is_the_frame_without_the_fruits():
    for background, frame, objects in scenes(False, 4):
        union = np.logical_or.reduce([o["mask"] for o in objects]).astype(np.uint8)
        size = max(o["box"][2] - o["box"][0] for o in objects)
        near = cv2.dilate(union, np.ones((size // 2, size // 2), np.uint8)).astype(bool)   # fruits and shadows
        difference = np.abs(frame.astype(np.int16) - background.astype(np.int16)).max(axis=2)
        assert difference[~near].mean() < 4
        assert difference[union.astype(bool)].mean() > 40
        for o in objects:
            x0, y0, x1, y1 = o["box"]
            ys, xs = np.nonzero(o["mask"])
            assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == (x0, y0, x1, y1)


def test_shifted_differs_from_lab():
    lab, shifted = scenes(False, 4, "lab"), scenes(False, 4, "shifted")

    def platform(pairs):
        return np.mean([b.reshape(-1, 3).mean(axis=0) for b, _, _ in pairs], axis=0)

    def noise(pairs):   # high-pass of the empty platform
        return np.mean([np.abs(b.astype(np.float32) - cv2.blur(b, (3, 3)).astype(np.float32)).mean()
                        for b, _, _ in pairs])

    def area(pairs):
        return np.mean([o["mask"].sum() for _, _, objects in pairs for o in objects])

    assert platform(lab).mean() > 1.1 * platform(shifted).mean()     # dimmer light (gain 0.6-0.85)
    # the same platform paint (part of the machine): the empty platform's chromaticity stays
    # the lab board's up to the shifted light's tint (+-12% on R and B against G)
    for b, _, _ in shifted:
        mean = b.reshape(-1, 3).astype(np.float64).mean(axis=0)
        board = np.float64(fs._STYLE["lab"].platform)
        assert np.abs(mean / mean[1] - board / board[1]).max() < 0.16
    assert fs._STYLE["shifted"].platform == fs._STYLE["lab"].platform
    assert noise(shifted) > 1.5 * noise(lab)
    assert area(shifted) > 1.2 * area(lab)                            # lower camera: larger fruit


def test_unknown_style_or_kind_is_refused():
    with pytest.raises(Exception, match="style"):
        render_pair(np.random.default_rng(0), ["grape"], 320, 240, "night")
    with pytest.raises(Exception, match="kind"):
        render_pair(np.random.default_rng(0), ["durian"], 320, 240, "lab")
