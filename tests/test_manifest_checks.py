"""The manifest as the hardware's description: verify holds every stated field to the graph it runs.

A hardware engineer builds from what `manifest.json` states (each ROM's format, bits, exponent,
shape, layout; the arithmetic section; the detector's model.cfg). An edit of any of these,
with the ownership record and the stage record re-written to fit (as a careful editor would),
must be refused by verify, never passed with unchanged figures. The manifest's file entries
stay inside the export folder, and its arrays and blob index are checked before they are read.
"""

import json
import math
import zipfile

import numpy as np
import pytest

from conftest import error_lines as errors, run_cli as cli, smoke_recipe as recipe
from toolchain import artifacts


def rerecord(path) -> None:
    """Make an edit of `path` look like the toolchain's own: its folder's ownership record and the
    stage's record of its outputs hold the new sha256."""
    digest = artifacts.sha256(path)
    record = path.parent / artifacts.RECORD
    saved = json.loads(record.read_text())
    saved["files"][path.name] = digest
    record.write_text(json.dumps(saved))
    stage = path.parent / "stage.json"
    saved = json.loads(stage.read_text())
    if path.name in saved.get("outputs", {}):
        saved["outputs"][path.name] = digest
        stage.write_text(json.dumps(saved))
        record = json.loads((path.parent / artifacts.RECORD).read_text())
        record["files"]["stage.json"] = artifacts.sha256(stage)
        (path.parent / artifacts.RECORD).write_text(json.dumps(record))


def edit_manifest(export, change) -> None:
    manifest = json.loads((export / "manifest.json").read_text())
    change(manifest)
    (export / "manifest.json").write_text(json.dumps(manifest, indent=1))
    rerecord(export / "manifest.json")


def verify(capsys, family, run, *settings):
    return cli(capsys, "verify", recipe(family), *settings, "--out", run)


FIRST_ROM = {"chaincode": "rom1", "fruit": None, "tydet": "layer0.weight"}


def first_rom(manifest, family):
    return FIRST_ROM[family] or next(iter(manifest["roms"]))


@pytest.mark.parametrize("family", ["chaincode", "fruit", "tydet"])
def test_an_unedited_rerecorded_export_still_verifies(smoke_copy, capsys, family):
    """The edits below are refused for what they change, not for the re-recording itself."""
    run = smoke_copy(family)
    edit_manifest(run / "export", lambda m: None)
    code, out, err = verify(capsys, family, run)
    assert code == 0, err


@pytest.mark.parametrize("family", ["chaincode", "fruit", "tydet"])
@pytest.mark.parametrize("field, value", [("exp", 3), ("exp", math.nan), ("bits", 30), ("format", "fixed<8,1>"),
                                          ("shape", [1, 2, 3]), ("depth", 7)])
def test_an_edited_rom_statement_is_refused(smoke_copy, capsys, family, field, value):
    run = smoke_copy(family)
    name = {}

    def change(manifest):
        name["rom"] = first_rom(manifest, family)
        manifest["roms"][name["rom"]][field] = value

    edit_manifest(run / "export", change)
    code, out, err = verify(capsys, family, run)
    assert code == 2 and len(errors(err)) == 1, err
    line = errors(err)[0]
    assert (f"roms.{name['rom']}." in line and "manifest.json" in line) or "the manifest says" in line
    assert "Traceback" not in err


@pytest.mark.parametrize("family", ["chaincode", "tydet"])
def test_an_edited_arithmetic_statement_is_refused(smoke_copy, capsys, family):
    run = smoke_copy(family)

    def change(manifest):
        tensor = next(iter(manifest["arithmetic"]["tensors"]))
        manifest["arithmetic"]["tensors"][tensor]["rounding"] = "floor" if \
            manifest["arithmetic"]["tensors"][tensor]["rounding"] != "floor" else "half_up"

    edit_manifest(run / "export", change)
    code, out, err = verify(capsys, family, run)
    assert code == 2 and len(errors(err)) == 1 and ".rounding says" in errors(err)[0], err


def test_an_edited_detector_cfg_is_refused(smoke_copy, capsys):
    run = smoke_copy("tydet")
    cfg = run / "export" / "model.cfg"
    cfg.write_text(cfg.read_text().replace("ignore_thresh", "ignore_thresh=.5\n#", 1))
    rerecord(cfg)
    edit_manifest(run / "export", lambda m: next(e for e in m["files"] if e["path"] == "model.cfg").update(
        sha256=artifacts.sha256(cfg)))
    code, out, err = verify(capsys, "tydet", run)
    assert code == 2 and errors(err) == [f"error: {cfg}: not the cfg of the model the export was made from (edited "
                                         f"after export?); re-run `toolchain export`"], err


@pytest.mark.parametrize("family", ["chaincode", "fruit", "tydet"])
@pytest.mark.parametrize("entry", ["../../../../etc/passwd", "/etc/passwd", "..", "sub/../manifest.json"])
def test_manifest_file_entries_stay_inside_the_export(smoke_copy, capsys, family, entry):
    run = smoke_copy(family)
    edit_manifest(run / "export", lambda m: m["files"].append({"path": entry, "sha256": "0" * 64, "what": "x"}))
    code, out, err = verify(capsys, family, run)
    assert code == 2 and len(errors(err)) == 1, err
    assert f"file entry {entry!r} is not a file name inside the export folder" in errors(err)[0]


def test_a_rom_file_entry_outside_the_export_is_refused(smoke_copy, capsys):
    run = smoke_copy("chaincode")
    edit_manifest(run / "export", lambda m: m["roms"]["rom1"]["files"].update(coe="../../../etc/passwd"))
    code, out, err = verify(capsys, "chaincode", run)
    assert code == 2 and "'../../../etc/passwd' is not a file name inside the export folder" in err, err


def test_a_linked_rom_file_is_refused(smoke_copy, capsys, tmp_path):
    run = smoke_copy("chaincode")
    outside = tmp_path / "outside.coe"
    outside.write_bytes((run / "export" / "rom1.coe").read_bytes())
    (run / "export" / "rom1.coe").unlink()
    (run / "export" / "rom1.coe").symlink_to(outside)
    code, out, err = verify(capsys, "chaincode", run)
    assert code == 2 and errors(err) == [f"error: {run / 'export' / 'rom1.coe'}: a link; the export's files are "
                                         f"read only as plain files"], err


def test_a_blob_index_claiming_a_terabyte_is_refused_before_reading(smoke_copy, capsys):
    run = smoke_copy("tydet")

    def change(manifest):
        entry = manifest["blob"]["entries"][0]
        entry.update(words=10 ** 12 // entry["word_bytes"], bytes=10 ** 12 // entry["word_bytes"] * entry["word_bytes"])

    edit_manifest(run / "export", change)
    code, out, err = verify(capsys, "tydet", run, "verify.source=bin")
    assert code == 2 and len(errors(err)) == 1 and "truncated?" in errors(err)[0], err


def test_the_manifest_refuses_nan_and_wrong_types_in_rom_counts(smoke_copy, capsys):
    run = smoke_copy("chaincode")
    edit_manifest(run / "export", lambda m: m["roms"]["rom1"].update(width="384"))
    code, out, err = verify(capsys, "chaincode", run)
    assert code == 2 and "roms.rom1.width is '384', not a positive whole number" in err, err


# ---- graph.npz: the quantize stage's words --------------------------------------------------------

def _npz_object_array(path):
    np.savez(path, **{name: np.array([{"a": 1}], dtype=object) for name in ["rom1"]})


@pytest.mark.parametrize("damage", ["object array", "truncated", "huge header", "float words"])
def test_a_damaged_graph_npz_is_one_line(smoke_copy, capsys, damage):
    run = smoke_copy("chaincode")
    npz = run / "quantize" / "graph.npz"
    if damage == "object array":
        with np.load(npz) as saved:
            arrays = {name: saved[name] for name in saved.files}
        arrays["rom1"] = np.array([{"a": 1}] * 3, dtype=object)
        np.savez(npz, **arrays)
    elif damage == "truncated":
        npz.write_bytes(npz.read_bytes()[:300])
    elif damage == "huge header":
        with zipfile.ZipFile(npz) as z:
            members = {name: z.read(name) for name in z.namelist()}
        first = next(iter(members))
        header_end = members[first].index(b"\n") + 1
        header = members[first][:header_end].decode("latin1")
        shape = header[header.index("'shape': (") + 10:header.index(")", header.index("'shape': ("))]
        members[first] = members[first].replace(f"'shape': ({shape})".encode(), b"'shape': (100000000000, 8)", 1)
        with zipfile.ZipFile(npz, "w") as z:
            for name, data in members.items():
                z.writestr(name, data)
    else:
        with np.load(npz) as saved:
            arrays = {name: saved[name].astype(np.float64) + 0.5 for name in saved.files}
        np.savez(npz, **arrays)
    rerecord(npz)
    code, out, err = cli(capsys, "export", recipe("chaincode"), "--out", run)
    assert code == 2 and len(errors(err)) == 1 and "graph.npz" in errors(err)[0], err
    assert "Traceback" not in err
