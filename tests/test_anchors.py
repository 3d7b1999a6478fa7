"""k-means anchors with IoU distance: found clusters, order, determinism, cfg edit."""

from pathlib import Path

import numpy as np
import pytest

from toolchain.data.anchors import box_shapes, dataset_anchors, kmeans_anchors, mean_iou, shape_iou
from toolchain.data.labelled_image import LabelledImage
from toolchain.errors import UserError
from toolchain.models.darknet_cfg import parse_cfg, read_cfg, set_anchors, write_cfg, yolo_heads
from conftest import STOCK_CFG as STOCK


def clustered_shapes(seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[12, 10], [40, 80], [150, 120]])
    return np.concatenate([c * rng.uniform(0.95, 1.05, (100, 2)) for c in centres]), centres


def test_kmeans_finds_the_clusters_sorted_by_area():
    shapes, centres = clustered_shapes()
    anchors = kmeans_anchors(shapes, 3, seed=1)
    assert np.allclose(anchors.sizes, centres, rtol=0.03)
    assert np.all(np.diff(anchors.sizes.prod(1)) > 0)
    assert anchors.mean_iou == pytest.approx(mean_iou(shapes, anchors.sizes))
    assert anchors.mean_iou > 0.9


def test_shape_iou_and_mean_iou_by_hand():
    # 2 x 3 on 3 x 2, same centre: intersection 2 x 2 = 4, union 6 + 6 - 4 = 8
    assert shape_iou(np.array([[2.0, 3.0]]), np.array([[3.0, 2.0]])).tolist() == [[0.5]]
    # each box against its best anchor: 2 x 3 -> 3 x 2 (0.5) or 1 x 1 (1/6); 1 x 1 -> 1 x 1 (1)
    assert mean_iou(np.array([[2.0, 3.0], [1.0, 1.0]]), np.array([[3.0, 2.0], [1.0, 1.0]])) == 0.75
    assert mean_iou(np.zeros((0, 2)), np.array([[3.0, 2.0]])) == 0.0


def test_kmeans_on_two_hand_clusters():
    """Anchors are the clusters' mean shapes, smallest area first, with their mean IoU."""
    shapes = np.array([[100, 50], [10, 10], [100, 70], [14, 10]], float)
    # clusters {10x10, 14x10} -> 12 x 10 and {100x50, 100x70} -> 100 x 60. IoU of each box with its
    # anchor (same centre): 100/120, 120/140, 5000/6000, 6000/7000 -> mean (5/6 + 6/7) / 2 = 71/84.
    for seed in (0, 1):
        anchors = kmeans_anchors(shapes, 2, seed=seed)
        assert anchors.sizes.tolist() == [[12.0, 10.0], [100.0, 60.0]]
        assert anchors.mean_iou == pytest.approx(71 / 84, abs=1e-12)


def test_kmeans_is_deterministic_by_seed():
    shapes = np.random.default_rng(5).uniform(5, 200, (400, 2))
    a, b = kmeans_anchors(shapes, 6, seed=2), kmeans_anchors(shapes, 6, seed=2)
    assert np.array_equal(a.sizes, b.sizes) and a.mean_iou == b.mean_iou
    assert kmeans_anchors(shapes, 6, seed=2).mean_iou >= kmeans_anchors(shapes, 3, seed=2).mean_iou


def test_shapes_follow_the_letterbox_and_anchors_go_into_the_cfg():
    wide = LabelledImage(Path("a.jpg"), np.array([[0.5, 0.5, 0.5, 0.5]], np.float32), np.array([0]), 200, 100)
    assert np.allclose(box_shapes([wide], 100, 100), [[50, 25]])      # 200 x 100 shrinks by 0.5 to fit
    shapes, _ = clustered_shapes()
    samples = [LabelledImage(Path("b.jpg"), np.column_stack([np.full((300, 2), 0.5), shapes / 416]).astype(np.float32),
                             np.zeros(300, np.int64), 416, 416)]
    anchors = dataset_anchors(samples, 6, 416, 416, seed=0)
    sections = set_anchors(read_cfg(STOCK), anchors.as_cfg_values())
    for head in yolo_heads(sections):
        assert head.all_anchors == tuple(map(tuple, np.round(anchors.sizes).tolist()))
    assert yolo_heads(parse_cfg(write_cfg(sections)))[0].num == 6
    with pytest.raises(UserError, match="mask"):
        set_anchors(read_cfg(STOCK), kmeans_anchors(shapes, 3).as_cfg_values())


def test_too_few_boxes_is_a_user_error():
    with pytest.raises(UserError, match="2 labelled boxes"):
        kmeans_anchors(np.array([[1.0, 2.0], [3.0, 4.0]]), 3)



def test_anchors_default_to_kmeans_for_a_users_folder_and_to_the_cfg_for_rendered_scenes(smoke_runs):
    """`model.anchors: auto` (the base recipe's): a data.path folder's boxes are not COCO's, so
    its anchors are fitted to them; the rendered scenes keep the cfg's."""
    from conftest import RECIPES
    from toolchain import recipe as recipes
    from toolchain.pipelines import SCHEMAS
    from toolchain.pipelines.detector import build_model
    from toolchain.pipelines.detector_folder import read_split
    root = smoke_runs("tydet") / "data" / "dataset"
    small = ["model.size=128", "model.width=0.25"]
    mine = recipes.load(RECIPES / "yolov3-tiny.yaml", [*small, f"data.path={root}"], SCHEMAS)
    rendered = recipes.load(RECIPES / "yolov3-tiny.yaml", small, SCHEMAS)
    assert mine.model.anchors == rendered.model.anchors == "auto"
    samples = read_split(mine, root, "train")
    from toolchain.data import yolo_labels
    names = yolo_labels.yolo_names(root)
    model, info = build_model(mine, names, samples)
    count = len(yolo_heads(read_cfg(RECIPES / "cfg" / "yolov3-tiny.cfg"))[0].all_anchors)
    fitted = dataset_anchors(samples, count, 128, 128, mine.seed)
    assert info["anchors"]["sizes"] == fitted.as_cfg_values(0)
    assert yolo_heads(model.sections)[0].all_anchors != yolo_heads(read_cfg(RECIPES / "cfg" / "yolov3-tiny.cfg"))[0].all_anchors
    _, plain = build_model(rendered, names, samples)
    assert "anchors" not in plain
