"""The command line: exit codes, messages without tracebacks, and the chain-code flow end to end."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from toolchain.cli import main
from toolchain.provenance import data_suffix
from conftest import CHAINCODE_SMALL as SMALL, SMOKE_RUNS, smoke_recipe

RECIPE = str(SMOKE_RUNS["chaincode-small"][0])


def toolchain(*args):
    """Run the CLI in a fresh interpreter, as a user would."""
    done = subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)], capture_output=True, text=True)
    return done.returncode, done.stdout, done.stderr


@pytest.mark.parametrize("args,message", [
    (["validate", "missing.yaml"], "missing.yaml: cannot read the recipe"),
    (["train", RECIPE, "train.lr=fast"], "train.lr: expected a number, got 'fast'"),
    (["train", RECIPE, "nonsense"], "override 'nonsense': expected key.sub=value"),
    (["train", RECIPE, "--out", "x", "--bogus"], "unrecognized arguments: --bogus"),
    (["fly", RECIPE], "invalid choice: 'fly'"),
])
def test_user_mistakes_exit_2_without_traceback(args, message):
    code, out, err = toolchain(*args)
    assert code == 2
    assert message in err
    assert "Traceback" not in err


def test_validate_reports_every_problem(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("task: chaincode\ntrain:\n  lr: -1\n  epoch: 3\nfeatures:\n  parts: zero\n")
    code, out, err = toolchain("validate", bad)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(lines) == 3
    assert f"error: {bad}:3: train.lr: must be at least 0.0, got -1.0" in lines


def test_eval_before_train_is_a_user_error(tmp_path):
    code, out, err = toolchain("eval", RECIPE, "--out", tmp_path)
    assert code == 2 and "train: no results of `train` here" in err and "Traceback" not in err


def test_chaincode_flow_end_to_end(smoke_runs, smoke_copy, tmp_path, capsys):
    assert SMOKE_RUNS["chaincode-small"] == (Path(RECIPE), SMALL), "the shared run: `toolchain run RECIPE SMALL`"
    out = smoke_runs("chaincode-small")
    printed = smoke_runs.printed("chaincode-small")
    assert "data: 96 images" in printed and "train: test accuracy" in printed and "eval: test split" in printed
    assert "quantize: ROM1 fixed<12," in printed and "52 cycles" in printed and "verify: test split" in printed
    for stage in ("data", "train", "eval", "quantize", "export", "verify"):
        assert (out / stage / "recipe.yaml").exists() and (out / stage / "metrics.json").exists()
    assert (out / "train" / "curves.png").stat().st_size > 1000
    assert (out / "eval" / "confusion.png").stat().st_size > 1000
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert set(metrics) >= {"accuracy", "per_class", "confusion", "mse"}
    assert metrics["count"] == 20 and sum(map(sum, metrics["confusion"])) + metrics["misses"] == 20
    assert metrics["accuracy"] >= 0.6, "even a 96-image run learns the shapes"
    train = json.loads((out / "train" / "metrics.json").read_text())
    assert train["accuracy"] == metrics["accuracy"], "train and eval agree on the test split"
    resolved = yaml.safe_load((out / "train" / "recipe.yaml").read_text())
    assert resolved["train"]["epochs"] == 400 and resolved["data"]["scenes"]["per_class"] == 24

    # eval --data on a folder of the user's photos, with a corrupt and an empty image among them
    out = smoke_copy("chaincode-small")
    photos = tmp_path / "photos"
    for name in ("circle", "square"):
        (photos / name).mkdir(parents=True)
        for src in sorted((out / "data" / "images" / name).glob("*.jpg"))[:3]:
            (photos / name / src.name).write_bytes(src.read_bytes())
    (photos / "circle" / "broken.jpg").write_bytes(b"\xff\xd8\xff garbage")
    (photos / "square" / "empty.png").write_bytes(b"")
    capsys.readouterr()
    assert main(["eval", RECIPE, *SMALL, "--out", str(out), "--data", str(photos)]) == 0
    printed = capsys.readouterr().out
    assert "broken.jpg: not a readable image" in printed and "empty.png: empty file" in printed
    report = json.loads((out / f"eval{data_suffix(photos)}" / "metrics.json").read_text())
    # the two unreadable files are skipped and counted, not scored as misses
    assert report["preprocessing"]["skipped_unreadable"] == 2 and report["count"] == 6
    assert sum(map(sum, report["confusion"])) + report["misses"] == 6


def test_smoke_recipe_passes_its_gate_and_a_narrow_rom_fails_it(smoke_copy, tmp_path):
    """The CI gate: the whole flow on the small recipe (run once, exit 0, by the smoke_runs
    fixture); verify exits 1 when accuracy falls."""
    smoke, run = smoke_recipe("chaincode"), smoke_copy("chaincode")
    report = json.loads((run / "verify" / "metrics.json").read_text())
    assert {"float_accuracy", "deployed_accuracy", "agreement"} <= set(report)
    assert report["gate"]["passed"] and report["deployed_accuracy"] >= 0.9
    manifest = json.loads((run / "export" / "manifest.json").read_text())
    assert manifest["roms"]["rom1"]["width"] == 384 and manifest["roms"]["rom3"]["depth"] == 256
    listed = {entry["path"] for entry in manifest["files"]}
    assert {"chaincode_mlp_smoke_core.v", "chaincode_mlp_smoke_tb.v", "vectors_in.mem"} <= listed
    coverage = json.loads((run / "export" / "metrics.json").read_text())["coverage"]
    assert coverage["samples"] == 20 and coverage["uncaught"] == [] and coverage["exact_ties"] >= 1
    assert coverage["vectors"] == 20 + coverage["added"] and 0 < coverage["added"] <= 64

    if shutil.which("iverilog") and shutil.which("vvp"):
        code, out, err = toolchain("verify", smoke, "verify.source=rtl", "--out", run)
        assert code == 0, err
        simulated = json.loads((run / "verify" / "metrics.json").read_text())
        assert simulated["rtl"] == {"samples": 40, "mismatches_with_engine": 0, "cycles": 52, "cycles_promised": 52}
        assert simulated["deployed_accuracy"] == report["deployed_accuracy"]
        # an edited Verilog core is refused before it is simulated
        core = run / "export" / "chaincode_mlp_smoke_core.v"
        original = core.read_bytes()
        core.write_bytes(original.replace(b"endmodule", b"endmodule // edited", 1))
        code, out, err = toolchain("verify", smoke, "verify.source=rtl", "--out", run)
        assert code == 2 and "chaincode_mlp_smoke_core.v: its bytes differ from the sha256" in err, err
        core.write_bytes(original)
    # without Icarus Verilog on PATH: one line that says what to install, exit 2
    bare = {"PATH": str(Path(sys.executable).parent), "HOME": str(tmp_path)}
    done = subprocess.run([sys.executable, "-m", "toolchain", "verify", smoke, "verify.source=rtl", "--out",
                           str(run)], capture_output=True, text=True, env=bare)
    assert done.returncode == 2 and "verify.source: rtl needs Icarus Verilog" in done.stderr, done.stderr
    code, out, err = toolchain("verify", smoke, "verify.source=rtl", "export.formats=[coe]", "--out", run)
    assert code == 2 and "mem among export.formats" in err and "Traceback" not in err

    narrow = ["hardware.rom1_bits=2", "hardware.lut_bits=2", "hardware.rom2_bits=2"]
    for command in ("quantize", "export"):
        assert toolchain(command, smoke, *narrow, "--out", run)[0] == 0
    code, out, err = toolchain("verify", smoke, *narrow, "--out", run)
    assert code == 1, out + err
    reasons = [line for line in err.splitlines() if line.startswith(("failed:", "error:"))]
    assert len(reasons) == 1 and reasons[0].startswith("failed: gate: deployed accuracy")
    assert "Traceback" not in err


def test_same_recipe_same_dataset_bytes(tmp_path):
    args = ["data", RECIPE, "data.scenes.per_class=5", "data.scenes.width=160", "data.scenes.height=120"]
    assert main([*args, "--out", str(tmp_path / "a"), "workers=1"]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "workers=2"]) == 0
    a = sorted((tmp_path / "a" / "data" / "images").rglob("*.jpg"))
    assert len(a) == 20
    for path in a:
        assert path.read_bytes() == (tmp_path / "b" / path.relative_to(tmp_path / "a")).read_bytes()


SHIPPED = sorted(Path(__file__).resolve().parent.parent.glob("recipes/*.yaml"))


def test_help_and_validate_load_no_torch_and_no_stages():
    """`--help` and `validate` read recipes only: neither torch nor a family's stages are imported
    (what makes them start in well under the 1.5 s of benchmarks/cli_startup.py's goal)."""
    argvs = [["--help"]] + [["validate", str(path)] for path in SHIPPED]
    script = "\n".join([
        "import sys",
        "from toolchain.cli import main",
        f"for argv in {argvs!r}:",
        "    try:",
        "        assert main(argv) == 0, argv",
        "    except SystemExit as exc:",
        "        assert exc.code == 0, argv",
        "print(sorted(name for name in sys.modules if name.split('.')[0] == 'torch'",
        "             or name.startswith('toolchain.pipelines.') and not name.endswith('_schema')))",
    ])
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert len(SHIPPED) >= 10 and done.stdout.splitlines()[-1] == "[]"


def in_folder(folder, *args):
    """The CLI run in `folder`, as a user runs it from a folder of their own."""
    done = subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)], capture_output=True, text=True,
                          cwd=folder)
    return done.returncode, done.stdout, done.stderr


def test_a_shipped_recipe_runs_by_name_from_any_folder_and_writes_only_there(tmp_path):
    before = {path: path.stat().st_mtime_ns for path in SHIPPED[0].parent.rglob("*")}
    code, out, err = in_folder(tmp_path, "validate", "chaincode-mlp")
    assert code == 0 and out == "ok: chaincode-mlp is a valid chaincode recipe (64 keys)\n", err
    code, out, err = in_folder(tmp_path, "data", "chaincode-mlp-smoke", "data.scenes.per_class=5", "workers=1")
    assert code == 0 and "data: 20 images in 4 classes at exports/chaincode-mlp-smoke/data/images" in out, err
    assert (tmp_path / "exports" / "chaincode-mlp-smoke" / "data" / "stage.json").is_file()
    assert {path: path.stat().st_mtime_ns for path in SHIPPED[0].parent.rglob("*")} == before


def test_a_file_of_that_name_wins_over_a_shipped_recipe(tmp_path):
    (tmp_path / "chaincode-mlp").write_text("task: fruit_sorter\n")
    code, out, err = in_folder(tmp_path, "validate", "chaincode-mlp")
    assert code == 0 and out == "ok: chaincode-mlp is a valid fruit_sorter recipe (54 keys)\n", err


def test_an_unknown_recipe_name_is_one_line_naming_it_and_the_shipped_ones(tmp_path):
    code, out, err = in_folder(tmp_path, "run", "chaincode-mpl")
    names = ", ".join(sorted(path.stem for path in SHIPPED))
    assert code == 2 and err == (f"error: chaincode-mpl: no such recipe file, nor a shipped recipe of that name "
                                 f"(shipped: {names}); did you mean chaincode-mlp?\n")
    assert not any(tmp_path.iterdir())


def test_recipes_lists_every_shipped_recipe_with_its_task_and_description(tmp_path):
    code, out, err = in_folder(tmp_path, "recipes")
    lines = out.splitlines()
    assert code == 0 and lines[0] == (f"{len(SHIPPED)} shipped recipes in {SHIPPED[0].parent} "
                                      f"(run one by name: toolchain run NAME):")
    rows = {line.split()[0]: line.split()[1] for line in lines[1:]}
    tasks = {path.stem: yaml.safe_load(path.read_text()).get("task") for path in SHIPPED}
    assert set(rows) == set(tasks) and all(rows[name] == task for name, task in tasks.items() if task)
    assert "  chaincode-mlp-smoke  chaincode     A small, fast run of the whole chain-code flow (seed 000) and its " \
           "accuracy gate, for CI." in lines
    assert ("  tydet-cpu            detector      TYDET (seed 001) on a 2-core CPU: the CPU recipe's YOLOv3-tiny, "
            "trained with sparsity, channel-pruned by the BN layers, then fine-tuned.") in lines
    assert in_folder(tmp_path, "recipes", "extra")[0] == 2
