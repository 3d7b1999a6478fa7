"""The detector's HLS C++ accelerator, run in C simulation on the smoke exports.

The export holds the source (`hls_accelerator.cpp`, put together from each op's C++ form in
`fixedpoint/ops/`), the layer table (`hls_layers.h`), a test bench, a Makefile and a
CMakeLists.txt. Built with g++ and with clang++ (-std=c++14 -Wall -Wextra -Werror, no HLS
headers) it must reproduce every word of the heads on the test images and every word of every
layer vector, on the direct and on the Winograd + fused smoke exports, and on YOLOv3-tiny's
(route and upsample). Its loop trips are the cost table's clocks. Mutants of the source (each a
plausible misreading of the contract) and of weights.bin are caught by the layer vectors, and
one the report proves equivalent passes; the readings the vectors catch are checked again
through the engine (an independent implementation of each rounding).
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import error_lines, run_cli, run_fixtures, smoke_recipe
from toolchain.export import accelerator_mutants, hardware_files, hls_source, layer_vectors, memory_files
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import ROUNDINGS, Fixed
from toolchain.fixedpoint.ops import literal

run_folder, run_copy = run_fixtures("tydet")
COMPILERS = [c for c in ("g++", "clang++") if shutil.which(c)]
VARIANTS = ("tydet", "tydet-winograd-fused", "yolov3-tiny")
FUSED = ["quantize.default.conv=winograd", "quantize.default.pool=fused"]


@pytest.fixture(scope="module")
def exports(smoke_runs, tmp_path_factory):
    """Export folders, copied out of the shared runs: TYDET direct, TYDET Winograd + fused, YOLOv3-tiny."""
    from toolchain.cli import main
    base = tmp_path_factory.mktemp("hls")
    found = {}
    for name in ("tydet", "yolov3-tiny"):
        shutil.copytree(smoke_runs(name) / "export", base / name)
        found[name] = base / name
    run = base / "tydet-winograd-run"
    shutil.copytree(smoke_runs("tydet"), run)
    for command in ("quantize", "export"):
        assert main([command, str(smoke_recipe("tydet")), *FUSED, "--out", str(run)]) == 0, command
    found["tydet-winograd-fused"] = run / "export"
    return found


def built(export: Path, folder: Path, compiler: str = "g++", edits=()) -> Path:
    """A copy of the export, its source edited (file, old, new), built with `make CXX=compiler`."""
    shutil.copytree(export, folder)
    for file, old, new in edits:
        text = (folder / file).read_text()
        assert old in text, (file, old)
        (folder / file).write_text(text.replace(old, new, 1))
    done = subprocess.run(["make", "-s", f"CXX={compiler}"], cwd=folder, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return folder


def bench(folder: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run(["./hls_testbench", *args], cwd=folder, capture_output=True, text=True, timeout=600)


def metrics(export: Path) -> dict:
    return json.loads((export / "metrics.json").read_text())


@pytest.mark.skipif(not COMPILERS, reason="no C++ compiler")
@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_c_simulation_reproduces_every_exported_word(exports, tmp_path, variant, compiler):
    folder = built(exports[variant], tmp_path / "sim", compiler)
    graph = hardware_files.read(exports[variant], "bin")
    head_words = sum(int(np.prod(graph.tensors[h].shape)) for h in graph.outputs)
    done = bench(folder, "network")
    assert done.returncode == 0, done.stdout
    assert f"network: 2 images, {2 * head_words} head words compared, 0 mismatches" in done.stdout
    done = bench(folder, "layers")
    assert done.returncode == 0, done.stdout
    cases = metrics(exports[variant])["layer_vectors"]["cases"]
    assert re.search(rf"layers: {cases} cases, \d+ words compared, 0 mismatches", done.stdout), done.stdout


@pytest.mark.skipif(shutil.which("cmake") is None or not COMPILERS, reason="no cmake")
def test_cmake_builds_the_test_bench_and_ctest_passes(exports, tmp_path):
    folder = tmp_path / "cmake"
    shutil.copytree(exports["tydet-winograd-fused"], folder)
    for command in (["cmake", "-S", ".", "-B", "build"], ["cmake", "--build", "build"]):
        done = subprocess.run(command, cwd=folder, capture_output=True, text=True)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    done = subprocess.run(["ctest", "--output-on-failure"], cwd=folder / "build", capture_output=True, text=True)
    assert done.returncode == 0 and "100% tests passed" in done.stdout, done.stdout


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_loop_trips_are_the_cost_tables_clocks(exports, tmp_path, variant):
    """The product array's clocks counted in the source, layer by layer, equal the export's cost
    table (a Winograd layer's 16 per 2x2 tile, a fused layer's on its full-size map)."""
    folder = built(exports[variant], tmp_path / "sim")
    done = bench(folder, "trips")
    assert done.returncode == 0, done.stderr
    trips = {name: int(count) for name, count in re.findall(r"^trips (\S+) (\d+)$", done.stdout, re.M)}
    rows = {row["op"]: row for row in metrics(exports[variant])["cost"]["layers"]}
    graph = hardware_files.read(exports[variant], "bin")
    assert list(trips) == [layer.name for layer in hls_source.layers(graph)]
    for name, count in trips.items():
        assert count == rows[name].get("compute_cycles", 0), name
    assert sum(trips.values()) == sum(row.get("compute_cycles", 0) for row in rows.values()) > 0


def _mutants(variant: str) -> dict:
    """Source edits a builder might make, each a misreading of one rule of the contract."""
    source = "hls_accelerator.cpp"
    found = {
        "ties away from zero for half_up": (source, "        return floor + (rest >= half ? 1 : 0);",
                                            "        return floor + ((rest > half || (rest == half && x >= 0)) ? 1 : 0);"),
        "half_even for half_up": (source, "        return floor + (rest >= half ? 1 : 0);",
                                  "        return floor + ((rest > half || (rest == half && (floor & 1) != 0)) ? 1 : 0);"),
        "wrap for saturate": (source, "    if (overflow == OVERFLOW_SATURATE)", "    if (overflow != OVERFLOW_SATURATE)"),
        "a weight block read [ci][co]": (source, "first + ((a * TCIN + b) * taps + ky) * taps + kx",
                                         "first + ((b * TCOUT + a) * taps + ky) * taps + kx"),
        "kernels read transposed": (source, "first + ((a * TCIN + b) * taps + ky) * taps + kx",
                                    "first + ((a * TCIN + b) * taps + kx) * taps + ky"),
        "the bias aligned by a floor": (source, "preload[a] = requantize_word(bias, L.bias_shift, L.bias_rounding,",
                                        "preload[a] = requantize_word(bias, L.bias_shift, ROUNDING_FLOOR,"),
        "the leaky's slope rounded first": (source, "x * L.leaky_multiplier;",
                                            "shift_round(x * L.leaky_multiplier, L.leaky_shift, L.out_rounding) * "
                                            "((word64_t)1 << L.leaky_shift);"),
    }
    if variant != "tydet-winograd-fused":       # its pools' windows never reach their padding
        found["a max-pool's padding read as a zero word"] = (
            source, "                            continue;\n                        const word64_t v = fmaps",
            "                            { if (!found || 0 > best) best = 0; found = 1; continue; }\n"
            "                        const word64_t v = fmaps")
    if variant == "tydet-winograd-fused":
        found["U' kept in 8 bits"] = (source, "w = fit(w, L.u_bits, 1, L.acc_overflow);",
                                      "w = fit(w, 8, 1, L.acc_overflow);")
    if variant == "yolov3-tiny":
        found["a route's alignment by a floor"] = (
            source, "v = requantize_word(v, L.route_shift[k], L.out_rounding,",
            "v = requantize_word(v, L.route_shift[k], ROUNDING_FLOOR,")
    return found


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_source_mutant_is_caught_by_the_layer_vectors(exports, tmp_path, variant):
    """Each misreading compiles and runs, and the layer vectors name its first wrong word (layer,
    channel, y, x)."""
    for number, (name, edit) in enumerate(_mutants(variant).items()):
        folder = built(exports[variant], tmp_path / f"mutant{number}", edits=[edit])
        done = bench(folder, "layers")
        assert done.returncode == 1, f"{name}: not caught\n{done.stdout}"
        assert re.search(r"MISMATCH layer vector layer layer\d+\S* channel \d+ y \d+ x \d+: got -?\d+, expected -?\d+",
                         done.stdout), done.stdout


def test_a_mutant_the_report_proves_equivalent_passes(exports, tmp_path):
    """The leaky's slope floored to x's exponent before the requantize is two roundings, but a
    floor then half_up is one half_up: the report lists it as equivalent, and it passes."""
    export = exports["tydet"]
    edit = ("hls_accelerator.cpp", "x * L.leaky_multiplier;",
            "shift_round(x * L.leaky_multiplier, L.leaky_shift, ROUNDING_FLOOR) * ((word64_t)1 << L.leaky_shift);")
    folder = built(export, tmp_path / "equivalent", edits=[edit])
    assert bench(folder, "layers").returncode == 0 and bench(folder, "network").returncode == 0
    sites = [s for entry in metrics(export)["layer_vectors"]["layers"].values() for s in entry["sites"]
             if s["site"] == "leaky_order"]
    assert sites and all("slope_floored_first" in s["equivalent"] for s in sites)


def test_a_weight_word_one_lsb_off_is_caught(exports, tmp_path):
    """A word of weights.bin one more or one less, in a layer whose words the report says are all
    pinned, makes the layer vectors fail at that layer."""
    export = exports["tydet"]
    report = metrics(export)["layer_vectors"]["layers"]
    layer = next(name for name, entry in report.items() if entry.get("weights", {}).get("both") ==
                 entry.get("weights", {}).get("words", -1) and entry["weights"]["words"] > 100)
    param = report[layer]["weights"]["param"]
    entry = next(e for e in json.loads((export / "manifest.json").read_text())["blob"]["entries"] if e["name"] == param)
    rng = np.random.default_rng(5)
    stream = np.frombuffer((export / "weights.bin").read_bytes()[entry["offset"]:entry["offset"] + entry["bytes"]],
                           np.int8)
    for delta in (1, -1):
        word = int(rng.choice(np.flatnonzero((stream < 127) & (stream > -128) & (stream != 0))))
        folder = built(export, tmp_path / f"weight{delta}")
        blob = bytearray((folder / "weights.bin").read_bytes())
        blob[entry["offset"] + word] = (blob[entry["offset"] + word] + delta) % 256
        (folder / "weights.bin").write_bytes(bytes(blob))
        done = bench(folder, "layers")
        assert done.returncode == 1 and f"layer {layer} " in done.stdout, (delta, done.stdout)


@pytest.mark.parametrize("variant", VARIANTS)
def test_exactly_one_reading_reproduces_the_vectors(exports, variant):
    summary = metrics(exports[variant])["layer_vectors"]["summary"]
    assert summary["readings_left"] == 0 and summary["readings_reproducing"] == 1
    assert summary["readings_caught"] > 50 and summary["saturation_sides_left"] == 0
    report = metrics(exports[variant])["layer_vectors"]["layers"]
    rounding_sites = [s for entry in report.values() for s in entry["sites"] if s["site"] == "out_rounding"]
    # ties of both signs: half_away (a negative tie) and half_toward_zero (a positive tie) are told apart
    # wherever the sum bound lets them differ
    for site in rounding_sites:
        for reading in ("half_away", "half_toward_zero", "half_even", "floor"):
            assert reading in site["caught"] or reading in site["equivalent"]
    assert any("half_away" in s["caught"] for s in rounding_sites)


def _cases(export: Path, graph) -> list[tuple[int, list, np.ndarray]]:
    """hls_layer_vectors.mem read back: (layer index, input maps, output map)."""
    rows = hls_source.layers(graph)
    path = export / "hls_layer_vectors.mem"
    bits = int(re.search(r"#define FMAP_BITS (\d+)", (export / "hls_layers.h").read_text()).group(1))
    depth = int(re.search(r"hls_layer_vectors, (\d+) x", path.read_text().splitlines()[0]).group(1))
    words = Fixed(bits, 0).from_unsigned(memory_files.read(path, "mem", bits, depth))
    cases, at = [], 0
    while at < words.size:
        index, in_h, in_w, out_h, out_w = (int(v) for v in words[at:at + 5])
        at += 7
        inputs = []
        for name in rows[index].inputs:
            count = int(graph.tensors[name].shape[0]) * in_h * in_w
            inputs.append(words[at:at + count].reshape(1, -1, in_h, in_w))
            at += count
        count = int(graph.tensors[rows[index].output].shape[0]) * out_h * out_w
        cases.append((index, inputs, words[at:at + count].reshape(1, -1, out_h, out_w)))
        at += count
    return cases


@pytest.mark.parametrize("variant", ("tydet", "yolov3-tiny"))
def test_the_caught_readings_differ_through_the_engine(exports, variant):
    """Every output rounding and overflow the report says the vectors catch, made in the graph and
    run by the bit-true engine on the vector file's inputs, gives another word somewhere; the
    stated graph gives the file's words exactly."""
    export = exports[variant]
    graph = hardware_files.read(export, "bin")
    rows = hls_source.layers(graph)
    cases = _cases(export, graph)
    report = metrics(export)["layer_vectors"]["layers"]
    checked = 0
    for index, layer in enumerate(rows):
        mine = [(inputs, output) for i, inputs, output in cases if i == index]
        assert mine, layer.name
        sub = hls_source.layer_graph(graph, layer)
        for inputs, output in mine:
            run = engine.run(sub, dict(zip(layer.inputs, inputs)), keep=[layer.output])
            assert np.array_equal(run.words(layer.output), output), layer.name
        if layer.role != "conv":
            continue
        for site in report[layer.name]["sites"]:
            if site["site"] not in ("out_rounding", "out_overflow"):
                continue
            for reading in site["caught"]:
                if reading not in ROUNDINGS and site["site"] == "out_rounding":
                    continue         # the engine has the four roundings of fixedpoint.format
                changed = hls_source.layer_graph(graph, layer)
                fmt = changed.tensors[layer.output].format
                key = "rounding" if site["site"] == "out_rounding" else "overflow"
                changed.tensors[layer.output] = type(changed.tensors[layer.output])(fmt.with_(**{key: reading}),
                                                                                     changed.tensors[layer.output].shape)
                differs = any(not np.array_equal(engine.run(changed, dict(zip(layer.inputs, inputs)),
                                                            keep=[layer.output]).words(layer.output), output)
                              for inputs, output in mine)
                assert differs, (layer.name, site["site"], reading)
                checked += 1
    assert checked > 10


def test_pixel_tiles_change_no_word(run_folder, run_copy, tmp_path):
    """Tiles of 4 x 6 (partial tiles at every edge) run the same words; the vectors are the same file."""
    from toolchain.cli import main
    assert main(["export", str(smoke_recipe("tydet")), "export.hls.pixel_tiles=[4,6]", "--out", str(run_copy)]) == 0
    assert "#define TILE_ROWS 4" in (run_copy / "export" / "hls_layers.h").read_text()
    assert (run_copy / "export" / "hls_layer_vectors.mem").read_bytes() == \
        (run_folder / "export" / "hls_layer_vectors.mem").read_bytes()
    folder = built(run_copy / "export", tmp_path / "sim")
    for mode in ("network", "layers"):
        done = bench(folder, mode)
        assert done.returncode == 0 and " 0 mismatches" in done.stdout, done.stdout


def test_the_contract_states_tiles_transformed_weights_fused_tensors_and_preloads(exports):
    export = exports["tydet-winograd-fused"]
    manifest = json.loads((export / "manifest.json").read_text())
    accelerator = manifest["arithmetic"]["accelerator"]
    assert accelerator["weight_tiles"] == [8, 8] and accelerator["weight_order"].startswith("[to][ti][co][ci][ky][kx]")
    first = accelerator["layers"][0]
    assert first == {"name": "layer0.conv_pool", "kind": "conv", "ops": ["layer0.conv_pool"], "inputs": ["image"],
                     "output": "layer1", "algorithm": "winograd", "fused_pool": True,
                     "weight_stream": "layer0.winograd", "bias": "layer0.bias"}
    fused = next(op for op in manifest["arithmetic"]["ops"] if op["name"] == "layer0.conv_pool")
    assert set(fused["internal"]) == {"layer0.conv_pool.acc", "layer0.conv_pool.act"}
    assert fused["parts"][0]["preload"]["bits"] == fused["internal"]["layer0.conv_pool.acc"]["bits"]
    header = (export / "tydet_smoke_accelerator.h").read_text()
    for define in ("#define WEIGHT_TILE_COUT 8", "#define PIXEL_TILE_ROWS 26", "#define LAYER0_CONV_POOL_ACC_BITS 32",
                   "#define OP_LAYER0_CONV_POOL_CONV_PRELOAD_BITS 32", "#define OP_LAYER0_CONV_POOL_CONV_WINOGRAD 1",
                   "#define OP_LAYER0_CONV_POOL_CONV_PRELOAD_ROUNDING 1", "#define OP_LAYER0_CONV_POOL_CONV_ACC_OVERFLOW 0"):
        assert define in header, define
    assert "U' = parameter layer0.winograd" in header
    layers_h = (export / "hls_layers.h").read_text()
    assert "/* out_shift */ OP_LAYER0_CONV_POOL_LEAKY_SHIFT," in layers_h
    assert "/* bias_rounding */ OP_LAYER0_CONV_POOL_CONV_PRELOAD_ROUNDING," in layers_h


def test_what_the_source_cannot_run_exactly_is_named():
    from test_cnn_contract import cnn
    assert hls_source.hls_problem(cnn(acc=Fixed(40, 5))) is None          # an accumulator is a register
    assert "y is a map of fixed<34,3> words" in hls_source.hls_problem(cnn(acc=Fixed(40, 5), y=Fixed(34, 3)))
    assert "y is a map of ufixed<32,3> words" in hls_source.hls_problem(cnn(y=Fixed(32, 3, signed=False)))
    assert "conv: its leaky's products take 63 bits" in hls_source.hls_problem(cnn(acc=Fixed(56, 5)))


def test_a_define_the_header_lacks_is_refused():
    row = hls_source._Row({"OP_X_SHIFT": 3})
    row.name("out_shift", "OP_X_SHIFT")
    assert row.fields["out_shift"] == "OP_X_SHIFT"
    with pytest.raises(ValueError, match="the header has no OP_Y_SHIFT for the table's out_shift"):
        row.name("out_shift", "OP_Y_SHIFT")


@pytest.mark.parametrize("keys, problem", [
    (["export.formats=[bin]"], "export.hls.enabled: the HLS source reads weights.bin and the C header: add c"),
    (["export.hls.pixel_tiles=[5,6]"], "export.hls.pixel_tiles: [5, 6] holds an odd size"),
    (["export.test_vectors=0"], "export.hls.enabled: the test bench runs the network on the exported test images"),
])
def test_hls_settings_a_build_cannot_use_are_one_line(capsys, keys, problem):
    code, out, err = run_cli(capsys, "validate", smoke_recipe("tydet"), *keys)
    assert code == 2 and len(error_lines(err)) == 1 and problem in err, err


# -- the readings' arithmetic ---------------------------------------------------------------

def test_the_readings_round_as_the_literal_reference_and_as_their_names_say():
    rng = np.random.default_rng(0)
    values = rng.integers(-5000, 5000, 4000)
    for shift in (1, 3, 7):
        for rounding in ROUNDINGS:
            mine = accelerator_mutants.shift_reading(values, shift, rounding)
            assert mine.tolist() == [literal.shift(int(v), shift, rounding) for v in values]
    ties = np.array([-5, -3, -1, 1, 3, 5])          # halves: -2.5, -1.5, -0.5, 0.5, 1.5, 2.5
    expected = {"half_up": [-2, -1, 0, 1, 2, 3], "half_down": [-3, -2, -1, 0, 1, 2],
                "half_even": [-2, -2, 0, 0, 2, 2], "half_away": [-3, -2, -1, 1, 2, 3],
                "half_toward_zero": [-2, -1, 0, 0, 1, 2], "ceil": [-2, -1, 0, 1, 2, 3],
                "floor": [-3, -2, -1, 0, 1, 2], "toward_zero": [-2, -1, 0, 0, 1, 2]}
    for reading, words in expected.items():
        assert accelerator_mutants.shift_reading(ties, 1, reading).tolist() == words, reading
    assert accelerator_mutants.shift_reading(np.array([-7, 7]), 2, "ceil").tolist() == [-1, 2]


def test_the_weight_stream_misreadings_permute_the_words():
    words = np.arange(3 * 5 * 3 * 3).reshape(3, 5, 3, 3)
    for order in accelerator_mutants.WEIGHT_ORDERS[1:]:
        read = accelerator_mutants.misread(words, order, (2, 4))
        assert read.shape == words.shape and not np.array_equal(read, words), order
    block = accelerator_mutants.misread(words, "[to][ti][co][ci][kx][ky]", (2, 4))
    assert np.array_equal(block, words.transpose(0, 1, 3, 2))


def test_solve_hits_the_word_exactly_in_range():
    rng = np.random.default_rng(1)
    solved = 0
    for _ in range(200):
        w = rng.integers(-40, 41, int(rng.integers(6, 40))).tolist()
        target = int(rng.integers(-3000, 3000))
        x = layer_vectors._solve(w, target, -128, 127, rng, [1] * len(w))
        if x is not None:
            assert sum(a * b for a, b in zip(w, x)) == target and all(-128 <= v <= 127 for v in x)
            solved += 1
    assert solved >= 190
    assert sum(a * b for a, b in zip([3, 5], layer_vectors._solve([3, 5], 19, 0, 10, rng, [0, 0]))) == 19


def test_the_pool_floor_is_below_every_tile_max():
    """For a 1x1 conv fused with a 2x2 pool, every input of 2-bit words tried: the least tile max
    over all of them is the floor (the proof's bound is exact where the windows share no tap)."""
    from types import SimpleNamespace
    rng = np.random.default_rng(2)
    weights = rng.integers(-5, 6, (3, 2, 1, 1))
    model = accelerator_mutants.ConvModel.__new__(accelerator_mutants.ConvModel)
    model.pool, model.kernel, model.stride = SimpleNamespace(), 1, 1
    model.x_fmt = Fixed(2, 0)
    model.weight = SimpleNamespace(words=weights)
    model.cout, model.cin = 3, 2
    model.preload = np.array([4, -3, 0])
    floor = model.pool_floor()
    values = np.array(np.meshgrid(*[[-2, -1, 0, 1]] * 8, indexing="ij")).reshape(8, -1).T.reshape(-1, 2, 2, 2)
    acc = np.einsum("nchw,oc->nohw", values, weights[:, :, 0, 0]) + model.preload[None, :, None, None]
    least = acc.reshape(len(values), 3, 4).max(axis=2).min(axis=0)
    assert floor == least.min()       # a 1x1 conv's four windows share no tap: the bound is the truth


def test_every_accelerator_op_has_its_cpp_form_beside_it_and_the_source_uses_each_once():
    """An op that starts a layer or is folded into one carries its C++ form (`OpSpec.hls`), a
    file of its module's package; the source puts each together once, in HLS_ORDER."""
    from toolchain.fixedpoint.ops import REGISTRY
    with_form = {kind for kind, s in REGISTRY.items() if s.hls}
    assert with_form == set(hls_source.HLS_ORDER)
    assert {kind for kind, s in REGISTRY.items() if s.layer} <= with_form
    source = hls_source.accelerator_source("test")
    for kind in hls_source.HLS_ORDER:
        text = hls_source.op_source(kind)
        assert text.startswith(f"/* {kind} (toolchain/fixedpoint/ops/{kind}.py)") and source.count(text) == 1, kind
