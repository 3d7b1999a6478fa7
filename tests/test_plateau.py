"""The stop rule every training loop shares (train/plateau.py), by hand, and in both loops."""

import os
import signal

import pytest

from toolchain.errors import RunFailure

from toolchain.train.plateau import Plateau


def test_checks_since_improvement_by_hand():
    # reference 0.5 -> 0.6 (gain 0.1) -> 0.6 no -> 0.61 (gain 0.01 > 0.005) -> 0.605 no -> (no check) -> 0.6 no
    scores = [0.5, 0.6, 0.6, 0.61, 0.605, None, 0.6]
    rule = Plateau(patience=2, min_delta=0.005)
    assert rule.checks_since_improvement(scores) == 2 and rule.stops(scores) and rule.reason(scores) == "plateau"
    assert not Plateau(3, 0.005).stops(scores) and Plateau(3, 0.005).reason(scores) == "budget"
    # without min_delta 0.605 and 0.6 still lose to 0.61: the same count
    assert Plateau(2).checks_since_improvement(scores) == 2
    # a gain of exactly min_delta does not count (values exact in binary)
    assert Plateau(1, 0.125).checks_since_improvement([0.5, 0.625]) == 1
    assert Plateau(1, 0.125).checks_since_improvement([0.5, 0.6875]) == 0


def test_a_loss_improves_downwards_and_patience_zero_never_stops():
    rule = Plateau(patience=2, min_delta=0.125, higher=False)
    # 0.5 improves on 1.0; 0.375 gains 0.125 on it (not more); 0.4375 is worse: two checks without one
    assert rule.checks_since_improvement([1.0, 0.5, 0.375, 0.4375]) == 2 and rule.stops([1.0, 0.5, 0.375, 0.4375])
    # gains count against the reference, not the last check: 0.25 is 0.25 below 0.5
    assert rule.checks_since_improvement([1.0, 0.5, 0.375, 0.25]) == 0
    assert not Plateau(0).stops([0.5] * 50) and Plateau(0).reason([0.5] * 50) == "budget"
    assert Plateau(1).reason([None, None]) == "no validation" and not Plateau(1).stops([None] * 9)


def test_the_detector_stops_on_a_plateau_and_stays_stopped_when_resumed(tmp_path):
    pytest.importorskip("torch")
    import test_detector_training as tiny
    if not tiny.STOCK.exists():
        pytest.skip("needs shared/reference/darknet-yolov3-tiny.cfg")
    from toolchain.data.bin_scenes import write_dataset
    from toolchain.data.yolo_labels import read_yolo
    from toolchain.train.detector import planned_epochs, train_detector
    root = tmp_path / "scenes"
    write_dataset(root, 10, (0.8, 0.2, 0.0), seed=0, width=96, height=96, style="lab", workers=1)
    train, val = read_yolo(root, "train")[0], read_yolo(root, "val")[0]
    assert len(train) == 8
    # 8 images, batch 4: 8 images an epoch, so 20 images seen are 3 epochs (rounded up)
    assert planned_epochs(tiny.settings(images=20), 8) == 3 and planned_epochs(tiny.settings(images=16), 8) == 2
    assert planned_epochs(tiny.settings(epochs=7), 8) == 7
    budget = train_detector(tiny.tiny_model(), train, val, tiny.settings(images=20, epochs=50), 0, tmp_path / "a.pt", "a")
    assert (budget.epochs_run, budget.epochs_planned, budget.stop_reason) == (3, 3, "no validation")
    # no check can gain more than 1.0 mAP: the second check is the first without one
    stopping = tiny.settings(epochs=6, eval_every=1, patience=1, min_delta=1.0)
    straight = tiny.tiny_model()
    fit = train_detector(straight, train, val, stopping, 0, tmp_path / "b.pt", "b")
    assert (fit.epochs_run, fit.epochs_planned, fit.stop_reason) == (2, 6, "plateau")
    assert len(fit.history["val_map50"]) == 2 and None not in fit.history["val_map50"]
    # the weights kept are the best check's (strictly better), whatever min_delta says of improving
    assert fit.best_map50 == max(fit.history["val_map50"])
    assert fit.best_epoch == 1 + fit.history["val_map50"].index(fit.best_map50)
    # interrupted after the first epoch, then run again: the resumed run stops where the straight one did
    def stop_after_1(epoch):
        if epoch == 1:
            os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(RunFailure):
        train_detector(tiny.tiny_model(), train, val, stopping, 0, tmp_path / "c.pt", "c", on_epoch=stop_after_1)
    resumed = tiny.tiny_model()
    again = train_detector(resumed, train, val, stopping, 0, tmp_path / "c.pt", "c")
    assert (again.epochs_run, again.stop_reason, again.resumed_from) == (2, "plateau", (1, 0))
    assert all(again.history[k] == fit.history[k] for k in ("loss", "val_map50", "lr"))
    assert tiny.same_weights(straight, resumed)


def test_the_mlp_stops_on_the_same_rule(tmp_path):
    from test_mlp_training import ARCH, settings, toy_splits
    from toolchain.models.mlp import build
    from toolchain.train.classifier import fit
    plain = fit(build(ARCH, "nguyen_widrow", 0), toy_splits(), settings(lr=0.3, epochs=400, patience=15), 0,
                tmp_path / "a.pt", "d")
    assert plain.stop_reason == ("plateau" if plain.epochs_run < 400 else "budget")
    # no epoch lowers the loss by more than 10: the run stops `patience` epochs after the first
    blunt = fit(build(ARCH, "nguyen_widrow", 0), toy_splits(), settings(lr=0.3, epochs=400, patience=15, min_delta=10.0),
                0, tmp_path / "b.pt", "d")
    assert (blunt.epochs_run, blunt.stop_reason) == (16, "plateau") and blunt.best_epoch >= 1
