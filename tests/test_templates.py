"""The HDL, VHDL and C templates (`toolchain/export/templates/`) and their filler.

What this proves: the filler refuses, with a message naming the template and the key, a
placeholder left without a value, a value no placeholder takes and a stray `@@`; every template
file of the folder is filled by some writer (the Verilog core in both ROM layouts, its test
bench, the C header, the VHDL package), none is dead, and what they write holds no `@@`; every
template is package data, so an installed wheel carries it.
"""

import fnmatch
from pathlib import Path

import numpy as np
import pytest
from conftest import random_core

from toolchain.export import hls_source, source_headers, templates, verilog_core, weight_blob

ROOT = Path(__file__).resolve().parent.parent


def test_a_placeholder_without_a_value_is_refused():
    with pytest.raises(templates.TemplateMismatch, match=r"template t: no value for @@DEPTH@@, @@WIDTH@@"):
        templates.fill_text("reg [@@WIDTH@@-1:0] rom [0:@@DEPTH@@-1];", {}, "template t")
    with pytest.raises(templates.TemplateMismatch, match=r"template mlp_core_tb\.v: no value for @@ANSWERS@@"):
        templates.fill("mlp_core_tb.v", {})


def test_a_value_without_a_placeholder_is_refused():
    with pytest.raises(templates.TemplateMismatch, match=r"no placeholder for the value\(s\) DEPTH"):
        templates.fill_text("reg [@@WIDTH@@-1:0] rom;", {"WIDTH": 8, "DEPTH": 16})
    with pytest.raises(templates.TemplateMismatch, match=r"mlp_core_flat_rom1_read\.v: no placeholder .* EXTRA"):
        templates.fill("mlp_core_flat_rom1_read.v", {"EXTRA": 1})


def test_a_stray_at_sign_pair_is_refused():
    with pytest.raises(templates.TemplateMismatch, match=r"a stray '@@' on line 2"):
        templates.fill_text("wire a;\nwire @@b@@;\n", {})


def test_verilog_braces_and_c_braces_are_left_alone():
    text = "assign y = {{(W-1){1'b0}}, up}; $display(\"%0d\", n);\nint x[@@N@@] = {1, 2};\n"
    assert templates.fill_text(text, {"N": 2}) == text.replace("@@N@@", "2")


def hls_graph():
    """A conv + leaky + 2x2 pool, as the detector's graphs are built."""
    from test_cnn_contract import cnn
    return cnn()


def test_every_template_is_filled_by_a_writer_and_every_placeholder_gets_a_value(monkeypatch, tmp_path):
    filled = {}
    real = templates.fill

    def recording(name, values):
        out = real(name, values)
        filled[name] = out
        return out

    monkeypatch.setattr(templates, "fill", recording)
    graph = random_core(np.random.default_rng(3))
    texts = [verilog_core.render_core(graph, "core", layout) for layout in ("flat", "blocked")]
    texts += [verilog_core.render_bench(graph, "core"), source_headers.c_header(graph, "core", "1"),
              source_headers.vhdl_package(graph, "core", "1")]
    cnn = hls_graph()
    hls_source.write(cnn, tmp_path, "cnn.h", weight_blob.write(tmp_path / "weights.bin", [
        (name, param.words.reshape(-1), param.format.bits, True) for name, param in cnn.params.items()]),
        (2, 2), (2, 2), [], "1", "cnn")
    assert sorted(filled) == templates.names()             # no template is dead, no writer reads a missing one
    for name, out in filled.items():
        assert "@@" not in out, name
    assert all("@@" not in text for text in texts)


def test_every_template_is_package_data():
    tomllib = pytest.importorskip("tomllib")               # Python 3.11 on
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    patterns = data["toolchain.export.templates"]
    for name in templates.names():
        assert any(fnmatch.fnmatch(name, pattern) for pattern in patterns), name
