"""Colour filter: hue wrap for red, RGB bounds, the side-face rule, clean-up."""

import cv2
import numpy as np

from toolchain.features.colour_filter import colour_mask


def hsv_image(pixels):
    """BGR image from a row of HSV (OpenCV units) pixels."""
    return cv2.cvtColor(np.uint8([pixels]), cv2.COLOR_HSV2BGR)


def test_hue_range_wraps_through_zero():
    image = hsv_image([[175, 200, 200], [2, 200, 200], [9, 200, 200], [90, 200, 200], [176, 40, 200]])
    mask = colour_mask(image, "hsv", [170, 70, 30], [8, 255, 255])
    assert (mask[0] > 0).tolist() == [True, True, False, False, False]


def test_plain_hue_range_and_value_bounds():
    image = hsv_image([[60, 200, 200], [60, 200, 20], [100, 200, 200]])
    mask = colour_mask(image, "hsv", [50, 70, 30], [70, 255, 255])
    assert (mask[0] > 0).tolist() == [True, False, False]


def test_rgb_bounds_are_in_rgb_order():
    bgr = np.uint8([[[20, 30, 220], [220, 30, 20]]])          # a red pixel, then a blue one
    mask = colour_mask(bgr, "rgb", [150, 0, 0], [255, 80, 80])
    assert (mask[0] > 0).tolist() == [True, False]


def test_relative_value_drops_a_darker_side_face_next_to_the_top_face():
    image = np.zeros((40, 60, 3), np.uint8)
    image[10:30, 10:30] = (30, 30, 200)        # top face, bright red
    image[10:30, 30:36] = (15, 15, 100)        # side face, same hue, half as bright
    image[10:30, 45:55] = (15, 15, 100)        # a lone dim red piece far away: nothing brighter nearby
    kept = colour_mask(image, "hsv", [170, 70, 30], [8, 255, 255], relative_value=0.75, relative_radius=6) > 0
    assert kept[12:28, 12:28].all()
    assert not kept[12:28, 31:36].any()
    assert kept[12:28, 47:53].all()
    everything = colour_mask(image, "hsv", [170, 70, 30], [8, 255, 255]) > 0
    assert everything[12:28, 31:36].all()


def test_clean_up_removes_specks_and_fills_pinholes():
    image = np.zeros((40, 40, 3), np.uint8)
    image[5:35, 5:35] = (30, 30, 200)
    image[20, 20] = 0                          # pinhole
    image[2, 38] = (30, 30, 200)               # speck
    mask = colour_mask(image, "hsv", [170, 70, 30], [8, 255, 255], clean_up=3) > 0
    assert mask[20, 20] and not mask[2, 38]
