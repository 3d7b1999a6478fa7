"""Image folders: class order, reported junk, per-class seeded split."""

import numpy as np
import pytest

from toolchain.data.image_folder import read_image, scan, split_counts, split_indices, split_order
from toolchain.errors import UserError


def test_scan_orders_by_class_then_name_and_reports_the_rest(tmp_path):
    for name in ("b/2.png", "b/1.jpg", "a/z.JPG", "a/notes.txt", "other/x.png"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    found = scan(tmp_path, ["b", "a", "missing"])
    assert [p.relative_to(tmp_path).as_posix() for p in found.paths] == ["b/1.jpg", "b/2.png", "a/z.JPG"]
    assert found.labels == [0, 0, 1]
    assert any("other" in line and "not one of the classes" in line for line in found.ignored)
    assert any("notes.txt: not an image file" in line for line in found.ignored)


def test_scan_errors(tmp_path):
    with pytest.raises(UserError, match="no such dataset folder"):
        scan(tmp_path / "nope", ["a"])
    (tmp_path / "a").mkdir()
    with pytest.raises(UserError, match="no images"):
        scan(tmp_path, ["a"])


def test_unreadable_images_are_named(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "junk.jpg").write_bytes(b"not a jpeg at all")
    assert read_image(tmp_path / "empty.png") == (None, f"{tmp_path / 'empty.png'}: empty file")
    image, problem = read_image(tmp_path / "junk.jpg")
    assert image is None and "junk.jpg: not a readable image" in problem


def test_split_is_per_class_seeded_and_complete():
    labels = [0] * 10 + [1] * 5 + [2] * 1
    split = split_indices(labels, [0.6, 0.2, 0.2], seed=3)
    labels = np.asarray(labels)
    counts = {name: np.bincount(labels[idx], minlength=3).tolist() for name, idx in split.items()}
    # 10 -> 6/2/2; 5 -> 3/1/1; 1 -> round(0.6)=1/0/0
    assert counts == {"train": [6, 3, 1], "val": [2, 1, 0], "test": [2, 1, 0]}
    together = np.sort(np.concatenate(list(split.values())))
    assert together.tolist() == list(range(16))
    again = split_indices(labels, [0.6, 0.2, 0.2], seed=3)
    assert all(np.array_equal(split[k], again[k]) for k in split)
    other = split_indices(labels, [0.6, 0.2, 0.2], seed=4)
    assert not np.array_equal(split["test"], other["test"])


def test_split_order_cuts_in_order_by_the_one_split_rule():
    parts = split_order(np.arange(10)[::-1], (0.6, 0.2, 0.2))
    assert {k: v.tolist() for k, v in parts.items()} == {"train": [9, 8, 7, 6, 5, 4], "val": [3, 2], "test": [1, 0]}
    # 3 x 0.5 rounds to 2 (half to even) twice: val gets what train leaves, test nothing
    assert split_counts(3, (0.5, 0.5, 0)) == {"train": 2, "val": 1, "test": 0}
    assert split_counts(7, [3, 1, 1]) == {"train": 4, "val": 1, "test": 2}     # fractions need not add up to 1
    with pytest.raises(UserError, match="three non-negative"):
        split_order(np.arange(4), (0, 0, 0))
