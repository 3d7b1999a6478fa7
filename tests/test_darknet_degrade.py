"""Partial .weights (Darknet's `partial`), layer degradation (`drop_heads`, `degrade`) and the
contribution of each head to mAP (`head_contributions`).

OpenCV's Darknet importer is the independent reader of the degraded cfg and weights; the
head-contribution figures are checked on hand-set heads whose boxes tile the image exactly,
so every mAP is known in advance.
"""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from toolchain.compress.degrade import degrade
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.labelled_image import LabelledImage
from toolchain.errors import UserError
from toolchain.models.darknet import (
    DarknetModel, count_parameters, read_darknet_weights, write_darknet_weights,
)
from toolchain.models.darknet_cfg import (
    darknet_bflops, drop_heads, head_branch, layer_shapes, parse_cfg, read_cfg, remove_layers, set_classes,
    set_input_size, write_cfg, yolo_heads,
)
from toolchain.evaluation.detector import evaluate_images, head_contributions, predict_images
from conftest import STOCK_CFG as STOCK, randomised

ROOT = Path(__file__).resolve().parents[1]
RECIPE_CFG = ROOT / "recipes/cfg/yolov3-tiny.cfg"
needs_stock = pytest.mark.skipif(not STOCK.exists(), reason="needs shared/reference/darknet-yolov3-tiny.cfg")
SIZE = 64


def small() -> list:
    """The recipes' yolov3-tiny, one class, 64 x 64: heads 0 (layer 16, 2x2) and 1 (layer 23, 4x4)."""
    return set_input_size(set_classes(read_cfg(RECIPE_CFG), 1), SIZE, SIZE)




def layer_states(model) -> list[dict]:
    return [{k: v.clone() for k, v in layer.state_dict().items()} for layer in model.layers]


def same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def one_line_error(call, *words):
    with pytest.raises(UserError) as caught:
        call()
    message = str(caught.value)
    assert "\n" not in message and all(w in message for w in words), message
    return message


# ---------------------------------------------------------------- partial weights

def test_first_15_layers_load_and_the_rest_stay(tmp_path):
    source, fresh = randomised(small(), 0), randomised(small(), 1)
    write_darknet_weights(source, tmp_path / "tiny.conv.15", seen=7, layers=15)
    # Counted by hand from the cfg: the 9 batch-normalized convs before layer 15, each
    # filters x (4 BN/bias words + c_in x k x k weights): 16x(4+27), 32x(4+144), 64x(4+288),
    # 128x(4+576), 256x(4+1152), 512x(4+2304), 1024x(4+4608), 256x(4+1024), 512x(4+2304)
    # = 7,743,344 floats after the 20-byte header (Darknet's yolov3-tiny.conv.15).
    assert (tmp_path / "tiny.conv.15").stat().st_size == 20 + 4 * 7_743_344
    before, wanted = layer_states(fresh), layer_states(source)
    loaded = read_darknet_weights(fresh, tmp_path / "tiny.conv.15", partial=True)
    assert loaded == (0, 2, 0, 7, 15) and loaded.layers == 15
    after = layer_states(fresh)
    for index in range(len(after)):
        assert same_state(after[index], wanted[index] if index < 15 else before[index]), index
    assert not same_state(after[15], wanted[15])  # layer 15 is a conv with weights of its own


def test_partial_backbone_transfers_to_another_class_count(tmp_path):
    eighty = randomised(set_input_size(read_cfg(RECIPE_CFG), SIZE, SIZE), 2)   # 255-channel heads
    write_darknet_weights(eighty, tmp_path / "coco.conv.15", layers=15)
    one = DarknetModel(small())                                                 # 18-channel heads
    assert read_darknet_weights(one, tmp_path / "coco.conv.15", partial=True).layers == 15
    assert torch.equal(one.layers[14].conv.weight, eighty.layers[14].conv.weight)


def test_partial_loading_refuses_what_is_not_a_layer_boundary(tmp_path):
    model = randomised(small(), 3)
    write_darknet_weights(model, tmp_path / "full.weights")
    write_darknet_weights(model, tmp_path / "part.weights", layers=15)
    full, part = (tmp_path / "full.weights").read_bytes(), (tmp_path / "part.weights").read_bytes()
    fresh = DarknetModel(small())
    before = layer_states(fresh)
    # Without partial=True a file that ends at a layer boundary is still a truncated full file.
    one_line_error(lambda: read_darknet_weights(fresh, tmp_path / "part.weights"),
                   "part.weights: truncated at byte", "convolutional layer 15 needs bytes", "incomplete file")
    (tmp_path / "mid.weights").write_bytes(part[:-10])
    one_line_error(lambda: read_darknet_weights(fresh, tmp_path / "mid.weights", partial=True),
                   "mid.weights: truncated at byte", "convolutional layer 14 needs bytes",
                   "a partial file must end where a layer's weights end")
    (tmp_path / "long.weights").write_bytes(full + b"\0" * 4)
    one_line_error(lambda: read_darknet_weights(fresh, tmp_path / "long.weights", partial=True),
                   "long.weights:", "4 bytes are left over")
    assert all(same_state(a, b) for a, b in zip(layer_states(fresh), before))   # nothing half-loaded
    assert read_darknet_weights(fresh, tmp_path / "full.weights", partial=True).layers == len(fresh.layers)
    one_line_error(lambda: write_darknet_weights(model, tmp_path / "x.weights", layers=25),
                   "first 25 layers", "has 24")


def test_a_header_only_partial_file_loads_nothing(tmp_path):
    model, fresh = randomised(small(), 4), randomised(small(), 5)
    write_darknet_weights(model, tmp_path / "none.weights", layers=0)
    before = layer_states(fresh)
    assert read_darknet_weights(fresh, tmp_path / "none.weights", partial=True).layers == 0
    assert all(same_state(a, b) for a, b in zip(layer_states(fresh), before))


# ---------------------------------------------------------------- drop_heads (cfg)

@needs_stock
def test_dropping_the_26x26_head_gives_the_papers_counts():
    stock = read_cfg(STOCK)
    text = write_cfg(stock)
    assert head_branch(stock, [1]) == list(range(17, 24))
    degraded = drop_heads(stock, [1])
    assert degraded == remove_layers(stock, range(17, 24)) and write_cfg(stock) == text   # input untouched
    assert [h.layer for h in yolo_heads(degraded)] == [16]
    assert count_parameters(DarknetModel(degraded)) == 7_868_559
    assert round(darknet_bflops(degraded, 416, 416), 3) == 4.269
    one_class = drop_heads(set_classes(stock, 1), [1])
    assert count_parameters(DarknetModel(one_class)) == 7_746_978
    assert round(darknet_bflops(one_class, 416, 416), 3) == 4.228


@needs_stock
def test_dropping_the_13x13_head_removes_layers_14_to_16():
    stock = read_cfg(STOCK)
    assert head_branch(stock, [0]) == [14, 15, 16]
    degraded = drop_heads(stock, [0])
    assert [s.options["layers"] for s in degraded[1:] if s.type == "route"] == ["-1", "-1,8"]
    assert [h.layer for h in yolo_heads(degraded)] == [20]
    assert count_parameters(DarknetModel(degraded)) == 7_540_879
    assert round(darknet_bflops(degraded, 416, 416), 3) == 5.122
    one_class = drop_heads(set_classes(stock, 1), [0])
    assert count_parameters(DarknetModel(one_class)) == 7_479_970
    assert round(darknet_bflops(one_class, 416, 416), 3) == 5.040
    shapes = [tuple(t.shape) for t in DarknetModel(one_class)(torch.zeros(1, 3, 416, 416))]
    assert shapes == [(1, 18, 26, 26)]


def test_dropping_every_head_or_no_head_is_refused():
    sections = small()
    one_line_error(lambda: drop_heads(sections, [0, 1]), "cannot drop all 2 heads", "[16, 23]")
    one_line_error(lambda: drop_heads(sections, [2]), "cannot drop heads [2]", "heads 0..1")
    one_line_error(lambda: drop_heads(drop_heads(sections, [1]), [0]), "cannot drop all 1 heads")
    one_line_error(lambda: degrade(DarknetModel(sections), [1, 0]), "cannot drop all 2 heads")
    assert drop_heads(sections, []) == sections


def test_a_head_that_a_kept_layer_reads_is_not_dropped():
    text = ("[net]\nwidth=32\nheight=32\nchannels=3\n"
            "[convolutional]\nfilters=6\nsize=1\nactivation=linear\n"
            "[yolo]\nmask=0\nanchors=4,4\nclasses=1\nnum=1\n"
            "[convolutional]\nfilters=6\nsize=1\nactivation=linear\n"    # reads the first [yolo]'s output
            "[yolo]\nmask=0\nanchors=8,8\nclasses=1\nnum=1\n")
    sections = parse_cfg(text, "chain.cfg")
    one_line_error(lambda: drop_heads(sections, [0]), "chain.cfg:", "layer 1", "layer 2, which stays")
    assert head_branch(sections, [1]) == [2, 3]


# ---------------------------------------------------------------- degrade (weights kept)

@pytest.mark.parametrize("drop, kept", [(1, 0), (0, 1)])
def test_degraded_model_keeps_the_weights_and_its_heads_output(drop, kept):
    model = randomised(small(), 6)
    states, rng = layer_states(model), torch.get_rng_state()
    degraded = degrade(model, [drop])
    assert torch.equal(torch.get_rng_state(), rng)           # no random draws leak out
    assert degraded.sections == drop_heads(model.sections, [drop]) and not degraded.training
    assert all(same_state(a, b) for a, b in zip(layer_states(model), states))   # the input is untouched
    image = torch.rand(2, 3, SIZE, SIZE)
    with torch.no_grad():
        raws, (raw,) = model(image), degraded(image)
    assert torch.equal(raw, raws[kept])
    degraded.layers[0].conv.weight.data.zero_()                # a copy, not shared storage
    assert not torch.equal(model.layers[0].conv.weight, degraded.layers[0].conv.weight)


@needs_stock
@pytest.mark.parametrize("drop, kept", [(1, 0), (0, 1)])
def test_degraded_files_load_in_opencv_with_the_same_output(tmp_path, drop, kept):
    model = randomised(set_input_size(set_classes(read_cfg(STOCK), 1), 96, 96), 7)
    degraded = degrade(model, [drop])
    (tmp_path / "d.cfg").write_text(degraded.cfg_text())
    write_darknet_weights(degraded, tmp_path / "d.weights")
    net = cv2.dnn.readNetFromDarknet(str(tmp_path / "d.cfg"), str(tmp_path / "d.weights"))
    image = np.random.default_rng(0).uniform(0, 1, (1, 3, 96, 96)).astype(np.float32)
    net.setInput(image)
    got = net.forward(f"conv_{degraded.yolo_heads[0].layer - 1}")   # OpenCV's name for the conv feeding [yolo]
    with torch.no_grad():
        want = model(torch.from_numpy(image))[kept].numpy()
    assert got.shape == want.shape
    assert float(np.abs(got - want).max()) <= 1e-4 * max(1.0, float(np.abs(want).max()))


# ---------------------------------------------------------------- head contributions

def tiling_model(silent_head: int | None = None) -> DarknetModel:
    """Each head predicts, at every cell and with score 1, one box that is exactly the cell:
    head 0 the four 32 x 32 quarters of the 64 x 64 input, head 1 the sixteen 16 x 16 tiles.
    `silent_head`'s objectness bias is -inf, so it finds nothing."""
    model = randomised(small(), 8)
    with torch.no_grad():
        for head in model.yolo_heads:
            conv = model.layers[head.layer - 1].conv
            conv.weight.zero_()
            bias = torch.full((len(head.mask), head.classes + 5), -30.0)     # objectness ~1e-13
            bias[0, :2] = 0.0                                                  # box centre at the cell centre
            cell = SIZE / layer_shapes(model.sections)[head.layer][2]
            bias[0, 2] = math.log(cell / head.anchors[0][0])
            bias[0, 3] = math.log(cell / head.anchors[0][1])
            bias[0, 4:] = 30.0
            if silent_head is not None and head is model.yolo_heads[silent_head]:
                bias[:, 4] = -math.inf
            conv.bias.copy_(bias.reshape(-1))
    return model


@pytest.fixture(scope="module")
def tiled_image(tmp_path_factory) -> DetectionImages:
    """One 64 x 64 image whose truths are the 4 quarters and the 16 tiles (20 boxes, one class)."""
    path = tmp_path_factory.mktemp("tiles") / "tiles.png"
    cv2.imwrite(str(path), np.full((SIZE, SIZE, 3), 127, np.uint8))
    boxes = [((c + 0.5) / n, (r + 0.5) / n, 1 / n, 1 / n) for n in (2, 4) for r in range(n) for c in range(n)]
    sample = LabelledImage(path, np.array(boxes, np.float32), np.zeros(len(boxes), np.int64), SIZE, SIZE)
    return DetectionImages([sample], SIZE, SIZE)


def test_head_contributions_on_heads_that_tile_the_image(tiled_image):
    rows = head_contributions(tiling_model(), tiled_image)
    assert [(r.heads, r.layer, r.grid) for r in rows] == [((0,), 16, "2x2"), ((1,), 23, "4x4"), ((0, 1), None, "all")]
    # Every prediction is a hit (IoU 1), so AP is the recall: 4 of 20 truths, 16 of 20, all 20.
    assert [r.map50 for r in rows] == pytest.approx([0.2, 0.8, 1.0])
    assert [r.drop_map50 for r in rows[:2]] == pytest.approx([0.2, 0.8])   # all minus the other head alone
    # COCO reads precision 1 at the 101 recall points 0, .01, .., 1 up to the recall reached.
    assert [r.map50_95 for r in rows] == pytest.approx([21 / 101, 81 / 101, 1.0])
    assert [r.drop_map50_95 for r in rows[:2]] == pytest.approx([1 - 81 / 101, 1 - 21 / 101])
    assert rows[2].drop_map50 is rows[2].drop_map50_95 is None


def test_the_only_head_of_a_degraded_model_is_all_it_has(tiled_image):
    (head, everything) = head_contributions(degrade(tiling_model(), [1]), tiled_image)
    assert (head.heads, head.layer, head.grid, everything.heads) == ((0,), 16, "2x2", (0,))
    assert head.map50 == everything.map50 == head.drop_map50 == pytest.approx(0.2)   # without it: nothing


def test_a_silent_head_contributes_nothing(tiled_image):
    head0, head1, everything = head_contributions(tiling_model(silent_head=1), tiled_image)
    assert head1.map50 == 0 and head1.map50_95 == 0
    assert head1.drop_map50 == 0 and head1.drop_map50_95 == 0          # removing it changes nothing
    assert everything.map50 == head0.map50 == pytest.approx(0.2)
    assert head0.drop_map50 == everything.map50


def test_a_subset_of_heads_finds_what_the_degraded_model_finds(tiled_image):
    model = randomised(small(), 9)     # random heads: detections of many scores
    for drop, kept in ((1, 0), (0, 1)):
        subset = evaluate_images(model, tiled_image, heads=[kept])
        alone = evaluate_images(degrade(model, [drop]), tiled_image)
        assert len(subset.detections[0]) >= 3
        assert np.array_equal(subset.detections[0], alone.detections[0])
        assert subset.report["map50"] == alone.report["map50"]
    assert np.array_equal(evaluate_images(model, tiled_image, heads=[1, 0]).detections[0],
                          evaluate_images(model, tiled_image).detections[0])
    assert predict_images(model, tiled_image, heads=[])[0].shape == (0, 6)
    one_line_error(lambda: evaluate_images(model, tiled_image, heads=[2]), "no heads [2]", "heads 0..1")
