"""The MLP, its initialisation, its training loop, early stopping and exact resume."""

import os
import signal
from types import SimpleNamespace

import pytest
import torch

from toolchain.errors import RunFailure, UserError
from toolchain.models.mlp import MLP, build, nguyen_widrow_
from toolchain.train import checkpoint
from toolchain.train.classifier import fit, loss_fn

ARCH = {"kind": "mlp", "inputs": 4, "hidden": 6, "outputs": 3, "levels": 32, "activation": "tansig"}


def settings(**changes):
    values = dict(optimizer="gd", lr=0.1, momentum=0.9, weight_decay=0.0, loss="mse", epochs=60,
                  batch_size=0, patience=1000, checkpoint_every=10)
    values.update(changes)
    return SimpleNamespace(**values)


def toy_splits(seed=0):
    """Three classes told apart by which input code is large."""
    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(0, 3, (90,), generator=g)
    codes = torch.randint(0, 12, (90, 4), generator=g)
    codes[torch.arange(90), labels] += 18
    return {"train": (codes[:60], labels[:60]), "val": (codes[60:75], labels[60:75]), "test": (codes[75:], labels[75:])}


def test_codes_map_to_minus_one_to_one():
    model = MLP(2, 3, 2, levels=32)
    assert model.scale_codes(torch.tensor([0, 16, 31])).tolist() == [-1.0, 0.0, 0.9375]


def test_nguyen_widrow_norms_and_bias_range():
    layer = torch.nn.Linear(16, 32)
    nguyen_widrow_(layer, torch.Generator().manual_seed(1))
    beta = 0.7 * 32 ** (1 / 16)
    assert torch.allclose(layer.weight.norm(dim=1), torch.full((32,), beta), atol=1e-6)
    assert layer.bias.abs().max() <= beta


def test_build_is_deterministic_and_arch_round_trips():
    a, b = build(ARCH, "nguyen_widrow", 3), build(ARCH, "nguyen_widrow", 3)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert MLP.from_arch(a.arch()).arch() == ARCH


def test_mse_is_matlabs_mean_over_samples_and_outputs():
    out = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    # targets [1,0] and [0,1]: squared errors 0,0,0.25,0.25 -> mean 0.125
    assert float(loss_fn("mse", out, torch.tensor([0, 1]))) == pytest.approx(0.125)


@pytest.mark.parametrize("optimizer,lr,batch", [("gd", 0.2, 0), ("adam", 0.02, 16)])
def test_training_learns_the_toy_task(tmp_path, optimizer, lr, batch):
    model = build(ARCH, "nguyen_widrow", 0)
    result = fit(model, toy_splits(), settings(optimizer=optimizer, lr=lr, batch_size=batch, epochs=150), 0,
                 tmp_path / "c.pt", "d")
    x, y = toy_splits()["test"]
    assert (model(x).argmax(1) == y).float().mean() >= 0.9
    assert result.history["train"][-1] < result.history["train"][0] / 2


def test_early_stopping_keeps_the_best_validation_epoch(tmp_path):
    model = build(ARCH, "nguyen_widrow", 0)
    result = fit(model, toy_splits(), settings(lr=0.3, epochs=400, patience=15), 0, tmp_path / "c.pt", "d")
    val = result.history["val"]
    assert result.epochs_run == result.best_epoch + 15 or result.epochs_run == 400
    assert val[result.best_epoch - 1] == min(val)
    x, y = toy_splits()["val"]
    with torch.no_grad():
        assert float(loss_fn("mse", model(x), y)) == pytest.approx(min(val), rel=1e-6)


@pytest.mark.parametrize("batch", [0, 16])
def test_interrupted_run_resumes_bit_for_bit(tmp_path, batch):
    plain = build(ARCH, "nguyen_widrow", 0)
    fit(plain, toy_splits(), settings(batch_size=batch, optimizer="adam", lr=0.01), 0, tmp_path / "a.pt", "d")

    def stop_at_23(epoch):
        if epoch == 23:
            os.kill(os.getpid(), signal.SIGINT)      # Ctrl-C in the middle of epoch 23's work

    model = build(ARCH, "nguyen_widrow", 0)
    with pytest.raises(RunFailure, match="interrupted after epoch 23"):
        fit(model, toy_splits(), settings(batch_size=batch, optimizer="adam", lr=0.01), 0, tmp_path / "b.pt", "d",
            on_epoch=stop_at_23)
    saved = torch.load(tmp_path / "b.pt", weights_only=True)
    assert saved["epoch"] == 23 and not saved["finished"]
    model = build(ARCH, "nguyen_widrow", 0)
    result = fit(model, toy_splits(), settings(batch_size=batch, optimizer="adam", lr=0.01), 0, tmp_path / "b.pt", "d")
    assert result.resumed_from == 23 and result.epochs_run == 60
    for x, y in zip(plain.state_dict().values(), model.state_dict().values()):
        assert torch.equal(x, y)


def test_checkpoint_of_another_run_is_not_resumed(tmp_path):
    model = build(ARCH, "nguyen_widrow", 0)
    fit(model, toy_splits(), settings(epochs=20), 0, tmp_path / "c.pt", "one")
    again = fit(build(ARCH, "nguyen_widrow", 0), toy_splits(), settings(epochs=20), 0, tmp_path / "c.pt", "two")
    assert again.resumed_from is None


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_checkpoints_load_weights_only_and_bad_files_are_user_errors(tmp_path):
    model = build(ARCH, "uniform", 0)
    checkpoint.save(tmp_path / "m.pt", {"arch": model.arch(), "model": model.state_dict()})
    saved = torch.load(tmp_path / "m.pt", weights_only=True)
    assert saved["arch"] == ARCH
    (tmp_path / "bad.pt").write_bytes(b"\x80\x04garbage")
    with pytest.raises(UserError, match="bad.pt: not a readable toolchain checkpoint"):
        checkpoint.load(tmp_path / "bad.pt")
    with pytest.raises(UserError, match="no checkpoint here"):
        checkpoint.load(tmp_path / "none.pt")
