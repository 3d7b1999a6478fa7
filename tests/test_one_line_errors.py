"""Tracebacks where one line is promised: sizes checked before reading, hostile label files,
torchrun's variables, long names, full disks and file-size limits, an empty --out.

Each case is a user's file or setting (or the machine's state) that once ended in a traceback,
a hang or a message without the file's name; each now gives one line naming the file and
place, with exit 2 for a user's mistake and 1 for the run's own failure.
"""

import errno
import json
import os
import signal
import subprocess
import sys
import tracemalloc
from contextlib import contextmanager

import pytest

from conftest import copy_scenes, error_lines as errors, run_cli as cli, smoke_recipe as recipe
from toolchain import artifacts
from toolchain.cli import main
from toolchain.data.yolo_labels import yolo_names
from toolchain.errors import UserError
from toolchain.models.darknet import DarknetModel, read_darknet_weights
from toolchain.models.darknet_cfg import parse_cfg
from toolchain.provenance import data_suffix


@contextmanager
def within(seconds: int):
    """Fails the test when the block runs past `seconds` (a hang, not a timing)."""
    def late(*_):
        raise TimeoutError(f"still running after {seconds} s")
    previous = signal.signal(signal.SIGALRM, late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ---- 4. a weights file's size is checked before it is read -------------------------------------------

SMALL_CFG = ("[net]\nwidth=32\nheight=32\nchannels=3\n[convolutional]\nbatch_normalize=1\nfilters=4\nsize=3\n"
             "stride=1\npad=1\nactivation=leaky\n[convolutional]\nfilters=18\nsize=1\nstride=1\npad=1\n"
             "activation=linear\n[yolo]\nmask=0,1,2\nanchors=4,6,10,12,20,30\nclasses=1\nnum=3\n")


def test_a_device_as_weights_is_refused_unread(tmp_path):
    model = DarknetModel(parse_cfg(SMALL_CFG))
    link = tmp_path / "zero.weights"
    link.symlink_to("/dev/zero")
    with pytest.raises(UserError, match="not a regular file; a Darknet .weights file is a plain file"):
        read_darknet_weights(model, link, partial=True)


def test_a_huge_sparse_weights_file_is_refused_unread(tmp_path):
    model = DarknetModel(parse_cfg(SMALL_CFG))
    big = tmp_path / "big.weights"
    size = 2 * 2 ** 30
    with open(big, "wb") as f:
        f.truncate(size)                      # 2 GB, sparse: nothing on disk
    values = 4 * 27 + 4 * 4 + 18 * 4 + 18    # conv0 weights, BN (4 x 4), conv1 weights and bias
    tracemalloc.start()
    try:
        with pytest.raises(UserError) as caught:
            read_darknet_weights(model, big, partial=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    need = 16 + 4 * values                      # a zero header is version 0.0: its `seen` takes 4 bytes
    assert str(caught.value) == (f"{big}: {size} bytes, but the cfg's convolutional layers need {need}; "
                                 f"{size - need} bytes are left over at byte {need} (wrong cfg for these weights?)")
    assert peak < 2 ** 20, f"{peak} bytes allocated: the file was read before its size was checked"


# ---- 7. a data.yaml of 200,000 names -------------------------------------------------------------------

@pytest.mark.slow
def test_two_hundred_thousand_class_names_are_read_at_once(tmp_path):
    names = [f"c{i}" for i in range(200_000)]
    (tmp_path / "data.yaml").write_text("train: images/train\nnames:\n" + "".join(f"  - {n}\n" for n in names))
    with within(60):
        assert yolo_names(tmp_path) == names
    (tmp_path / "data.yaml").write_text("train: images/train\nnames:\n" + "".join(f"  - {n}\n" for n in names)
                                        + "  - c5\n")
    with within(60), pytest.raises(UserError, match=r"data.yaml:2: names: 'c5' listed twice"):
        yolo_names(tmp_path)


# ---- 10. fruit labels with a centre of NaN or Infinity, or nested 100,000 deep ----------------------------

@pytest.mark.parametrize("labels, reason", [
    ('{"objects": [{"kind": "fig", "centre": [NaN, 3]}]}', "object 0 has no centre [x, y] of two finite numbers"),
    ('{"objects": [{"kind": "fig", "centre": [Infinity, 3]}]}', "object 0 has no centre [x, y] of two finite"),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply to read"),
    ('{"objects": [{"kind": ["' + "k" * 100_000 + '"], "centre": [1, 2]}]}', "object 0's kind ['kkkkkkkkkk"),
])
@pytest.mark.parametrize("workers", [1, 2])
def test_a_hostile_labels_file_skips_its_scene_by_name(smoke_copy, tmp_path, capsys, labels, reason, workers):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes")
    (scenes / "000001" / "labels.json").write_text(labels)
    code, out, err = cli(capsys, "eval", recipe("fruit"), f"workers={workers}", "--out", run, "--data", scenes)
    assert code == 0 and "Traceback" not in err, err
    skipped = [text for text in out.splitlines() if text.startswith("skipped")]
    assert len(skipped) == 1 and skipped[0].startswith(f"skipped {scenes / '000001'}: ") and reason in skipped[0]
    assert len(skipped[0]) < 400, "a long kind is quoted in short"
    metrics = (run / f"eval{data_suffix(scenes)}" / "metrics.json").read_text()
    assert "k" * 61 not in metrics


def test_a_long_unknown_kind_is_quoted_in_short(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes")
    labels = json.loads((scenes / "000001" / "labels.json").read_text())
    labels["objects"][0]["kind"] = "k" * 100_000
    (scenes / "000001" / "labels.json").write_text(json.dumps(labels))
    code, out, err = cli(capsys, "eval", recipe("fruit"), "--out", run, "--data", scenes)
    assert code == 0, err
    said = [text for text in out.splitlines() if "are not among data.kinds" in text]
    assert len(said) == 1 and said[0].startswith("1 fruits of kind " + repr("k" * 60) + "... in 1 scenes")
    assert len(said[0]) < 400
    assert "k" * 61 not in (run / f"eval{data_suffix(scenes)}" / "metrics.json").read_text()


# ---- 12. WORLD_SIZE without torchrun ----------------------------------------------------------------------

@pytest.mark.parametrize("environment, says", [
    ({"WORLD_SIZE": "2"}, "WORLD_SIZE=2 but RANK, LOCAL_RANK, MASTER_ADDR, MASTER_PORT not set: start distributed"),
    ({"WORLD_SIZE": "2", "RANK": "0", "LOCAL_RANK": "0"}, "WORLD_SIZE=2 but MASTER_ADDR, MASTER_PORT not set"),
    ({"WORLD_SIZE": "two"}, "WORLD_SIZE='two' is not a number of processes"),
])
def test_world_size_without_torchrun_is_one_line(smoke_copy, capsys, monkeypatch, environment, says):
    run = smoke_copy("tydet")
    for name in ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(name, raising=False)
    for name, value in environment.items():
        monkeypatch.setenv(name, value)
    code, out, err = cli(capsys, "prune", recipe("tydet"), "--out", run)
    assert code == 2 and len(errors(err)) == 1 and says in errors(err)[0], err


# ---- 16. full disk, file-size limit, an empty --out -----------------------------------------------------

def test_a_write_error_without_a_file_name_gets_the_files(smoke_copy, capsys, monkeypatch):
    run = smoke_copy("chaincode")
    real_open = open

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))     # as a real write call: no file name

    def full_disk(path, mode="r", *args, **kwargs):
        f = real_open(path, mode, *args, **kwargs)
        return Full(f) if "w" in mode and ".metrics.json." in str(path) else f

    monkeypatch.setattr(artifacts, "open", full_disk, raising=False)
    code, out, err = cli(capsys, "eval", recipe("chaincode"), "--out", run)
    assert code == 1 and errors(err) == [f"failed: {run / 'eval' / 'metrics.json'}: No space left on device"], err


def test_a_file_size_limit_names_the_file(smoke_copy):
    run = smoke_copy("chaincode")
    script = ("import resource, sys\nresource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))\n"
              "from toolchain.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    done = subprocess.run([sys.executable, "-c", script, "export", str(recipe("chaincode")), "--out", str(run)],
                          capture_output=True, text=True, timeout=300)
    lines = errors(done.stderr)
    assert done.returncode == 1 and len(lines) == 1 and lines[0].endswith(": File too large"), done.stderr
    assert lines[0].startswith(f"failed: {run / 'export'}/")


@pytest.mark.parametrize("flag", ["--out", "--data", "--convert"])
def test_an_empty_folder_argument_is_refused(capsys, flag, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    command = {"--out": "data", "--data": "eval", "--convert": "data"}[flag]
    args = [command, str(recipe("chaincode")), flag, ""] + (["--out", "x"] if flag != "--out" else [])
    with pytest.raises(SystemExit) as exited:
        main(args)
    assert exited.value.code == 2
    assert f"error: argument {flag}: an empty path; name a folder" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
