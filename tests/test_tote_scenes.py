"""Tote-scene renderer: determinism, what owner, kinds and areas promise the dataset writer, the
box of a hand-drawn object, the camera homography that warps image and owner alike, and that the
parts module stands on its own."""

import ast
import hashlib
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from toolchain.data import tote_parts as parts
from toolchain.data import tote_scenes as tote
from toolchain.data.tote_scenes import CLASSES, STYLES, ToteView, camera_matrix, map_points, render

SIZES = ((256, 256), (320, 240))
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenes():
    return {size: [render(np.random.default_rng([21, i]), *size) for i in range(40)] for size in SIZES}


def digest(view: ToteView) -> str:
    text = repr((view.kinds, view.areas, view.jpeg_quality)).encode()
    return hashlib.sha256(view.image.tobytes() + view.owner.tobytes() + text).hexdigest()


def test_names():
    assert STYLES == ("tote",)
    assert CLASSES == ("blank", "ring", "flange", "bracket", "hand")


def test_same_seed_same_bytes_another_seed_differs():
    one, two = (render(np.random.default_rng([3, 7])) for _ in range(2))
    assert one.image.tobytes() == two.image.tobytes()
    assert one.owner.tobytes() == two.owner.tobytes()
    assert (one.kinds, one.areas, one.jpeg_quality) == (two.kinds, two.areas, two.jpeg_quality)
    other = render(np.random.default_rng([3, 8]))
    assert other.image.tobytes() != one.image.tobytes()


def test_same_bytes_in_a_fresh_single_threaded_process():
    script = ("import cv2, numpy as np; cv2.setNumThreads(1); "
              "import sys; sys.path.insert(0, 'tests'); import test_tote_scenes as t; "
              "from toolchain.data.tote_scenes import render; "
              "print(t.digest(render(np.random.default_rng([3, 7]), 320, 240)))")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == digest(render(np.random.default_rng([3, 7]), 320, 240))


@pytest.mark.parametrize("size", SIZES)
def test_views_keep_their_promises(scenes, size):
    width, height = size
    for view in scenes[size]:
        assert view.image.shape == (height, width, 3) and view.image.dtype == np.uint8
        assert view.owner.shape == (height, width) and view.owner.dtype == np.int16
        assert set(view.kinds) <= set(CLASSES)
        assert len(view.areas) == len(view.kinds) and all(type(a) is int and a > 0 for a in view.areas)
        assert view.owner.min() >= -2 and view.owner.max() < len(view.kinds)
        assert 55 <= view.jpeg_quality <= 92
        assert 3 <= sum(kind != "hand" for kind in view.kinds) <= 10


@pytest.mark.parametrize("size", SIZES)
def test_areas_bound_what_is_seen_and_objects_lie_in_frame(scenes, size):
    for view in scenes[size]:
        for index, area in enumerate(view.areas):
            seen = view.owner == index
            assert seen.sum() <= area * 1.1
            # wholly in frame: a box from these pixels never stops at the border
            assert not (seen[0].any() or seen[-1].any() or seen[:, 0].any() or seen[:, -1].any())


@pytest.mark.parametrize("size", SIZES)
def test_the_hand_is_on_top_and_its_area_is_exactly_what_is_seen(scenes, size):
    with_hand = [v for v in scenes[size] if "hand" in v.kinds]
    assert with_hand
    for view in with_hand:
        assert view.kinds.count("hand") == 1 and view.kinds[-1] == "hand"
        # nothing lies on the hand, and the arm (-2) is not counted in it
        assert (view.owner == len(view.kinds) - 1).sum() == view.areas[-1]


def test_the_mix_of_scenes(scenes):
    views = [v for size in SIZES for v in scenes[size]]
    assert {kind for v in views for kind in v.kinds} == set(CLASSES)
    hands = np.mean(["hand" in v.kinds for v in views])
    assert 0.15 <= hands <= 0.45
    assert np.mean([(v.owner == -2).any() for v in views]) >= 0.8


def edges(view: ToteView) -> np.ndarray:
    grey = cv2.cvtColor(view.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))


def on_outlines(strength: np.ndarray, owner: np.ndarray) -> float:
    """Mean image gradient on the outlines of the labelled objects in `owner`."""
    labelled = owner >= 0
    outline = np.zeros_like(labelled)
    across, down = labelled[:, 1:] != labelled[:, :-1], labelled[1:] != labelled[:-1]
    # both pixels of each change, so the outline is not biased half a pixel one way
    outline[:, 1:] |= across
    outline[:, :-1] |= across
    outline[1:] |= down
    outline[:-1] |= down
    return float(strength[outline].mean())


def test_owner_outlines_lie_on_the_image_edges(scenes):
    """Warped alike: owner's outlines sit best on the image's edges unmoved, worse moved a pixel
    any way, much worse moved three."""
    views = scenes[(256, 256)][:20]
    strengths = [edges(v) for v in views]

    def moved(dy, dx):
        return np.mean([on_outlines(s, np.roll(v.owner, (dy, dx), axis=(0, 1))) for s, v in zip(strengths, views)])
    aligned = moved(0, 0)
    assert all(aligned > moved(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)
    assert aligned > 1.3 * max(moved(3, 3), moved(-3, -3), moved(3, -3), moved(-3, 3))
    inside = np.mean([v.image[v.owner >= 0].mean(0) for v in views], axis=0)
    outside = np.mean([v.image[v.owner == -1].mean(0) for v in views], axis=0)
    assert np.abs(inside - outside).max() > 10


def test_a_warped_world_keeps_colour_and_owner_together():
    camera = camera_matrix(96, 80, 0.7, [[6, -4], [-8, 5], [3, 9], [-5, -7]])
    world = tote._empty_world(camera, tote._random_lights(np.random.default_rng(0), camera, 96, 80), grey=0.0)
    centre = map_points(camera.to_world, [[48, 40]])[0].round().astype(int)
    rows, cols = slice(centre[1] - 15, centre[1] + 15), slice(centre[0] - 20, centre[0] + 20)
    world.colour[rows, cols] = (0.0, 0.0, 1.0)
    world.owner[rows, cols] = 0
    image, owner = tote._photograph(world, camera, 96, 80)
    inner = cv2.erode((owner == 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert inner.sum() > 800
    assert np.allclose(image[inner], (0.0, 0.0, 1.0), atol=1e-5)
    assert np.allclose(image[owner == -1][:, 2], 0.0, atol=0.51)  # only edge pixels blend
    world.footprints.append((world.owner == 0, 0, 0))
    assert tote._image_areas(world, camera, 96, 80) == [int((owner == 0).sum())]


def identity_world(width=96, height=64):
    camera = camera_matrix(width, height, 0.0, np.zeros((4, 2)), margin=0)
    lights = tote._random_lights(np.random.default_rng(0), camera, width, height)
    return camera, tote._empty_world(camera, lights)


def box(owner: np.ndarray, index: int) -> tuple:
    ys, xs = np.nonzero(owner == index)
    return xs.min(), ys.min(), xs.max(), ys.max()


def test_the_box_of_a_drawn_object_matches_its_hand_computed_extent():
    camera, world = identity_world()
    metal = parts.finish((0.6, 0.6, 0.6), (0.5, 0.5, 0.5), 16)
    tote._paint(world, parts.washer(12.0, 6.0, 3.0, 1.0, metal), (30.0, 30.0), 0.0, "ring")
    tote._paint(world, parts.bar(30.0, 8.0, 3, 2.0, metal, lambda c: 1.0), (70.5, 20.5), 0.0, "bracket")
    tote._paint(world, parts.bar(30.0, 8.0, 2, 2.0, metal, lambda c: 1.0), (70.5, 45.5), math.pi / 2, "bracket")
    image, owner = tote._photograph(world, camera, 96, 64)
    expected = [(18, 18, 42, 42), (55.5, 16.5, 85.5, 24.5), (66.5, 30.5, 74.5, 60.5)]  # centre -+ half extents
    for index, want in enumerate(expected):
        assert np.abs(np.array(box(owner, index)) - want).max() <= 1
    # the ring's pixels are exactly the pixel centres between its radii
    ys, xs = np.mgrid[:64, :96]
    distance = np.hypot(xs - 30, ys - 30)
    assert np.array_equal(owner == 0, (distance > 6) & (distance < 12))
    areas = tote._image_areas(world, camera, 96, 64)
    assert areas == [int((owner == i).sum()) for i in range(3)]
    # three holes of 0.28 * width in a 30 x 8 bar with rounded corners
    assert areas[1] == pytest.approx(30 * 8 - 3 * math.pi * 2.24 ** 2 - (4 - math.pi) * 1.2 ** 2, rel=0.05)
    assert np.abs(image[owner == 0].mean(0) - image[owner == -1].mean(0)).max() > 0.02


def test_the_parts_stand_without_the_scene():
    """Imports go one way, tote_scenes on tote_parts; and the placer's builders are every class
    but the hand, which is placed apart, arm and all."""
    tree = ast.parse(Path(parts.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported |= {node.module or ""} | {alias.name for alias in node.names}
    assert "numpy" in imported and not any("tote_scenes" in name for name in imported)
    assert set(parts.BUILDERS) == set(CLASSES) - {"hand"}


def test_homography_maps_hand_computed_points():
    plain = camera_matrix(64, 48, 0.0, np.zeros((4, 2)), margin=0)
    assert plain.size == (64, 48)
    assert np.allclose(plain.to_image, np.eye(3))
    margin = camera_matrix(64, 48, 0.0, np.zeros((4, 2)), margin=2)
    assert margin.size == (68, 52)
    assert np.allclose(map_points(margin.to_world, [[0, 0], [63, 47]]), [[2, 2], [65, 49]])
    # a quarter turn about the frame centre (31.5, 31.5): image +x becomes world +y
    turned = camera_matrix(64, 64, math.pi / 2, np.zeros((4, 2)), margin=0)
    assert np.allclose(map_points(turned.to_world, [[41.5, 31.5], [31.5, 21.5]]), [[31.5, 41.5], [41.5, 31.5]])
    # keystone: the first frame corner moves by its offset, the opposite one stays put
    frame = np.array([[-0.5, -0.5], [63.5, -0.5], [63.5, 47.5], [-0.5, 47.5]])
    keyed = camera_matrix(64, 48, 0.0, [[5, 3], [0, 0], [0, 0], [0, 0]], margin=0)
    world = map_points(keyed.to_world, frame)
    assert np.allclose(world[0] - world[2], frame[0] + (5, 3) - frame[2])
    assert np.allclose(world[1] - world[2], frame[1] - frame[2])
    assert np.allclose(map_points(keyed.to_image, world), frame)
    assert tote._scale_at(plain, (10.0, 20.0)) == pytest.approx(1.0)


def test_random_cameras_see_only_the_world_they_render():
    rng = np.random.default_rng(5)
    for _ in range(50):
        camera = tote._random_camera(rng, 320, 240)
        seen = map_points(camera.to_world, [[-0.5, -0.5], [319.5, -0.5], [319.5, 239.5], [-0.5, 239.5]])
        assert (seen >= 0).all() and (seen[:, 0] <= camera.size[0]).all() and (seen[:, 1] <= camera.size[1]).all()
        # corners jittered by at most 12 % of the side: the quadrilateral keeps its orientation
        edges = np.roll(seen, -1, axis=0) - seen
        turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        assert (turns > 0).all()


def test_the_dataset_writer_labels_tote_scenes_by_the_bin_scenes_rules(tmp_path):
    from toolchain.data import bin_scenes
    from toolchain.data.yolo_labels import read_yolo
    assert CLASSES == bin_scenes.CLASSES          # the same five classes, in the same order
    card = bin_scenes.write_dataset(tmp_path / "tote", 6, (0.5, 0.0, 0.5), 2, 128, 96, "tote", 1)
    assert card["style"] == "tote" and card["generator"] == {"renderer": "tote_scenes"}
    samples = read_yolo(tmp_path / "tote", "train")[0] + read_yolo(tmp_path / "tote", "test")[0]
    assert len(samples) == 6
    # Image 4 again, by hand: its labels are the boxes of the objects at least 30% visible.
    view = render(np.random.default_rng([2, 4]), 128, 96)
    expected = []
    for index, (kind, area) in enumerate(zip(view.kinds, view.areas)):
        ys, xs = np.nonzero(view.owner == index)
        if len(xs) >= 0.3 * area:
            x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
            expected.append([bin_scenes.CLASSES.index(kind), (x0 + x1) / 256, (y0 + y1) / 192, (x1 - x0) / 128,
                             (y1 - y0) / 96])
    lines = (tmp_path / "tote" / "labels" / "test" / "000004.txt").read_text().split("\n")
    found = [[float(v) for v in line.split()] for line in lines if line]
    assert len(found) == len(expected) > 0
    np.testing.assert_allclose(found, expected, atol=1e-6)
