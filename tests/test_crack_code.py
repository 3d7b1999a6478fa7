"""Crack code, region and slope codes against hand-computed values and OpenCV."""

import cv2
import numpy as np
import pytest

from toolchain.features.crack_code import boundary_pixels, corners, crack_code, largest_region, origin
from toolchain.features.slope_codes import encode, part_bounds, slope_codes

E, N, W, S = 0, 1, 2, 3


def test_single_pixel_has_four_steps_clockwise():
    mask = np.zeros((5, 5), bool)
    mask[2, 3] = True
    start, codes = crack_code(mask)
    assert start == (3, 2)
    assert codes.tolist() == [E, S, W, N]


@pytest.mark.parametrize("w,h", [(1, 1), (3, 1), (1, 4), (5, 3), (7, 7)])
def test_rectangle_gives_2_w_plus_h_steps_in_order(w, h):
    mask = np.zeros((12, 12), bool)
    mask[2:2 + h, 4:4 + w] = True
    start, codes = crack_code(mask)
    assert start == (4, 2)
    assert codes.tolist() == [E] * w + [S] * h + [W] * w + [N] * h


def test_origin_is_leftmost_pixel_of_first_row():
    mask = np.zeros((6, 6), bool)
    mask[1, 3:5] = True
    mask[2:5, 0:5] = True
    assert origin(mask) == (3, 1)


def test_object_touching_the_image_border():
    mask = np.ones((3, 4), bool)
    start, codes = crack_code(mask)
    assert start == (0, 0) and codes.tolist() == [E] * 4 + [S] * 3 + [W] * 4 + [N] * 3


def test_diagonal_neighbours_are_one_blob():
    mask = np.zeros((4, 4), bool)
    mask[1, 1] = mask[2, 2] = True
    start, codes = crack_code(mask)
    # around both pixels, passing twice through the corner they share
    assert codes.tolist() == [E, S, E, S, W, N, W, N]
    assert largest_region(mask.astype(np.uint8) * 255).sum() == 2


def random_blob(rng, size=24, steps=120):
    """A random 4-connected blob grown by a walk, with its holes filled (simply connected)."""
    mask = np.zeros((size, size), np.uint8)
    x = y = size // 2
    for _ in range(steps):
        mask[y, x] = 1
        dx, dy = [(1, 0), (-1, 0), (0, 1), (0, -1)][rng.integers(4)]
        x = int(np.clip(x + dx, 1, size - 2))
        y = int(np.clip(y + dy, 1, size - 2))
    # fill holes: flood the background from the frame, everything not reached is object
    flood = mask.copy()
    cv2.floodFill(flood, np.zeros((size + 2, size + 2), np.uint8), (0, 0), 2)
    return flood != 2


def outer_edge_count(mask):
    padded = np.pad(mask, 1)
    return int((padded[1:, :] != padded[:-1, :]).sum() + (padded[:, 1:] != padded[:, :-1]).sum())


def shoelace(points):
    x, y = points[:, 0].astype(np.int64), points[:, 1].astype(np.int64)
    return (np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1])) // 2 if len(points) else 0


@pytest.mark.parametrize("seed", range(40))
def test_random_simply_connected_masks(seed):
    rng = np.random.default_rng(seed)
    mask = random_blob(rng)
    start, codes = crack_code(mask)
    path = corners(start, codes)
    assert (path[0] == path[-1]).all(), "the walk closes"
    assert len(codes) == outer_edge_count(mask), "one step per white/black pixel edge"
    assert shoelace(path) == mask.sum(), "clockwise on screen encloses every pixel once"
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    assert len(contours) == 1
    opencv = {tuple(p) for p in contours[0].reshape(-1, 2).tolist()}
    ours = {tuple(p) for p in boundary_pixels(start, codes).tolist()}
    assert ours == opencv


def test_largest_region_and_min_area():
    mask = np.zeros((10, 10), np.uint8)
    mask[0:2, 0:2] = 255          # 4 pixels
    mask[5:9, 5:8] = 255          # 12 pixels
    region = largest_region(mask)
    assert region.sum() == 12 and region[5, 5]
    assert largest_region(mask, min_area=13) is None
    assert largest_region(np.zeros((4, 4), np.uint8)) is None


def test_part_bounds_round_half_up():
    assert part_bounds(32, 16).tolist() == list(range(0, 33, 2))
    # 10 steps into 4 parts: 0, 2.5, 5, 7.5, 10 -> halves go up
    assert part_bounds(10, 4).tolist() == [0, 3, 5, 8, 10]


def test_square_slope_codes_are_exact():
    mask = np.zeros((12, 12), bool)
    mask[2:10, 2:10] = True          # 8 x 8: 32 steps, 2 per part
    start, codes = crack_code(mask)
    slopes = slope_codes(start, codes, parts=16, levels=32)
    assert slopes.tolist() == [0] * 4 + [24] * 4 + [16] * 4 + [8] * 4
    # a clockwise walk turns right by a quarter (-8) at each corner; straight is 16
    assert encode(slopes, 32, "difference").tolist() == [8, 16, 16, 16] * 4


def test_rectangle_slopes_hand_computed():
    mask = np.zeros((10, 10), bool)
    mask[1:3, 1:7] = True            # w=6, h=2: E*6 S*2 W*6 N*2, 16 steps
    start, codes = crack_code(mask)
    # 4 parts of 4 steps: EEEE, EESS (chord (2, 2): 315 deg), WWWW, WWNN (chord (-2, -2): 135 deg)
    slopes = slope_codes(start, codes, parts=4, levels=8)
    assert slopes.tolist() == [0, 7, 4, 3]


def test_slope_of_a_general_chord():
    # one part over the whole walk of a 1-pixel object: chord is zero -> angle 0 -> code 0;
    # two parts: E S (chord (1, 1) -> 315 deg) and W N (chord (-1, -1) -> 135 deg)
    mask = np.zeros((3, 3), bool)
    mask[1, 1] = True
    start, codes = crack_code(mask)
    assert slope_codes(start, codes, parts=2, levels=32).tolist() == [28, 12]
    with pytest.raises(ValueError):
        slope_codes(start, codes, parts=8, levels=32)
