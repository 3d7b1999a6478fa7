"""Links and foreign files: nothing is written through a link, read from outside its folder, or echoed.

A planted link at `<out>/.toolchain.lock` or `<out>/<stage>` must not let a command write (or
empty) a file outside the run folder; a recipe's `model.cfg` naming a file that is not a cfg is
refused before it is opened (its lines never appear in a message); a fruit scene's labels.json
or image that is a link out of its scene folder is not followed; a file name holding a newline
or an escape code is printed escaped, so it cannot forge a line of its own.
"""

import os
import shutil

import pytest

from conftest import copy_scenes, error_lines as errors, run_cli as cli, smoke_recipe
from toolchain.errors import UserError
from toolchain.messages import line, quote
from toolchain.models.darknet_cfg import read_cfg

CHAINCODE = smoke_recipe("chaincode")
FRUIT = smoke_recipe("fruit")
TYDET = smoke_recipe("tydet")


# ---- 1. links in the run folder ---------------------------------------------------------------------

@pytest.mark.parametrize("command", ["data", "validate-fails"])
def test_a_linked_lock_never_empties_its_target(tmp_path, capsys, command):
    precious = tmp_path / "precious.txt"
    precious.write_text("a user's file\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / ".toolchain.lock").symlink_to(precious)
    settings = [] if command == "data" else ["train.epochs=-1"]
    code, _, err = cli(capsys, "data", CHAINCODE, *settings, "--out", out)
    assert precious.read_text() == "a user's file\n"
    if command == "data":
        assert code == 2 and errors(err) == [f"error: {out / '.toolchain.lock'}: not the toolchain's lock file (a "
                                             f"link); refusing to open it: remove it, or choose another --out"]


def test_a_hard_linked_or_folder_lock_is_refused(tmp_path, capsys):
    precious = tmp_path / "precious.txt"
    precious.write_text("a user's file\n")
    out = tmp_path / "out"
    out.mkdir()
    os.link(precious, out / ".toolchain.lock")
    code, _, err = cli(capsys, "data", CHAINCODE, "--out", out)
    assert code == 2 and "not the toolchain's lock file" in errors(err)[0]
    assert precious.read_text() == "a user's file\n"
    (out / ".toolchain.lock").unlink()
    (out / ".toolchain.lock").mkdir()
    code, _, err = cli(capsys, "data", CHAINCODE, "--out", out)
    assert code == 2 and "(a folder)" in errors(err)[0]


def test_a_linked_stage_folder_is_refused_and_nothing_is_written_through_it(smoke_copy, tmp_path, capsys):
    run = smoke_copy("chaincode")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.rmtree(run / "eval")
    (run / "eval").symlink_to(elsewhere)
    code, _, err = cli(capsys, "eval", CHAINCODE, "--out", run)
    assert code == 2 and errors(err) == [f"error: {run / 'eval'}: a link inside the run folder {run}; the toolchain "
                                         f"does not write through links: remove it, or choose another --out"]
    assert list(elsewhere.iterdir()) == []


def test_a_run_folder_that_is_itself_a_link_is_the_users_choice(smoke_copy, tmp_path, capsys):
    run = smoke_copy("chaincode")
    (tmp_path / "alias").symlink_to(run)
    code, _, err = cli(capsys, "eval", CHAINCODE, "--out", tmp_path / "alias")
    assert code == 0, err


# ---- 2. foreign files read or echoed ----------------------------------------------------------------

@pytest.mark.parametrize("key, value", [("model.cfg", "/etc/shadow"), ("model.cfg", "secret.txt"),
                                        ("model.weights", "/dev/zero")])
def test_a_model_file_that_is_not_a_darknet_file_is_refused_at_validate(tmp_path, capsys, key, value):
    secret = tmp_path / "secret.txt"
    secret.write_text("secretlinehere\n")
    recipe = tmp_path / "r.yaml"
    recipe.write_text(f"base: {TYDET}\n")
    code, _, err = cli(capsys, "validate", recipe, f"{key}={value}")
    assert code == 2 and "secretlinehere" not in err
    assert len(errors(err)) == 1 and errors(err)[0].startswith(f"error: override '{key}={value}': {key}: {value!r} "
                                                               f"does not name a Darknet")


def test_a_cfg_line_is_quoted_in_short(tmp_path):
    cfg = tmp_path / "long.cfg"
    cfg.write_text("x" * 5000 + "\n[net]\n")
    with pytest.raises(UserError) as caught:
        read_cfg(cfg)
    assert str(caught.value) == f"{cfg}:1: option {quote('x' * 5000)} comes before any [section]"
    assert len(str(caught.value)) < 120 + len(str(cfg))


@pytest.mark.parametrize("linked", ["labels.json", "frame.jpg"])
def test_a_scene_file_linked_out_of_its_folder_is_not_followed(smoke_copy, tmp_path, capsys, linked):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes")
    outside = tmp_path / f"outside-{linked}"
    shutil.move(scenes / "000000" / linked, outside)
    (scenes / "000000" / linked).symlink_to(outside)
    code, out, err = cli(capsys, "eval", FRUIT, "--out", run, "--data", scenes)
    assert code == 0, err
    assert f"skipped {scenes / '000000'}: {linked} is a link out of the scene folder; refusing to follow it" in out
    assert "2 readable" not in out and ", 1 scenes skipped" in out.splitlines()[-1]


# ---- 3. names printed escaped ---------------------------------------------------------------------

def test_a_file_name_with_a_newline_cannot_forge_a_line(smoke_copy, tmp_path, capsys):
    run = smoke_copy("fruit")
    scenes = copy_scenes(run, tmp_path / "scenes")
    forged = "x\ngate passed\x1b[2K"
    (scenes / "000001" / "labels.json").rename(scenes / "000001" / "labels.bak")
    (scenes / "000001").rename(scenes / forged)
    (scenes / forged / "labels.bak").rename(scenes / forged / "labels.json")
    (scenes / forged / "labels.json").write_text("{")
    code, out, err = cli(capsys, "eval", FRUIT, "--out", run, "--data", scenes)
    assert code == 0, err
    assert "gate passed" not in [text.strip() for text in out.splitlines()]
    assert "\x1b" not in out and "x\\ngate passed\\x1b[2K" in out


def test_line_escapes_what_is_not_printable():
    assert line("a\nb\rc\x1b[31md\te") == "a\\nb\\rc\\x1b[31md\\te"
    assert line("café ok") == "café ok"
    assert quote("k" * 100) == repr("k" * 60) + "..." and quote("short") == "'short'"
