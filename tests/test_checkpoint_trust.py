"""Checkpoints are checked before use, and any number of Ctrl-C ends a training run the same way.

A last.pt that is a valid archive but holds the wrong things (a key missing, a tensor of
another shape, a nonsense epoch) or that would need pickled code to load is refused with
one line of the toolchain's own, naming the file and saying to delete it; so is such a
trained model.pt. Ctrl-C pressed again and again during training exits 1 with one line,
and whatever checkpoint it leaves resumes to the weights of a run never interrupted (also
when it stopped at the epoch where early stopping would have ended the run).
"""

import copy
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from toolchain import artifacts
from toolchain.cli import main
from toolchain.errors import RunFailure, UserError
from toolchain.models.mlp import build
from toolchain.train import checkpoint
from toolchain.train.classifier import fit

ROOT = Path(__file__).resolve().parents[1]
MLP_RECIPE = str(ROOT / "recipes" / "chaincode-mlp-smoke.yaml")
DETECTOR_RECIPE = str(ROOT / "recipes" / "yolov3-tiny-smoke.yaml")
# 48 small scenes, 300 epochs: about a second of training.
MLP_SMALL = ["data.scenes.per_class=12", "data.scenes.width=160", "data.scenes.height=120", "train.epochs=300",
             "train.checkpoint_every=40"]
DETECTOR_SMALL = ["data.scenes.count=20", "train.epochs=2"]
PROGRESS_BAR = re.compile(r"^\s*[\w -]+:\s+\d+%\|")


class Custom:
    """A class of this module: a file holding one can be read only by running pickled code."""


def own_lines(err: str) -> list[str]:
    """What was printed on stderr besides the progress bars."""
    return [line for line in err.replace("\r", "\n").splitlines() if line.strip() and not PROGRESS_BAR.match(line)]


def trained_run(tmp_path_factory, recipe: str, small: list[str], data: str) -> tuple[list[str], dict, Path]:
    """A finished training of `recipe` on a dataset of its own: (recipe and overrides, its last.pt, its folder).

    The data is named by data.path, so another --out with the same arguments is the same run
    (same digest) and resumes from a copy of this run's checkpoint.
    """
    root = tmp_path_factory.mktemp("run")
    assert main(["data", recipe, *small, "--out", str(root / "made")]) == 0
    args = [recipe, *small, f"data.path={root / 'made' / 'data' / data}"]
    assert main(["train", *args, "--out", str(root / "ref")]) == 0
    saved = torch.load(root / "ref" / "train" / "last.pt", weights_only=True)
    assert saved["finished"]
    return args, saved, root / "ref"


@pytest.fixture(scope="module")
def mlp_run(tmp_path_factory):
    return trained_run(tmp_path_factory, MLP_RECIPE, MLP_SMALL, "images")


@pytest.fixture(scope="module")
def detector_run(tmp_path_factory):
    if not (ROOT / "recipes" / "cfg" / "yolov3-tiny.cfg").exists():
        pytest.skip("needs recipes/cfg/yolov3-tiny.cfg")
    return trained_run(tmp_path_factory, DETECTOR_RECIPE, DETECTOR_SMALL, "dataset")


def resume_from(args: list[str], state, out: Path, capsys) -> tuple[int, list[str]]:
    """Put `state` at out/train/last.pt as the toolchain writes it, run `train` again: (exit code, stderr lines)."""
    path = out / "train" / "last.pt"
    checkpoint.save(path, state)
    capsys.readouterr()
    code = main(["train", *args, "--out", str(out)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "weights_only" not in captured.err
    return code, own_lines(captured.err)


def unfinished(saved: dict, change) -> dict:
    state = copy.deepcopy(saved)
    state["finished"] = False
    change(state)
    return state


def shrink_optimizer_state(optimizer: dict) -> None:
    """The first per-parameter tensor of an optimizer state (a momentum, say) cut to two values."""
    entry = next(iter(optimizer["state"].values()))
    name = next(k for k, v in entry.items() if isinstance(v, torch.Tensor) and v.dim())
    entry[name] = torch.zeros(2)


def assert_refused(code: int, lines: list[str], path: Path, why: str) -> None:
    assert code == 2
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"error: {path}: not a usable checkpoint of this run (")
    assert lines[0].endswith("); delete it to start afresh")
    assert why in lines[0]


# ---------------------------------------------------------------- the MLP's last.pt

@pytest.mark.parametrize("change,why", [
    (lambda s: s.pop("optimizer"), "no 'optimizer'"),
    (lambda s: s["model"].__setitem__("hidden.weight", torch.zeros(3, 3)), "model['hidden.weight'] is [3, 3] float32"),
    (lambda s: s.__setitem__("epoch", -3), "'epoch' is -3, outside 0 to 300"),
    (lambda s: s.__setitem__("epoch", 10 ** 9), "'epoch' is 1000000000, outside 0 to 300"),
    (lambda s: s["best_model"].pop("output.bias"), "'best_model' has missing output.bias"),
    (lambda s: s["history"]["val"].pop(), "'history.val'"),
    (lambda s: s["optimizer"]["param_groups"].append({"params": [9]}), "'optimizer' has 2 parameter groups"),
    (lambda s: s.__setitem__("best_epoch", 301), "'best_epoch' is 301"),
])
@pytest.mark.slow
def test_a_resume_file_that_does_not_fit_the_run_is_refused_in_one_line(mlp_run, tmp_path, capsys, change, why):
    args, saved, _ = mlp_run
    code, lines = resume_from(args, unfinished(saved, change), tmp_path, capsys)
    assert_refused(code, lines, tmp_path / "train" / "last.pt", why)
    assert (tmp_path / "train" / "last.pt").exists(), "the file is the user's to delete"


@pytest.mark.slow
def test_a_resume_file_that_needs_pickled_code_is_refused_in_one_line(mlp_run, tmp_path, capsys):
    args, saved, _ = mlp_run
    code, lines = resume_from(args, {"digest": saved["digest"], "model": Custom()}, tmp_path, capsys)
    assert_refused(code, lines, tmp_path / "train" / "last.pt", "pickled code")
    assert "add_safe_globals" not in lines[0] and "trusted source" not in lines[0]


@pytest.mark.slow
def test_a_damaged_resume_file_is_refused_and_deleting_it_starts_afresh(mlp_run, tmp_path, capsys):
    args, saved, _ = mlp_run
    path = tmp_path / "train" / "last.pt"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"PK\x03\x04 not really an archive")
    capsys.readouterr()
    code = main(["train", *args, "--out", str(tmp_path)])
    assert_refused(code, own_lines(capsys.readouterr().err), path, "not a torch archive")
    path.unlink()
    assert main(["train", *args, "--out", str(tmp_path)]) == 0
    assert "resumed" not in capsys.readouterr().out


@pytest.mark.slow
def test_an_unfinished_checkpoint_of_the_run_still_resumes(mlp_run, tmp_path, capsys):
    args, saved, _ = mlp_run
    state = unfinished(saved, lambda s: None)
    checkpoint.save(tmp_path / "train" / "last.pt", state)
    assert main(["train", *args, "--out", str(tmp_path)]) == 0
    assert f"resumed at epoch {saved['epoch']}" in capsys.readouterr().out


# ---------------------------------------------------------------- the detector's last.pt

@pytest.mark.parametrize("change,why", [
    (lambda s: s["progress"].__setitem__("epoch", 10 ** 9), "'progress.epoch' is 1000000000, outside 0 to 2"),
    (lambda s: s["progress"].__setitem__("epoch", -3), "'progress.epoch' is -3"),
    (lambda s: s["progress"].__setitem__("favourite", 1), "'progress' has keys"),
    (lambda s: s["history"]["loss"].append(1.0), "'history.loss'"),
    (lambda s: s.pop("cfg"), "no 'cfg'"),
    (lambda s: shrink_optimizer_state(s["optimizer"]), "is [2] float32, its parameter"),
])
@pytest.mark.slow
def test_a_detector_resume_file_that_does_not_fit_the_run_is_refused_in_one_line(detector_run, tmp_path, capsys,
                                                                                  change, why):
    args, saved, _ = detector_run
    code, lines = resume_from(args, unfinished(saved, change), tmp_path, capsys)
    assert_refused(code, lines, tmp_path / "train" / "last.pt", why)


@pytest.mark.slow
def test_an_unfinished_detector_checkpoint_of_the_run_still_resumes(detector_run, tmp_path, capsys):
    args, saved, _ = detector_run
    code, lines = resume_from(args, unfinished(saved, lambda s: None), tmp_path, capsys)
    assert code == 0, lines


# ---------------------------------------------------------------- the trained model.pt

@pytest.mark.slow
def test_a_trained_model_file_loads_checked(mlp_run):
    _, _, ref = mlp_run
    model, saved = checkpoint.load_trained_mlp(ref / "train" / "model.pt")
    assert not model.training and len(saved["classes"]) == model.outputs == 4
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, saved["model"][name])


@pytest.mark.parametrize("change,why", [
    (lambda s: s["classes"].pop(), "'classes' is not 4 distinct names"),
    (lambda s: s["arch"].__setitem__("hidden", 10 ** 9), "'arch.hidden' is 1000000000"),
    (lambda s: s["arch"].__setitem__("hidden", 7), "model['hidden.weight'] is [32, 16] float32, the model's is [7, 16]"),
    (lambda s: s["model"].__setitem__("extra", torch.zeros(1)), "'model' has extra extra"),
    (lambda s: s["features"].__setitem__("parts", 8), "'features.parts' is 8"),
    (lambda s: s.__setitem__("model", Custom()), "pickled code"),
])
@pytest.mark.slow
def test_a_trained_model_file_that_does_not_fit_is_refused_in_one_line(mlp_run, tmp_path, change, why):
    _, _, ref = mlp_run
    state = torch.load(ref / "train" / "model.pt", weights_only=True)
    change(state)
    path = tmp_path / "model.pt"
    torch.save(state, path)
    with pytest.raises(UserError) as raised:
        checkpoint.load_trained_mlp(path)
    assert len(raised.value.problems) == 1
    line = raised.value.problems[0]
    assert line.startswith(f"{path}: not a usable trained model (") and why in line, line
    assert line.endswith("delete it and run `toolchain train` again with this recipe and --out")


# ---------------------------------------------------------------- Ctrl-C again and again

@pytest.mark.slow
def test_ctrl_c_again_and_again_exits_1_in_one_line_and_leaves_a_checkpoint_that_resumes_exactly(
        mlp_run, tmp_path, capsys):
    args, _, ref = mlp_run
    out = tmp_path / "stopped"
    command = subprocess.Popen([sys.executable, "-m", "toolchain", "train", *args, "--out", str(out)], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = bytearray()

    def read():
        while chunk := command.stderr.read1(4096):
            err.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    started = time.monotonic()
    while b"train:" not in err and command.poll() is None and time.monotonic() - started < 60:
        time.sleep(0.005)
    # The first Ctrl-C asks for a stop at the epoch boundary; the rest keep coming, every 5 ms,
    # while it saves, reports and exits (on the code before this test, a traceback or exit -2).
    time.sleep(0.05)
    command.send_signal(signal.SIGINT)
    time.sleep(0.03)
    stop = time.monotonic() + 5
    while command.poll() is None and time.monotonic() < stop:
        command.send_signal(signal.SIGINT)
        time.sleep(0.005)
    code = command.wait(timeout=30)
    reader.join(timeout=10)
    text = err.decode(errors="replace")
    lines = own_lines(text)
    assert code == 1, text[-2000:]
    assert "Traceback" not in text and "Exception ignored" not in text, text[-2000:]
    assert len(lines) == 1 and lines[0].startswith("failed: training interrupted"), lines

    last = out / "train" / "last.pt"
    if last.exists() and not torch.load(last, weights_only=True)["finished"]:
        capsys.readouterr()
        assert main(["train", *args, "--out", str(out)]) == 0
        assert "resumed at epoch" in capsys.readouterr().out
        resumed = torch.load(out / "train" / "model.pt", weights_only=True)["model"]
        straight = torch.load(ref / "train" / "model.pt", weights_only=True)["model"]
        assert all(torch.equal(resumed[k], straight[k]) for k in straight)


def test_ctrl_c_while_a_checkpoint_is_written_waits_for_the_whole_file(tmp_path, monkeypatch):
    real_save = torch.save

    def save_with_ctrl_c(state, file):
        signal.raise_signal(signal.SIGINT)          # mid-write: the default handler would raise here
        real_save(state, file)

    monkeypatch.setattr(torch, "save", save_with_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save(tmp_path / "last.pt", {"x": torch.arange(3)})
    assert torch.equal(torch.load(tmp_path / "last.pt", weights_only=True)["x"], torch.arange(3))
    assert artifacts.owned(tmp_path / "last.pt"), "the ownership record was written with it"


# ---------------------------------------------------------------- early stopping and resume

def test_a_run_stopped_where_its_patience_ran_out_resumes_to_the_straight_run(tmp_path):
    arch = {"kind": "mlp", "inputs": 4, "hidden": 6, "outputs": 3, "levels": 32, "activation": "tansig"}
    g = torch.Generator().manual_seed(0)
    labels = torch.randint(0, 3, (90,), generator=g)
    codes = torch.randint(0, 12, (90, 4), generator=g)
    codes[torch.arange(90), labels] += 18
    splits = {"train": (codes[:60], labels[:60]), "val": (codes[60:75], labels[60:75]), "test": (codes[75:], labels[75:])}
    settings = SimpleNamespace(optimizer="adam", lr=0.05, momentum=0.9, weight_decay=0.0, loss="mse", epochs=400,
                               batch_size=0, patience=5, checkpoint_every=1000)
    first = build(arch, "nguyen_widrow", 0)
    straight = fit(first, splits, settings, 0, tmp_path / "a.pt", "d")
    assert straight.epochs_run < settings.epochs, "the toy run stops early"

    def ctrl_c_at_the_last_epoch(epoch):
        if epoch == straight.epochs_run:
            signal.raise_signal(signal.SIGINT)

    with pytest.raises(RunFailure, match=f"interrupted after epoch {straight.epochs_run};"):
        fit(build(arch, "nguyen_widrow", 0), splits, settings, 0, tmp_path / "b.pt", "d",
            on_epoch=ctrl_c_at_the_last_epoch)
    second = build(arch, "nguyen_widrow", 0)
    resumed = fit(second, splits, settings, 0, tmp_path / "b.pt", "d")
    assert resumed.resumed_from == straight.epochs_run
    assert resumed.history == straight.history and resumed.best_epoch == straight.best_epoch
    assert all(torch.equal(first.state_dict()[k], v) for k, v in second.state_dict().items()), "the best weights"
