"""Shared by tests: the paper's MLP core as recipes/chaincode-mlp.yaml sets it, MLP-core graphs
built from formats and words (and random ones), the literal rounding of a shift, and Darknet
models with random weights and batch-norm statistics, and each smoke run, made once per session
(when a test first asks for it) and copied for each test that changes it.

Paths are taken from this file, never from the working directory: the tests pass from any folder."""

import contextlib
import io
import shutil
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from toolchain import recipe as recipes
from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS, Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.models.darknet import DarknetModel
from toolchain.pipelines import SCHEMAS

ROOT = Path(__file__).resolve().parents[1]                  # the repository
RECIPES = ROOT / "recipes"
CHAINCODE_RECIPE = RECIPES / "chaincode-mlp.yaml"
# the stock YOLOv3-tiny cfg of the Darknet project, beside the repository (not shipped with it)
STOCK_CFG = Path("/work/shared/reference/darknet-yolov3-tiny.cfg")
if not STOCK_CFG.exists():
    STOCK_CFG = ROOT.parent / "shared" / "reference" / "darknet-yolov3-tiny.cfg"


# One torch thread for the whole session. The detector's training sets the count process-wide
# (train/detector.py use_threads) and leaves it, so without this every in-process run after the
# first detector test had one thread and those before it all cores: the results and the times
# of a test depended on which tests ran before it (tiny models on a busy machine run many times
# slower with more threads than cores free).
torch.set_num_threads(1)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    """A test that reads a smoke run is `slow`: the run is a whole pipeline (data to verify), and
    `-m "not slow"` must not make one. Other slow tests carry the mark themselves."""
    for item in items:
        if {"smoke_runs", "smoke_copy"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True)
def own_signal_handlers():
    """Each test starts with Python's SIGINT / SIGTERM handlers and leaves them so: a test that
    runs the CLI's interrupt path in-process installs the repeat absorber (stop_request.py),
    which would swallow the next test's Ctrl-C for a few seconds."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    for sig, handler in saved.items():
        if handler is not None:
            signal.signal(sig, handler)


def paper_core(**tensors):
    """(hardware, quantize) sections of the default recipe, with `quantize.tensors` overrides."""
    recipe = recipes.load(CHAINCODE_RECIPE, [], SCHEMAS)
    return recipe.hardware, SimpleNamespace(**{**recipe.quantize.to_dict(), "tensors": tensors})


def randomised(sections, seed=0) -> DarknetModel:
    """A model of `sections` with random weights and non-trivial BN statistics, in eval mode."""
    torch.manual_seed(seed)
    model = DarknetModel(sections)
    with torch.no_grad():
        for _, layer in model.conv_layers():
            if layer.bn is not None:
                layer.bn.weight.uniform_(0.5, 1.5)
                layer.bn.bias.normal_(0, 0.2)
                layer.bn.running_mean.normal_(0, 0.2)
                layer.bn.running_var.uniform_(0.5, 2.0)
            else:
                layer.conv.bias.normal_(0, 0.2)
    return model.eval()


def core_graph(codes_bits, x, rom1, bias1, acc1, address, rom3, rom2, bias2, acc2, outputs):
    """An MLP-core graph from formats and words (x, acc*, address: Fixed; rom*/bias*: Param)."""
    inputs, hidden = rom1.words.shape
    tensors = {"codes": Tensor(Fixed(codes_bits, 0, signed=False), (inputs,)), "x": Tensor(x, (inputs,)),
               "acc1": Tensor(acc1, (hidden,)), "address": Tensor(address, (hidden,)),
               "h": Tensor(rom3.format, (hidden,)), "acc2": Tensor(acc2, (outputs,)),
               "class": Tensor(Fixed(max(1, int(np.ceil(np.log2(outputs)))), 0, signed=False), ())}
    params = {"rom1": rom1, "bias1": bias1, "rom3": rom3, "rom2": rom2, "bias2": bias2}
    ops = [Op("centre", "offset", ["codes"], "x", attrs={"offset": 1 << (codes_bits - 1)}),
           Op("hidden", "dense", ["x"], "acc1", {"weight": "rom1", "bias": "bias1"}),
           Op("shift", "requantize", ["acc1"], "address"),
           Op("sigmoid", "lut", ["address"], "h", {"table": "rom3"}),
           Op("output", "dense", ["h"], "acc2", {"weight": "rom2", "bias": "bias2"}),
           Op("max", "argmax", ["acc2"], "class", attrs={"ties": "first"})]
    graph = IntegerGraph(["codes"], ["class"], tensors, params, ops)
    assert graph.check() is None
    return graph


def random_core(rng) -> IntegerGraph:
    inputs, hidden, outputs = int(rng.integers(1, 9)), int(rng.integers(1, 12)), int(rng.integers(2, 6))
    codes_bits = int(rng.integers(2, 7))
    mode = lambda: dict(rounding=str(rng.choice(ROUNDINGS)), overflow=str(rng.choice(OVERFLOWS)))

    def param(shape, bits):
        fmt = Fixed(bits, int(rng.integers(-2, bits + 2)), **mode())
        return Param(fmt, rng.integers(fmt.min_int, fmt.max_int + 1, shape).astype(np.int64))

    x = Fixed(codes_bits, codes_bits - 1, rounding="floor")
    rom1, bias1 = param((inputs, hidden), int(rng.integers(2, 14))), param((hidden,), int(rng.integers(2, 18)))
    # narrow accumulators now and then, so saturating and wrapping MACs overflow mid-sum
    signed = lambda: bool(rng.random() < 0.75)      # unsigned now and then: sums clamp at 0 mid-way
    acc1 = Fixed(int(rng.integers(4, 26)), x.exp + rom1.format.exp, signed(), **mode())
    address = Fixed(int(rng.integers(2, 9)), int(rng.integers(-4, 12)), signed(), **mode())
    rom3 = param((1 << address.bits,), int(rng.integers(2, 10)))
    rom2, bias2 = param((hidden, outputs), int(rng.integers(2, 10))), param((outputs,), int(rng.integers(2, 18)))
    acc2 = Fixed(int(rng.integers(4, 26)), rom3.format.exp + rom2.format.exp, signed(), **mode())
    return core_graph(codes_bits, x, rom1, bias1, acc1, address, rom3, rom2, bias2, acc2, outputs)


# ---- smoke runs shared by the whole session ---------------------------------------------------

# The chain-code flow on the paper's recipe, small: 96 images, 400 epochs (seconds on a CPU).
CHAINCODE_SMALL = ["data.scenes.per_class=24", "data.scenes.width=200", "data.scenes.height=150",
                   "train.epochs=400", "train.optimizer=adam", "train.lr=0.01", "workers=2",
                   "export.test_vectors=10"]
# name -> (recipe, overrides) of each `toolchain run` the tests share
SMOKE_RUNS = {"chaincode": (RECIPES / "chaincode-mlp-smoke.yaml", []),
              "chaincode-small": (CHAINCODE_RECIPE, CHAINCODE_SMALL),
              "fruit": (RECIPES / "fruit-sorter-smoke.yaml", []),
              "tydet": (RECIPES / "tydet-smoke.yaml", []),
              "yolov3-tiny": (RECIPES / "yolov3-tiny-smoke.yaml", [])}


class SmokeRuns:
    """`smoke_runs(name)`: the run folder of SMOKE_RUNS[name], made on first use; `printed(name)`: its stdout.

    Read it, never change it: a test that writes into a run folder takes `smoke_copy(name)`."""

    def __init__(self, folder_for):
        self.folder_for, self.made, self.said, self.states = folder_for, {}, {}, {}

    def __call__(self, name: str) -> Path:
        if name not in self.made:
            from toolchain.cli import main

            recipe, overrides = SMOKE_RUNS[name]
            out = self.folder_for(name) / "run"
            # its lines stay out of the output of the test that happened to ask first
            said, complained = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(complained):
                code = main(["run", str(recipe), *overrides, "--out", str(out)])
            assert code == 0, f"toolchain run {recipe.name} {' '.join(overrides)}:\n{complained.getvalue()[-3000:]}"
            self.made[name], self.said[name], self.states[name] = out, said.getvalue(), files_of(out)
        return self.made[name]

    def changed(self) -> list[str]:
        """The runs a test wrote into (a file added, removed or rewritten) since they were made."""
        return [name for name, out in self.made.items() if files_of(out) != self.states[name]]

    def printed(self, name: str) -> str:
        self(name)
        return self.said[name]


def files_of(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")
            if p.is_file() and p.name != ".toolchain.lock"}


@pytest.fixture(scope="session")
def smoke_runs(tmp_path_factory):
    runs = SmokeRuns(lambda name: tmp_path_factory.mktemp(f"smoke-{name}"))
    yield runs
    assert not runs.changed(), f"tests wrote into the shared smoke runs {runs.changed()}: take smoke_copy instead"


@pytest.fixture
def smoke_copy(smoke_runs, tmp_path):
    """`smoke_copy(name)`: a private copy of that shared smoke run, free to change or damage."""
    def copy(name: str) -> Path:
        target = tmp_path / name
        shutil.copytree(smoke_runs(name), target, symlinks=True)
        return target

    return copy


def run_fixtures(name: str):
    """A test file's fixtures for one smoke run: `run_folder`, the session's shared run (read
    only), and `run_copy`, a private copy for a test that runs a stage in it or damages a file.
    In the file: `run_folder, run_copy = run_fixtures("tydet")`."""
    @pytest.fixture
    def run_folder(smoke_runs):
        return smoke_runs(name)

    @pytest.fixture
    def run_copy(smoke_copy):
        return smoke_copy(name)

    return run_folder, run_copy


def smoke_recipe(name: str) -> Path:
    return SMOKE_RUNS[name][0]


def run_cli(capsys, *args):
    """(exit code, stdout, stderr) of `toolchain ARGS` run in this process."""
    from toolchain.cli import main

    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def error_lines(err: str) -> list[str]:
    """The CLI's one-line problems in `err` (`error: ...` and `failed: ...`)."""
    return [text for text in err.splitlines() if text.startswith(("error:", "failed:"))]


def copy_scenes(run: Path, folder: Path, count: int = 3) -> Path:
    """The first `count` rendered scene folders of a fruit run, copied into `folder` (a user's folder)."""
    for name in sorted(p.name for p in (run / "data" / "scenes").iterdir() if p.is_dir())[:count]:
        shutil.copytree(run / "data" / "scenes" / name, folder / name)
    return folder
