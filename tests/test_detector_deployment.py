"""The detector through the shared deployment stages: quantize, export, verify and the gate.

What this proves, on the TYDET smoke recipe (data, train, prune, eval, quantize, export,
verify in one `toolchain run`): the files the accelerator loads rebuild the same graph
word for word from each source (weights.bin, the C header, the memory images), the weights
sit in the tile order the manifest states, the test vectors are what the engine computes
from the exported files, verify reports both models' mAP, the saturations and an SQNR row
per computing layer, a damaged file is refused naming file and byte, and the gate exits 1.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from toolchain.cli import main
from toolchain.export import hardware_files, memory_files
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import rom_layout
from toolchain.provenance import data_suffix
from conftest import run_fixtures, smoke_recipe

SMOKE = str(smoke_recipe("tydet"))


run_folder, run_copy = run_fixtures("tydet")


def read_json(path: Path) -> dict:
    return json.loads(path.read_text())


def test_run_deploys_the_pruned_model_and_verify_reports_it(run_folder):
    report = read_json(run_folder / "verify" / "metrics.json")
    assert report["gate"]["passed"] and report["source"] == "bin"
    for key in ("map50", "map50_95"):
        assert report["difference"][key] == pytest.approx(report["deployed"][key] - report["float"][key])
    graph = IntegerGraph.load(run_folder / "quantize")
    computing = [row["tensor"] for row in graph.meta["layers"] if row["op"]]
    assert [row["tensor"] for row in report["sqnr"]] == computing
    assert report["saturated_total"] == sum(report["saturated"].values())
    assert (run_folder / "verify" / "profile.png").read_bytes()[:4] == b"\x89PNG"
    # the pruned model, not the trained one: the first conv has the pruned channel count
    pruned = read_json(run_folder / "prune" / "metrics.json")["channels"]
    assert graph.params["layer0.weight"].words.shape[0] == pruned["0"]["after"]
    assert len(graph.outputs) == 1, "the smoke recipe drops one of the two heads"


def test_every_source_rebuilds_the_quantized_graph_word_for_word(run_folder):
    """The exported graph is quantize's, with the accelerator's statement (export.hls) added to its meta."""
    graph = IntegerGraph.load(run_folder / "quantize")
    for source in ("bin", "c"):
        rebuilt = hardware_files.read(run_folder / "export", source)
        stated = rebuilt.describe()
        assert set(stated["meta"]) - set(graph.describe()["meta"]) == {"accelerator"}
        del stated["meta"]["accelerator"]
        assert stated == graph.describe()
        for name, param in graph.params.items():
            assert np.array_equal(rebuilt.params[name].words, param.words), (source, name)


def test_weights_are_stored_in_tiles_of_tcout_by_tcin(run_folder):
    graph = IntegerGraph.load(run_folder / "quantize")
    manifest = read_json(run_folder / "export" / "manifest.json")
    rom = manifest["roms"]["layer0.weight"]
    words = graph.params["layer0.weight"].words
    assert rom["layout"] == "tiles" and rom["tiles"] == [8, 8]
    assert rom["depth"] == rom_layout.tiled_length(words.shape, 8, 8) == 8 * 8 * 9   # 3 input channels padded to 8
    stored = memory_files.read(run_folder / "export" / "layer0.weight.mem", "mem", rom["width"], rom["depth"])
    fmt = graph.params["layer0.weight"].format
    assert fmt.from_unsigned(np.asarray(stored)).tolist() == rom_layout.tile_words(words, 8, 8).tolist()
    # tile (0, 0) starts with output channel 0, input channel 0's 3 x 3 kernel, row by row
    assert fmt.from_unsigned(np.asarray(stored[:9])).tolist() == words[0, 0].reshape(-1).tolist()
    entry = next(e for e in manifest["blob"]["entries"] if e["name"] == "layer0.weight")
    assert entry["words"] == rom["depth"] and entry["word_bytes"] == 1 and entry["offset"] % 16 == 0
    big = [name for name, r in manifest["roms"].items() if r["depth"] * r["width"] > 589_824]
    assert all("mem" not in manifest["roms"][name]["files"] for name in big)


def test_the_test_vectors_are_what_the_exported_files_compute(run_folder):
    graph = hardware_files.read(run_folder / "export", "bin")
    shape = graph.tensors["image"].shape
    count = 2
    image = memory_files.read(run_folder / "export" / "vectors_in.mem", "mem", 8, count * int(np.prod(shape)))
    images = np.asarray(image, np.int64).reshape(count, *shape)
    result = engine.run(graph, {"image": images}, keep=graph.outputs)
    for name in graph.outputs:
        fmt, head = graph.tensors[name].format, graph.tensors[name].shape
        expected = memory_files.read(run_folder / "export" / f"vectors_{name}.mem", "mem", fmt.bits,
                                     count * int(np.prod(head)))
        assert fmt.to_unsigned(result.words(name)).reshape(-1).tolist() == expected


def test_verify_from_the_c_header_and_on_another_folder(run_copy):
    assert main(["verify", SMOKE, "verify.source=c", "--out", str(run_copy)]) == 0
    from_c = read_json(run_copy / "verify" / "metrics.json")
    assert main(["verify", SMOKE, "--out", str(run_copy)]) == 0
    from_bin = read_json(run_copy / "verify" / "metrics.json")
    assert from_c["deployed"] == from_bin["deployed"] and from_c["source"] == "c"
    dataset = run_copy / "data" / "dataset"
    assert main(["verify", SMOKE, "--data", str(dataset), "--out", str(run_copy)]) == 0
    other = read_json(run_copy / f"verify{data_suffix(dataset)}" / "metrics.json")
    assert other["data"].endswith("(test)") and other["images"] == from_bin["images"]


@pytest.fixture()
def damaged(run_copy):
    blob = run_copy / "export" / "weights.bin"
    return blob, blob.read_bytes()


def test_a_damaged_blob_is_refused_naming_file_and_byte(run_copy, damaged, capsys):
    blob, kept = damaged
    entry = next(e for e in read_json(run_copy / "export" / "manifest.json")["blob"]["entries"]
                 if e["name"] == "layer2.weight")
    edited = bytearray(kept)
    edited[entry["offset"] + 5] ^= 0x40
    blob.write_bytes(bytes(edited))
    assert main(["verify", SMOKE, "--out", str(run_copy)]) == 2
    start, end = entry["offset"], entry["offset"] + entry["bytes"] - 1
    assert f"weights.bin: bytes {start}..{end} (parameter layer2.weight) differ" in capsys.readouterr().err
    blob.write_bytes(kept[:entry["offset"] + 3])
    assert main(["verify", SMOKE, "--out", str(run_copy)]) == 2
    err = capsys.readouterr().err
    assert f"weights.bin: ends at byte {entry['offset'] + 3}, parameter layer2.weight needs bytes" in err
    assert "Traceback" not in err


def test_the_deployed_gate_fails_with_exit_1(run_copy, capsys):
    code = main(["verify", SMOKE, "gate.min_deployed=0.99", "--out", str(run_copy)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and err[-1].startswith("failed: gate: deployed mAP@0.5") and "gate.min_deployed 0.99" in err[-1]
    code = main(["verify", SMOKE, "gate.metric=map50_95", "gate.min_deployed=0.99", "--out", str(run_copy)])
    assert code == 1 and "deployed mAP@[.5:.95]" in capsys.readouterr().err


def test_recipe_mistakes_in_the_deployment_keys_exit_2(run_folder, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(run_folder, out)
    assert main(["quantize", SMOKE, "quantize.layers.layer99.weight_bits=4", "--out", str(out)]) == 2
    assert "quantize.layers.layer99: the model has no such layer" in capsys.readouterr().err
    assert main(["verify", SMOKE, "export.formats=[mem]", "--out", str(out)]) == 2
    assert "verify.source" in capsys.readouterr().err
    # a different word length than the export was made with: verify refuses the stale files
    assert main(["verify", SMOKE, "quantize.default.weight_bits=6", "--out", str(out)]) == 2
    assert "quantize.default.weight_bits" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
def test_the_first_layer_computed_from_the_c_header_alone(run_folder, tmp_path):
    """The HLS / processor side: tests/c/conv_from_header.c reads only the header's arrays and
    constants and computes layer 0 (conv + leaky) of a test image as the engine does."""
    import subprocess

    header = next((run_folder / "export").glob("*_accelerator.h"))
    shutil.copy(header, tmp_path / "accelerator.h")
    program = tmp_path / "conv"
    source = Path(__file__).parent / "c" / "conv_from_header.c"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{tmp_path}", str(source),
                    "-o", str(program)], check=True)
    graph = hardware_files.read(run_folder / "export", "bin")
    c, h, w = graph.tensors["image"].shape
    image = np.asarray(memory_files.read(run_folder / "export" / "vectors_in.mem", "mem", 8, 2 * c * h * w),
                       np.int64)[:c * h * w].reshape(1, c, h, w)
    text = f"{h} {w}\n" + " ".join(map(str, image.reshape(-1).tolist())) + "\n"
    done = subprocess.run([str(program)], input=text, capture_output=True, text=True, check=True)
    expected = engine.run(graph, {"image": image}, keep=["layer0"]).words("layer0").reshape(-1)
    assert [int(v) for v in done.stdout.split()] == expected.tolist()
    assert len(set(expected.tolist())) > 10


@pytest.mark.parametrize("fused", [False, True])
def test_the_winograd_accelerator_deploys_the_same_words(run_folder, tmp_path, fused):
    """quantize.default.conv=winograd: the 3x3 layers' graph ops become F(2x2, 3x3) with their
    word lengths in the manifest (and with pool=fused, each conv + 2x2 pool one op); verify
    rebuilds that graph from the files and finds the direct graph's mAP, and the test
    vectors are byte for byte the direct ones."""
    out = tmp_path / "winograd"
    shutil.copytree(run_folder, out)
    keys = ["quantize.default.conv=winograd"] + (["quantize.default.pool=fused"] if fused else [])
    for command in ("quantize", "export", "verify"):
        assert main([command, SMOKE, *keys, "--out", str(out)]) == 0, command
    manifest = read_json(out / "export" / "manifest.json")
    ops = manifest["arithmetic"]["ops"]
    if fused:
        pools = [op for op in ops if op["op"] == "conv_pool"]
        assert pools and pools[0]["name"] == "layer0.conv_pool" and pools[0]["parts"][2]["op"] == "maxpool"
        ops = [part for op in ops for part in (op["parts"] if op["op"] == "conv_pool" else [op])]
    forms = {op["name"].replace("_pool.conv", ""): op.get("algorithm", "direct") for op in ops if op["op"] == "conv2d"}
    assert forms["layer0.conv"] == "winograd" and "direct" in forms.values()
    layer0 = next(op for op in ops if op["name"].replace("_pool.conv", "") == "layer0.conv")
    assert layer0["winograd"]["u_bits"] == 12 and layer0["winograd"]["G'"][0] == [2, 0, 0]
    # the deployed form's words: U' (4 x 4 per kernel, 12 bits) in tile order, in the blob and block RAM images
    rom = manifest["roms"]["layer0.winograd"]
    assert (rom["bits"], rom["layout"], rom["shape"][2:]) == (12, "tiles", [4, 4])
    assert {"bin", "mem", "c"} <= set(rom["files"])
    rebuilt = hardware_files.read(out / "export", "bin")
    from toolchain.fixedpoint import winograd
    assert np.array_equal(rebuilt.params["layer0.winograd"].words,
                          winograd.transform_weights(rebuilt.params["layer0.weight"].words))
    direct = read_json(run_folder / "verify" / "metrics.json")["deployed"]
    assert read_json(out / "verify" / "metrics.json")["deployed"] == direct
    for vectors in (run_folder / "export").glob("vectors_*.mem"):
        assert (out / "export" / vectors.name).read_bytes() == vectors.read_bytes(), vectors.name


def test_winograd_equals_direct_on_every_layer_of_the_trained_model(run_folder):
    """The trained (and pruned) smoke model, quantized twice: every conv's accumulator words
    on the test images are the same in F(2x2, 3x3) as direct."""
    from toolchain import recipe as recipes
    from toolchain.hw import darknet_accelerator
    from toolchain.pipelines import SCHEMAS
    from toolchain.pipelines.detector_deployment import calibration_words, quantized_graph
    from toolchain.pipelines.detector_folder import evaluation_set, images_of, load_model

    recipe = recipes.load(SMOKE, [], SCHEMAS)
    model, names = load_model(recipe, run_folder)
    calibration = calibration_words(recipe, run_folder, model)
    direct, _ = quantized_graph(model, names, calibration, recipe.quantize)
    fast, _ = quantized_graph(model, names, calibration,
                              recipes.load(SMOKE, ["quantize.default.conv=winograd"], SCHEMAS).quantize)
    samples = evaluation_set(recipe, run_folder, names, None)[0]
    words = darknet_accelerator.image_words(images_of(recipe, samples, model), range(len(samples)))
    convs = [op.output for op in fast.ops if op.kind == "conv2d"]
    assert sum(op.attrs.get("algorithm") == "winograd" for op in fast.ops) >= 5
    a, b = engine.run(direct, {"image": words}, keep=convs), engine.run(fast, {"image": words}, keep=convs)
    for name in convs:
        assert np.array_equal(a.words(name), b.words(name)), name
