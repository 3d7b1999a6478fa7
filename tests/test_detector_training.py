"""The detector loop on a tiny YOLOv3-tiny: it learns, resumes bit for bit, and runs DDP on gloo."""

import math
import os
import signal
import socket

import pytest
import torch
import torch.multiprocessing as mp

from toolchain.data.bin_scenes import CLASSES, write_dataset
from toolchain.data.detection_batches import DetectionImages
from toolchain.data.yolo_labels import read_yolo
from toolchain.errors import RunFailure, UserError
from toolchain.models.darknet import DarknetModel
from toolchain.models.darknet_cfg import read_cfg, scale_width, set_classes, set_input_size
from toolchain.evaluation.detector import evaluate_images
from toolchain.train import detector
from toolchain.train.detector import init_head_priors, learning_rate, train_detector
from toolchain.train.detector_settings import DetectorSettings
from toolchain.train.yolo_loss import YoloLoss
from conftest import STOCK_CFG as STOCK

pytestmark = pytest.mark.skipif(not STOCK.exists(), reason="needs shared/reference/darknet-yolov3-tiny.cfg")
SIZE = 64
NO_AUGMENT = dict(flip=0.0, hue=0.0, saturation=1.0, exposure=1.0, scale=0.0, aspect=0.0, translate=0.0)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("bins") / "scenes"
    write_dataset(root, 10, (0.8, 0.2, 0.0), seed=0, width=96, height=96, style="lab", workers=1)
    return read_yolo(root, "train")[0], read_yolo(root, "val")[0]


def tiny_model(seed=0) -> DarknetModel:
    torch.manual_seed(seed)
    sections = set_input_size(set_classes(read_cfg(STOCK), len(CLASSES)), SIZE, SIZE)
    return DarknetModel(scale_width(sections, 0.125))


def settings(**changes) -> DetectorSettings:
    values = dict(epochs=4, batch_size=4, optimizer="adam", lr=3e-3, warmup_epochs=0.5, schedule="cosine",
                  checkpoint_every=2, threads=1, eval_every=0)
    values.update(changes)
    return DetectorSettings(**values)


def same_weights(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_loss_falls_and_the_model_predicts(scenes, tmp_path):
    train, val = scenes
    model = tiny_model()
    fit = train_detector(model, train, val, settings(epochs=12, eval_every=6, **NO_AUGMENT), 0, tmp_path / "ck.pt", "a")
    assert fit.history["loss"][-1] < 0.65 * fit.history["loss"][0]
    assert fit.epochs_run == 12 and fit.images_per_second > 0
    assert fit.history["val_map50"][5] is not None and fit.history["val_map50"][0] is None
    found = evaluate_images(model, DetectionImages(val, SIZE, SIZE))
    assert len(found.detections) == len(val) and all(f.shape[1] == 6 for f in found.detections)
    assert found.report["map50"] == fit.best_map50         # the model holds the best epoch's weights
    saved = torch.load(tmp_path / "ck.pt", weights_only=True)
    assert saved["finished"] and saved["cfg"] == model.cfg_text()


# Mosaic and multi-scale draw from (seed, epoch, image) and (seed, epoch, step) too, so they resume exactly.
@pytest.mark.parametrize("augment", [{}, {"mosaic": 0.5, "multiscale": 0.5}], ids=["plain", "mosaic-multiscale"])
def test_interrupt_mid_epoch_then_resume_gives_identical_weights(scenes, tmp_path, monkeypatch, augment):
    train, val = scenes
    straight = tiny_model()
    train_detector(straight, train, val, settings(**augment), 0, tmp_path / "a.pt", "same")

    real_step, calls = detector._train_step, []

    def step_then_ctrl_c(*args, **kwargs):
        calls.append(1)
        parts = real_step(*args, **kwargs)
        if len(calls) == 3:                     # epoch 2 of 2 steps each is under way
            signal.raise_signal(signal.SIGINT)
        return parts

    monkeypatch.setattr(detector, "_train_step", step_then_ctrl_c)
    with pytest.raises(RunFailure, match="run the same command again to resume"):
        train_detector(tiny_model(), train, val, settings(**augment), 0, tmp_path / "b.pt", "same")
    monkeypatch.setattr(detector, "_train_step", real_step)
    resumed = tiny_model()
    fit = train_detector(resumed, train, val, settings(**augment), 0, tmp_path / "b.pt", "same")
    assert fit.resumed_from == (1, 1)
    assert same_weights(straight, resumed)
    other = train_detector(tiny_model(), train, val, settings(epochs=1), 0, tmp_path / "b.pt", "other digest")
    assert other.resumed_from is None


def test_distillation_resumes_bit_for_bit_changes_the_run_and_leaves_the_teacher_alone(scenes, tmp_path,
                                                                                      monkeypatch):
    train, val = scenes
    teacher = tiny_model(seed=1)
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    straight = tiny_model()
    train_detector(straight, train, val, settings(distill=1.0), 0, tmp_path / "a.pt", "kd", teacher=teacher)
    assert all(torch.equal(before[k], v) for k, v in teacher.state_dict().items())
    alone = tiny_model()
    train_detector(alone, train, val, settings(), 0, tmp_path / "alone.pt", "kd")
    assert not same_weights(straight, alone)

    real_step, calls = detector._train_step, []

    def step_then_ctrl_c(*args, **kwargs):
        calls.append(1)
        parts = real_step(*args, **kwargs)
        if len(calls) == 3:
            signal.raise_signal(signal.SIGINT)
        return parts

    monkeypatch.setattr(detector, "_train_step", step_then_ctrl_c)
    with pytest.raises(RunFailure, match="run the same command again to resume"):
        train_detector(tiny_model(), train, val, settings(distill=1.0), 0, tmp_path / "b.pt", "kd", teacher=teacher)
    monkeypatch.setattr(detector, "_train_step", real_step)
    resumed = tiny_model()
    fit = train_detector(resumed, train, val, settings(distill=1.0), 0, tmp_path / "b.pt", "kd", teacher=teacher)
    assert fit.resumed_from == (1, 1) and same_weights(straight, resumed)
    with pytest.raises(ValueError, match="no teacher"):
        train_detector(tiny_model(), train, val, settings(distill=1.0), 0, tmp_path / "c.pt", "kd")
    three_classes = DarknetModel(scale_width(set_input_size(set_classes(read_cfg(STOCK), 3), SIZE, SIZE), 0.125))
    with pytest.raises(ValueError, match="heads"):
        train_detector(tiny_model(), train, val, settings(distill=1.0), 0, tmp_path / "d.pt", "kd",
                       teacher=three_classes)


def test_a_second_ctrl_c_mid_step_saves_nothing(scenes, tmp_path, monkeypatch):
    train, val = scenes
    real_step = detector._train_step

    def step_then_two_ctrl_c(*args, **kwargs):
        parts = real_step(*args, **kwargs)       # the weights are one step on, the count not yet
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)
        return parts

    monkeypatch.setattr(detector, "_train_step", step_then_two_ctrl_c)
    with pytest.raises(RunFailure, match="interrupted at once by a second Ctrl-C"):
        train_detector(tiny_model(), train, val, settings(), 0, tmp_path / "c.pt", "same")
    assert not (tmp_path / "c.pt").exists()


def test_head_priors_start_objectness_at_objects_per_prediction_and_classes_at_one_in_k():
    model = tiny_model()
    before = {head.layer: model.layers[head.layer - 1].conv.bias.detach().clone() for head in model.yolo_heads}
    predictions = 3 * (SIZE // 32) ** 2 + 3 * (SIZE // 16) ** 2      # 3 anchors on the 2x2 and 4x4 grids: 60
    for objects, prior in ((3.0, 3.0 / predictions), (100.0, 0.5)):   # p = min(objects / predictions, 0.5)
        init_head_priors(model, objects)
        for head in model.yolo_heads:
            bias = model.layers[head.layer - 1].conv.bias.detach().view(3, len(CLASSES) + 5)
            assert torch.sigmoid(bias[:, 4]).tolist() == pytest.approx([prior] * 3, rel=1e-5)
            assert torch.sigmoid(bias[:, 5:]).flatten().tolist() == pytest.approx([1 / len(CLASSES)] * 15, rel=1e-5)
            assert torch.equal(bias[:, :4], before[head.layer].view(3, -1)[:, :4])     # boxes untouched


def test_multiscale_sizes_are_the_strides_multiples_in_range_and_the_same_for_a_step():
    model = tiny_model()                                  # 64 x 64, coarsest [yolo] grid 2 x 2: stride 32
    sizes = {detector.step_input_size(settings(multiscale=0.5), model, 0, epoch, step)
             for epoch in range(4) for step in range(20)}
    assert sizes == {(32, 32), (64, 64), (96, 96)}        # 64 x (1 +- 0.5) = 32 .. 96
    assert detector.step_input_size(settings(), model, 0, 3, 7) == (64, 64)
    draws = [detector.step_input_size(settings(multiscale=0.5), model, 5, 2, step) for step in range(12)]
    assert draws == [detector.step_input_size(settings(multiscale=0.5), model, 5, 2, step) for step in range(12)]
    # A 96 x 64 network keeps its aspect: width 128 (96 x 1.33) gives height round(64 x 128 / 96 / 32) x 32 = 96.
    wide = DarknetModel(scale_width(set_input_size(set_classes(read_cfg(STOCK), 5), 96, 64), 0.125))
    shapes = {detector.step_input_size(settings(multiscale=0.4), wide, 0, 0, step) for step in range(40)}
    assert shapes == {(64, 32), (96, 64), (128, 96)}


def test_a_multiscale_step_scores_its_boxes_at_the_size_it_ran():
    # The same images and boxes at twice the input: the anchors stay in pixels, so a truth of w = 0.25
    # (16 px at 64, 32 px at 128) is scored against log(size / anchor) at the size the batch ran at.
    model = tiny_model()
    targets = torch.tensor([[0, 1, 0.5, 0.5, 0.25, 0.25]])
    loss = YoloLoss(model.yolo_heads, 64, 64)
    raws_64 = [torch.zeros(1, len(h.mask) * (h.classes + 5), 64 // s, 64 // s) for h, s in
               zip(model.yolo_heads, (32, 16))]
    raws_128 = [torch.zeros(1, r.shape[1], r.shape[2] * 2, r.shape[3] * 2) for r in raws_64]
    _, at_64 = loss(raws_64, targets)
    _, at_128 = loss(raws_128, targets, (128, 128))
    _, at_128_wrong = loss(raws_128, targets)
    assert at_64["box"] != at_128["box"] and at_128["box"] != at_128_wrong["box"]
    fresh = YoloLoss(model.yolo_heads, 128, 128)
    assert fresh(raws_128, targets)[1] == at_128          # the same as a network built at 128


def test_warmup_and_schedules():
    s = DetectorSettings(lr=0.1, warmup="darknet", schedule="steps", steps=(0.5,), step_scale=0.1)
    assert learning_rate(s, 5, 100, 10) == pytest.approx(0.1 * 0.5 ** 4)
    assert learning_rate(s, 60, 100, 10) == pytest.approx(0.01)
    cosine = DetectorSettings(lr=0.1, warmup="linear", final_lr=0.0)
    assert learning_rate(cosine, 5, 100, 10) == pytest.approx(0.1 * 0.5 * 0.5 * (1 + math.cos(0.05 * math.pi)))
    assert learning_rate(cosine, 100, 100, 10) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(UserError, match="optimizer"):
        detector.detector_settings({"optimizer": "rmsprop"})


def _ddp_rank(rank, port, train, val, out):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2",
                      LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE="2")
    model = tiny_model()
    train_detector(model, train, val, settings(epochs=2), 0, out / "ddp.pt", "ddp")
    torch.save(model.state_dict(), out / f"rank{rank}.pt")


@pytest.mark.slow
def test_two_process_ddp_on_gloo_ends_with_identical_weights(scenes, tmp_path):
    train, val = scenes
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_rank, args=(port, train, val, tmp_path), nprocs=2, join=True)
    a, b = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert all(torch.equal(a[k], b[k]) for k in a)
    before = tiny_model().state_dict()
    assert not all(torch.equal(a[k], before[k]) for k in a)
    assert torch.load(tmp_path / "ddp.pt", weights_only=True)["finished"]
