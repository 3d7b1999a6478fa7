"""Fault injection: what a careless or hostile user (or a full disk) does to a run, and what must hold then.

One class of issue 8 per block: nothing a user owns is replaced or lost; skipped images are
counted, not scored; hostile recipes fail before they allocate; I/O trouble is one line and
exit 1 with nothing half written; settings that cannot work fail at `validate`; one command at
a time per run folder; stages never mix results of different settings; foreign files are
quoted only in short. Read-only and full file systems are real tmpfs mounts where the machine
allows it (root), and simulated by a failing write call otherwise.
"""

import errno
import json
import os
import shutil
import subprocess
import tracemalloc
from contextlib import contextmanager
from pathlib import Path

import pytest

from toolchain import artifacts, recipe as recipes
from conftest import CHAINCODE_SMALL as SMALL, SMOKE_RUNS, error_lines as errors, run_cli as cli, smoke_recipe
from toolchain.errors import UserError
from toolchain.pipelines import SCHEMAS
from toolchain.provenance import data_suffix

RECIPE = SMOKE_RUNS["chaincode-small"][0]
DETECTOR = smoke_recipe("yolov3-tiny")
CLASSES = recipes.load(RECIPE, [], SCHEMAS).data.classes


@pytest.fixture
def run(smoke_copy, tmp_path):
    """A copy of the session's small chain-code run (RECIPE with SMALL) at tmp_path/run."""
    assert SMOKE_RUNS["chaincode-small"] == (RECIPE, SMALL)
    copy = tmp_path / "run"
    smoke_copy("chaincode-small").rename(copy)
    return copy


def tree(folder: Path) -> dict:
    """Every file under `folder` with its bytes (the run lock's empty file aside)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".toolchain.lock"}


def photo_folder(run: Path, folder: Path, per_class: int) -> Path:
    """A user's folder of photos: the first images of each class of the run's rendered data."""
    for name in CLASSES:
        (folder / name).mkdir(parents=True)
        for src in sorted((run / "data" / "images" / name).glob("*.jpg"))[:per_class]:
            shutil.copy(src, folder / name / src.name)
    return folder


@contextmanager
def tmpfs(where: Path, size: str):
    """A small real file system (tmpfs) at `where`; skips the test where mounting is not allowed."""
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if done.returncode:
        pytest.skip("cannot mount a tmpfs here (not root); the simulated variant covers this case")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


# ---- 1. nothing a user owns is replaced ----------------------------------------------------------

def test_export_keeps_the_users_files_beside_the_roms(run, capsys):
    (run / "export" / "board.xpr").write_text("my Vivado project")
    (run / "export" / "sim").mkdir()
    (run / "export" / "sim" / "tb.v").write_text("module tb; endmodule")
    before = (run / "export" / "rom1.coe").read_bytes()
    code, out, err = cli(capsys, "export", RECIPE, *SMALL, "--out", run)
    assert code == 0, err
    assert (run / "export" / "board.xpr").read_text() == "my Vivado project"
    assert (run / "export" / "sim" / "tb.v").read_text() == "module tb; endmodule"
    assert (run / "export" / "rom1.coe").read_bytes() == before
    assert "board.xpr" not in json.loads((run / "export" / "manifest.json").read_text())["files"]


def test_export_refuses_to_replace_a_file_of_ours_that_the_user_edited(run, capsys):
    edited = run / "export" / "rom1.coe"
    edited.write_text(edited.read_text().replace("memory_initialization_radix=16", "memory_initialization_radix=16 "))
    mine = edited.read_bytes()
    code, out, err = cli(capsys, "export", RECIPE, *SMALL, "--out", run)
    assert code == 2 and errors(err) == [f"error: {edited}: changed since the toolchain wrote it; refusing to "
                                         f"replace it: move it away first"]
    assert edited.read_bytes() == mine


def test_a_users_own_datasets_are_never_replaced(tmp_path, capsys):
    """A YOLO dataset with its data.yaml, or photos with a card.yaml, in the place a stage writes."""
    yolo = tmp_path / "a" / "data" / "dataset"
    (yolo / "images" / "train").mkdir(parents=True)
    (yolo / "data.yaml").write_text("names: [part]\ntrain: images/train\n")
    (yolo / "images" / "train" / "0.jpg").write_bytes(b"my photo")
    photos = tmp_path / "b" / "data" / "images"
    (photos / "circle").mkdir(parents=True)
    (photos / "card.yaml").write_text("my notes")
    (photos / "circle" / "1.jpg").write_bytes(b"my photo")
    saved = tree(tmp_path)
    code, out, err = cli(capsys, "data", DETECTOR, "--out", tmp_path / "a")
    assert code == 2 and errors(err) == [f"error: {yolo}: exists and was not written by the toolchain; refusing "
                                         f"to replace it: choose an empty or new folder"]
    code, out, err = cli(capsys, "data", RECIPE, *SMALL, "--out", tmp_path / "b")
    assert code == 2 and errors(err) == [f"error: {photos}: exists and was not written by the toolchain; refusing "
                                         f"to replace it: choose an empty or new folder"]
    assert tree(tmp_path) == saved


def test_a_file_written_over_must_be_ours_and_unchanged(tmp_path):
    target = tmp_path / "metrics.json"
    target.write_text("the user's")
    with pytest.raises(UserError, match="not written by the toolchain"):
        artifacts.write_text(target, "ours")
    target.unlink()
    artifacts.write_text(target, "ours")
    artifacts.write_text(target, "ours again")           # ours and unchanged: replaced
    target.write_text("edited by the user")
    with pytest.raises(UserError, match="changed since"):
        artifacts.write_text(target, "ours")
    assert target.read_text() == "edited by the user"


def test_a_folder_swap_cut_short_loses_nothing(tmp_path):
    """A kill between the two renames leaves only .<name>.old; the next write puts it back, user files too."""
    final = tmp_path / "export"
    with artifacts.staged_folder(final) as tmp:
        (tmp / "rom.coe").write_text("old")
    (final / "mine.txt").write_text("keep me")
    os.replace(final, tmp_path / ".export.old")
    with artifacts.staged_folder(final) as tmp:
        (tmp / "rom.coe").write_text("new")
    assert (final / "rom.coe").read_text() == "new" and (final / "mine.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]


def test_a_crash_between_the_rename_and_the_record_leaves_the_file_ours(tmp_path, monkeypatch):
    target = tmp_path / "last.pt"
    artifacts.write_bytes(target, b"epoch 5")
    monkeypatch.setattr(artifacts, "_remember", lambda path, digest: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        artifacts.write_bytes(target, b"epoch 10")      # killed after the rename, before the record's last word
    monkeypatch.undo()
    assert target.read_bytes() == b"epoch 10" and artifacts.owned(target)
    artifacts.write_bytes(target, b"epoch 15")
    assert target.read_bytes() == b"epoch 15"


def test_a_copy_of_our_folder_made_by_the_user_is_theirs(tmp_path):
    """A backup copied into the folder carries our record, but the toolchain did not make that folder."""
    final = tmp_path / "export"
    with artifacts.staged_folder(final) as tmp:
        (tmp / "rom.coe").write_text("v1")
    shutil.copytree(final, final / "previous")
    (final / "empty").mkdir()
    with artifacts.staged_folder(final) as tmp:
        (tmp / "rom.coe").write_text("v2")
    assert (final / "previous" / "rom.coe").read_text() == "v1" and (final / "empty").is_dir()
    assert (final / "rom.coe").read_text() == "v2"


def test_a_stage_refuses_a_foreign_file_before_its_work(run, capsys, monkeypatch):
    (run / "train" / "curves.png").write_bytes(b"the user's own plot")
    monkeypatch.setattr("toolchain.pipelines.chaincode.fit", lambda *a, **k: pytest.fail("trained first"))
    code, out, err = cli(capsys, "train", RECIPE, *SMALL, "--out", run)
    assert code == 2 and "curves.png: not written by the toolchain" in err


@pytest.mark.parametrize("text,message", [
    ("task: chaincode\ntrain: " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
    ('base: "x\\0.yaml"\ntask: chaincode\n', "is not a usable path"),
])
def test_deep_nesting_and_nul_paths_are_one_line(tmp_path, capsys, text, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    code, out, err = cli(capsys, "validate", bad)
    assert code == 2 and len(errors(err)) == 1 and message in err


def test_torchrun_runs_only_a_detectors_training(capsys, monkeypatch, tmp_path):
    for name, value in dict(WORLD_SIZE="2", RANK="0", LOCAL_RANK="0", MASTER_ADDR="127.0.0.1",
                            MASTER_PORT="29500").items():
        monkeypatch.setenv(name, value)
    code, out, err = cli(capsys, "data", RECIPE, "--out", tmp_path)
    assert code == 2 and "under torchrun only a detector's train and prune run" in err


# ---- 2. skipped images are counted, not scored ------------------------------------------------------

def test_verify_data_counts_unreadable_images_apart(run, tmp_path, capsys):
    photos = photo_folder(run, tmp_path / "photos", 2)
    (photos / "circle" / "broken.jpg").write_bytes(b"\xff\xd8\xff garbage")
    (photos / "square" / "empty.png").write_bytes(b"")
    code, out, err = cli(capsys, "verify", RECIPE, *SMALL, "--out", run, "--data", photos)
    assert code in (0, 1) and len(errors(err)) <= 1, err        # passed, or failed the gate on 8 photos
    report = json.loads((run / f"verify{data_suffix(photos)}" / "metrics.json").read_text())
    skipped = sorted(Path(line.split(":")[0]).name for line in report["preprocessing"]["skipped"])
    assert skipped == ["broken.jpg", "empty.png"]
    assert report["count"] == 8 and report["preprocessing"]["skipped_unreadable"] == 2
    assert sum(map(sum, report["confusion"])) + sum(c["misses"] for c in report["per_class"].values()) == 8
    assert "2 unreadable skipped" in out + err


# ---- 3. hostile recipes fail before they allocate -----------------------------------------------------

def test_a_yaml_alias_bomb_is_refused_before_it_is_built(tmp_path, capsys):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\ntask: chaincode\ntrain:\n  lr: *i\n")
    assert bomb.stat().st_size < 600
    tracemalloc.start()
    code, out, err = cli(capsys, "validate", bomb)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert code == 2 and errors(err) == [f"error: {bomb}: expands to more than {recipes.MAX_VALUES} values through "
                                         f"YAML aliases; refusing it"]
    assert peak < 50 * 2**20


# ---- 4. I/O trouble: one line, exit 1, nothing half written -----------------------------------------

def test_out_naming_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    code, out, err = cli(capsys, "train", RECIPE, "--out", tmp_path / "afile")
    assert code == 2 and errors(err) == [f"error: {tmp_path / 'afile'}: --out names a file, not a folder"]


def test_a_read_only_file_system_is_one_line(run, tmp_path, capsys):
    with tmpfs(tmp_path / "ro", "16m") as ro:
        shutil.copytree(run, ro / "run", symlinks=True)
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        code, out, err = cli(capsys, "eval", RECIPE, *SMALL, "--out", ro / "run")
        assert code == 1 and len(errors(err)) == 1 and errors(err)[0].endswith("Read-only file system")
        code, out, err = cli(capsys, "data", RECIPE, *SMALL, "--out", ro / "new" / "run")
        assert code == 1 and errors(err) == [f"failed: {ro / 'new'}: Read-only file system"]


def test_a_full_disk_is_one_line_and_leaves_the_old_files(run, tmp_path, capsys):
    with tmpfs(tmp_path / "full", "12m") as full:
        shutil.copytree(run, full / "run", symlinks=True)
        before = tree(full / "run")
        with open(full / "filler", "wb") as f:
            try:
                while True:
                    f.write(b"\0" * 65536)
            except OSError:
                pass
        code, out, err = cli(capsys, "export", RECIPE, *SMALL, "export.layout=flat", "--out", full / "run")
        assert code == 1 and len(errors(err)) == 1 and errors(err)[0].endswith("No space left on device")
        assert errors(err)[0].startswith(f"failed: {full / 'run' / 'export'}/"), "the file that did not fit is named"
        assert tree(full / "run") == before, "the old export is whole and nothing half written is left"


def test_a_failing_write_is_one_line_and_leaves_the_old_file(run, capsys, monkeypatch):
    """The same on any machine: the write call itself fails as a full disk would."""
    before = tree(run)
    real_open = open

    def full_disk(path, mode="r", *args, **kwargs):
        if "w" in mode and Path(path).name.startswith(".metrics.json."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(artifacts, "open", full_disk, raising=False)
    # Another ROM1 word length: the graph files are new by the time metrics.json fails.
    code, out, err = cli(capsys, "quantize", RECIPE, *SMALL, "hardware.rom1_bits=10", "--out", run)
    assert code == 1 and len(errors(err)) == 1 and "No space left on device" in errors(err)[0]
    after = tree(run)
    assert after["quantize/metrics.json"] == before["quantize/metrics.json"]
    assert after["quantize/stage.json"] == before["quantize/stage.json"]
    assert not [name for name in after if ".tmp" in name]
    monkeypatch.setattr(artifacts, "open", real_open, raising=False)
    # The half-updated stage is not used under either setting: its record no longer fits its files.
    for settings, says in (([], "quantize/graph.json: not the file `quantize` recorded"),
                           (["hardware.rom1_bits=10"], "quantize was made with hardware.rom1_bits=1")):
        code, out, err = cli(capsys, "export", RECIPE, *SMALL, *settings, "--out", run)
        lines = errors(err)              # one line per problem
        assert code == 2 and any(says in line for line in lines), err
        assert all("quantize" in line for line in lines) and any("re-run `toolchain quantize`" in line for line in lines)


# ---- 5. settings that cannot work fail at validate ------------------------------------------------

@pytest.mark.parametrize("override,message", [
    ("data.split=[1,0,0]", "data.split: [1.0, 0.0, 0.0] of data.scenes.per_class=600 leaves val and test without"),
    ("data.classes=[circle,square,circle]", "data.classes: circle listed twice"),
    ("hardware.input_bits=4", "hardware.input_bits: 4 bits carry 16 codes, but features.levels is 32"),
    ("verify.source=mif", "verify.source: mif files are not among export.formats ['coe']"),
])
def test_validate_catches_settings_that_would_fail_late(override, message, capsys):
    extra = ["export.formats=[coe]"] if override.startswith("verify") else []
    code, out, err = cli(capsys, "validate", RECIPE, override, *extra)
    assert code == 2 and message in err


def test_validate_catches_a_detector_split_without_test_images(capsys):
    code, out, err = cli(capsys, "validate", DETECTOR, "data.scenes.count=6", "data.scenes.split=[0.9,0.1,0]")
    assert code == 2 and "data.scenes.split: [0.9, 0.1, 0.0] of data.scenes.count=6 leaves test without images" in err


def test_a_users_folder_too_small_for_the_split_fails_before_training(run, tmp_path, capsys):
    photos = photo_folder(run, tmp_path / "few", 2)
    code, out, err = cli(capsys, "train", RECIPE, *SMALL, f"data.path={photos}", "--out", tmp_path / "r")
    assert code == 2 and "leaves the val split without images of square, circle" in err
    assert not (tmp_path / "r" / "train").exists()


# ---- 6. one command at a time; temporary names never collide ----------------------------------------

def test_a_second_command_on_a_busy_run_folder_is_refused(run, capsys):
    from toolchain import run_lock

    with run_lock.locked(run, "train"):
        code, out, err = cli(capsys, "quantize", RECIPE, *SMALL, "--out", run)
    assert code == 1 and errors(err) == [f"failed: {run}: in use by `toolchain train` (pid {os.getpid()}); wait "
                                         f"for it to finish or choose another --out"]
    assert cli(capsys, "quantize", RECIPE, *SMALL, "--out", run)[0] == 0, "free again once the first has ended"


def test_temporary_names_are_unique(tmp_path):
    seen = []
    for _ in range(2):
        artifacts.write_with(tmp_path / "model.pt", lambda tmp: (seen.append(tmp), Path(tmp).write_bytes(b"x")))
    assert seen[0] != seen[1] and seen[0].parent == tmp_path and not seen[0].exists()


def test_written_files_keep_the_users_umask(tmp_path):
    old = os.umask(0o002)
    try:
        artifacts.write_text(tmp_path / "a.txt", "x")
        artifacts.write_with(tmp_path / "b.pt", lambda tmp: Path(tmp).write_bytes(b"x"))
        with artifacts.staged_folder(tmp_path / "c") as tmp:
            (tmp / "d").write_text("x")
    finally:
        os.umask(old)
    assert [oct((tmp_path / n).stat().st_mode & 0o777) for n in ("a.txt", "b.pt", "c")] == ["0o664", "0o664", "0o775"]


# ---- 7. stages never mix results of different settings ------------------------------------------

def test_export_refuses_keys_that_contradict_quantize(run, capsys):
    before = tree(run / "export")
    code, out, err = cli(capsys, "export", RECIPE, *SMALL, "hardware.rom1_bits=10", "--out", run)
    assert code == 2
    assert f"error: {run / 'quantize'} was made with hardware.rom1_bits=12, the recipe now says 10" in err
    assert f"error: {run / 'quantize'}: re-run `toolchain quantize` (or `toolchain run`)" in err
    assert tree(run / "export") == before


def test_a_users_folder_changed_after_training_is_noticed(run, tmp_path, capsys):
    photos = photo_folder(run, tmp_path / "mine", 6)
    mine = [*SMALL, f"data.path={photos}"]
    assert cli(capsys, "train", RECIPE, *mine, "train.epochs=5", "--out", tmp_path / "r")[0] == 0
    assert cli(capsys, "eval", RECIPE, *mine, "train.epochs=5", "--out", tmp_path / "r")[0] == 0
    shutil.copy(next((photos / CLASSES[0]).glob("*.jpg")), photos / CLASSES[0] / "added.jpg")
    code, out, err = cli(capsys, "eval", RECIPE, *mine, "train.epochs=5", "--out", tmp_path / "r")
    assert code == 2 and f"was made from {photos}, whose files have changed since" in err


def test_keys_that_do_not_decide_a_result_are_not_contradictions(run, capsys):
    assert cli(capsys, "eval", RECIPE, *SMALL, "train.checkpoint_every=7", "--out", run)[0] == 0


def test_verify_refuses_an_export_made_from_replaced_results(run, capsys):
    assert cli(capsys, "quantize", RECIPE, *SMALL, "quantize.norm=l1", "--out", run)[0] == 0
    code, out, err = cli(capsys, "verify", RECIPE, *SMALL, "quantize.norm=l1", "--out", run)
    assert code == 2 and (f"error: {run / 'export'} was made from `quantize` results that have since been replaced; "
                          f"re-run `toolchain export` with this recipe") in err


# ---- 9. a foreign file is quoted only in short ----------------------------------------------------

def test_base_must_be_a_recipe_and_foreign_lines_are_not_echoed(tmp_path, capsys):
    (tmp_path / "shadow.yaml").write_text("".join(f"{'u' * 70}{i}SECRET: x\n" for i in range(200)))
    child = tmp_path / "child.yaml"
    child.write_text("base: shadow.yaml\ntask: chaincode\n")
    code, out, err = cli(capsys, "validate", child)
    assert code == 2 and "SECRET" not in err
    assert len(errors(err)) == recipes.MOST_PROBLEMS + 1 and err.count("\n") == recipes.MOST_PROBLEMS + 1
    child.write_text("base: /etc/shadow\ntask: chaincode\n")
    code, out, err = cli(capsys, "validate", child)
    assert code == 2 and errors(err) == [f"error: {child}:1: base: must name another recipe, a .yaml or .yml "
                                         f"file, not '/etc/shadow'"]


def test_a_long_value_is_quoted_in_short(capsys):
    code, out, err = cli(capsys, "validate", RECIPE, "train.lr=" + "x" * 500)
    assert code == 2 and "x" * 60 not in err and "train.lr: expected a number, got 'xxx" in err
    assert recipes.load(Path(RECIPE), [], SCHEMAS).train.lr == 0.1
