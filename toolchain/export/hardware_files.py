"""The export folder of an integer graph, and reading it back for the bit-true check.

`write` turns every parameter of the graph into a ROM image in each memory format (for a
CNN, the parameters of at most `rom_max_bits` bits, which fit block RAM), puts every
parameter into `weights.bin` when `bin` is among the formats (`weight_blob`: one binary
file with an index in the manifest), writes the C header and the VHDL package, and a
`manifest.json` that lists every file with its
sha256, each ROM's word length, exponent, depth, width, layout and rounding, the complete
arithmetic (`contract`: every format in full, every op's shifts, roundings, bias alignment,
addressing and tie rule, the bus words and the schedule), the graph's ops and tensor
formats, and the recipe and toolchain version. `read` rebuilds the graph
from those files alone (not from the quantize stage's Python objects), refusing a file
whose bytes differ from its manifest entry.

Nothing written depends on time or machine, so the same recipe and seed give the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain import __version__, artifacts
from toolchain.errors import UserError
from toolchain.export import contract, memory_files, source_headers, weight_blob
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import rom_layout

SOURCES = (*memory_files.FORMATS, "c", "vhdl")
BLOB = "weights.bin"
MANIFEST_VERSION = 2


def _stored(words, layout: str, tiles):
    """The words in the order they are stored: tile by tile for a conv weight, else as they are."""
    return rom_layout.tile_words(words, *tiles) if layout == "tiles" else words


def write(graph: IntegerGraph, folder: Path, name: str, layout: str, formats: list[str], recipe: dict,
          extra_files: dict[str, str] | None = None, tiles: tuple[int, int] | None = None,
          rom_max_bits: int | None = None) -> dict:
    """Write the ROMs and headers of `graph` into `folder`; return the manifest.

    `extra_files` maps further files already written into the folder (ONNX model, test
    vectors) to a line saying what they are, so the manifest lists and hashes them too.
    `tiles` = (Tcout, Tcin) stores (Cout, Cin, K, K) weights tile by tile (`rom_layout`);
    `rom_max_bits` leaves larger parameters out of the memory images (not out of the blob
    or the headers).
    """
    folder = Path(folder)
    files: dict[str, str] = {}
    roms = {}
    blob = []
    for pname, param in graph.params.items():
        own = "tiles" if tiles and param.words.ndim == 4 else layout if param.words.ndim == 2 else "flat"
        stored = _stored(param.words, own, tiles)
        depth, width = rom_layout.shape_of(stored.shape, own, param.format.bits)
        entry = {"depth": depth, "width": width, "bits": param.format.bits, "exp": param.format.exp,
                 "format": str(param.format), "rounding": param.format.rounding, "overflow": param.format.overflow,
                 "layout": own, "shape": list(param.words.shape),
                 "what": graph.meta.get("param_notes", {}).get(pname, ""), "files": {}}
        if own == "tiles":
            entry["tiles"] = list(tiles)
        small = rom_max_bits is None or depth * width <= rom_max_bits
        if small and any(kind in memory_files.FORMATS for kind in formats):
            note = f"{param.format}, layout {own}" + (f" {tiles[0]} x {tiles[1]}" if own == "tiles" else "")
            image = memory_files.Image(pname, width, rom_layout.pack(stored, param.format, own), note)
            for kind in formats:
                if kind in memory_files.FORMATS:
                    path = folder / f"{pname}.{kind}"
                    memory_files.write(image, path, kind)
                    entry["files"][kind] = path.name
                    files[path.name] = f"{pname} ROM image, {kind.upper()}"
        if "bin" in formats:
            blob.append((pname, np.asarray(stored).reshape(-1), param.format.bits, param.format.signed))
            entry["files"]["bin"] = BLOB
        roms[pname] = entry
    index = None
    if blob:
        index = weight_blob.write(folder / BLOB, blob)
        files[BLOB] = "every parameter's words, little-endian, at the offsets of the manifest's blob index"
    headers = {"c": (".h", source_headers.c_header,
                     "C header: every ROM as a constant array, the arithmetic's constants as #defines"),
               "vhdl": ("_pkg.vhd", source_headers.vhdl_package,
                        "VHDL package: every ROM as a constant array, the arithmetic's constants")}
    for kind, (suffix, render, what) in headers.items():
        if kind in formats:
            path = folder / f"{source_headers.file_stem(name)}{suffix}"
            artifacts.write_text(path, render(graph, name, __version__))
            files[path.name] = what
            for entry in roms.values():
                entry["files"][kind] = path.name
    files.update(extra_files or {})
    manifest = {
        "manifest_version": MANIFEST_VERSION,
        "toolchain": __version__,
        "name": name,
        "layout": layout,
        "roms": roms,
        **({"blob": {"file": BLOB, "entries": index}} if index is not None else {}),
        "arithmetic": contract.arithmetic(graph),
        "graph": graph.describe(),
        "files": [{"path": p, "sha256": artifacts.sha256(folder / p), "what": what} for p, what in sorted(files.items())],
        "recipe": recipe,
    }
    artifacts.write_json(folder / "manifest.json", manifest)
    return manifest


def _hashes(manifest: dict) -> dict[str, str]:
    return {entry["path"]: entry["sha256"] for entry in manifest.get("files", [])}


def _check_hash(path: Path, hashes: dict[str, str]) -> None:
    if artifacts.sha256(path) != hashes.get(path.name):
        raise UserError(f"{path}: its bytes differ from the sha256 in manifest.json (edited after export?)")


def check_unchanged(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """The export folder's manifest-listed files ending in `suffixes`, each checked against its sha256."""
    folder = Path(folder)
    hashes = _hashes(artifacts.read_json(folder / "manifest.json"))
    paths = [folder / name for name in sorted(hashes) if name.endswith(suffixes)]
    for path in paths:
        if not path.exists():
            raise UserError(f"{path}: listed in manifest.json but missing")
        _check_hash(path, hashes)
    return paths


def read(folder: Path, source: str = "coe") -> IntegerGraph:
    """Rebuild the integer graph from an export folder, its parameters read from `source` files."""
    folder = Path(folder)
    manifest = artifacts.read_json(folder / "manifest.json")
    where = folder / "manifest.json"
    if manifest.get("manifest_version") != MANIFEST_VERSION:
        raise UserError(f"{where}: manifest version {manifest.get('manifest_version')!r}, "
                        f"this toolchain reads {MANIFEST_VERSION}")
    hashes = _hashes(manifest)
    blob = {entry.get("name"): entry for entry in manifest.get("blob", {}).get("entries", [])
            if isinstance(entry, dict)}
    words = {}
    for pname, rom in manifest.get("roms", {}).items():
        file = rom["files"].get(source)
        if file is None:
            raise UserError(f"{where}: ROM {pname} was not exported as {source} (export.formats"
                            + (", export.rom_max_bits" if source in memory_files.FORMATS else "") + ")")
        path = folder / file
        if path.exists() and source != "bin":      # the blob is checked per parameter, naming the offset
            _check_hash(path, hashes)
        try:
            fmt = Fixed.parse(manifest["graph"]["params"][pname]["format"])
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: ROM {pname} has no valid format in the graph ({exc})") from None
        shape = tuple(rom["shape"])
        if source == "bin":
            if pname not in blob:
                raise UserError(f"{where}: the blob index has no entry for {pname}")
            words[pname] = _unstored(weight_blob.read(path, blob[pname]), rom, shape, path)
        elif source in memory_files.FORMATS:
            contents = memory_files.read(path, source, rom["width"], rom["depth"])
            if rom["layout"] == "tiles":
                words[pname] = _unstored(rom_layout.unpack(contents, fmt, (rom["depth"],), "flat"), rom, shape, path)
            else:
                words[pname] = rom_layout.unpack(contents, fmt, shape, rom["layout"])
        else:
            reader = source_headers.read_c if source == "c" else source_headers.read_vhdl
            words[pname] = reader(path, pname).reshape(shape)
    if source == "bin" and blob:
        _check_hash(folder / BLOB, hashes)          # every parameter matched; this catches the bytes between
    return IntegerGraph.from_description(manifest["graph"], words, str(where))


def _unstored(flat: np.ndarray, rom: dict, shape: tuple, path: Path) -> np.ndarray:
    """Stored words -> the parameter's shape (undoing the tile order)."""
    try:
        if rom["layout"] == "tiles":
            return rom_layout.untile_words(flat, shape, *rom["tiles"])
        return flat.reshape(shape)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: its words do not fit the manifest's shape {list(shape)} ({exc})") from None
