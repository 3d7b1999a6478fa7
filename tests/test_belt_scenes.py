"""The held-out belt renderer (toolchain/data/belt_scenes.py): deterministic pairs in the documented
layout, labels that fit what is drawn, and colours and shapes after the paper's tables."""

import json

import cv2
import numpy as np
import pytest

from toolchain.data import belt_scenes, fruit_scenes
from toolchain.features.fruit_dataset import FrontEnd, labelled_rows

TABLES = (fruit_scenes.TABLE2, fruit_scenes.TABLE3)


def test_the_same_seed_gives_the_same_pair_and_another_seed_another():
    a = belt_scenes.scene_pair(3, 11, 320, 240, fruit_scenes.KINDS, (2, 4), 0.2, TABLES)
    b = belt_scenes.scene_pair(3, 11, 320, 240, fruit_scenes.KINDS, (2, 4), 0.2, TABLES)
    c = belt_scenes.scene_pair(3, 12, 320, 240, fruit_scenes.KINDS, (2, 4), 0.2, TABLES)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0]) and not np.array_equal(a[1], c[1])


@pytest.mark.parametrize("kind", fruit_scenes.KINDS)
def test_each_kind_is_drawn_after_the_tables(kind):
    ratios, hues = [], []
    for seed in range(6):
        background, frame, objects, _, _ = belt_scenes.scene_pair(0, seed, 480, 360, (kind,), (1, 1), 0.0, TABLES)
        (fruit,) = objects
        x0, y0, x1, y1 = fruit["box"]
        assert x0 <= fruit["centre"][0] < x1 and y0 <= fruit["centre"][1] < y1
        ratios.append(fruit_scenes.measure(fruit["mask"].astype(np.uint8))["body_ratio"])
        # the colour against the belt under the same light: corrected as the front end does
        inside = fruit["mask"]
        corrected = (frame[inside].astype(float).mean(0) * np.array(belt_scenes.BELT_RGB[::-1]) /
                     background[inside].astype(float).mean(0))
        hsv = cv2.cvtColor(np.uint8([[np.clip(corrected, 0, 255)]]), cv2.COLOR_BGR2HSV_FULL)[0, 0]
        hues.append(int(hsv[0]) * 360 // 256)
    low, high = fruit_scenes.TABLE3[kind][2]
    if high < 1:
        low, high = 1 / high, 1 / low
    assert low * 0.8 <= np.median(ratios) <= high * 1.25, ratios          # drawn, then seen through the camera
    ranges = fruit_scenes.TABLE2[kind][0]
    near = [min(min(abs(h - lo), abs(h - hi), 360 - abs(h - lo), 360 - abs(h - hi)) if not lo <= h <= hi else 0
                for lo, hi in ranges) for h in hues]
    assert np.median(near) <= 12, (hues, ranges)                          # shading, tint and JPEG move it a little


def test_write_dataset_writes_belt_scenes_the_front_end_reads(tmp_path):
    card = fruit_scenes.write_dataset(tmp_path / "belt", 12, 5, style="belt", workers=1)
    assert card["style"] == "belt" and card["generator"]["renderer"] == "belt_scenes"
    labels = json.loads((tmp_path / "belt" / "000000" / "labels.json").read_text())
    assert labels["style"] == "belt" and all(o["kind"] in fruit_scenes.KINDS for o in labels["objects"])
    fruits = sum(len(json.loads((p / "labels.json").read_text())["objects"])
                 for p in (tmp_path / "belt").iterdir() if p.is_dir())
    rows = labelled_rows(tmp_path / "belt", list(fruit_scenes.KINDS), FrontEnd(platform=belt_scenes.BELT_RGB))
    assert len(rows.labels) + len(rows.misses) == fruits and len(rows.labels) >= 0.7 * fruits
