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

import json
from pathlib import Path

import numpy as np

from toolchain import __version__, artifacts
from toolchain.errors import UserError
from toolchain.export import contract, hls_source, memory_files, source_headers, weight_blob
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import rom_layout
from toolchain.messages import quote

BLOB = "weights.bin"
MANIFEST_VERSION = 2


def _stored(words, layout: str, tiles):
    """The words in the order they are stored: tile by tile for a conv weight, else as they are."""
    return rom_layout.tile_words(words, *tiles) if layout == "tiles" else words


def _rom_entry(graph: IntegerGraph, pname: str, layout: str, tiles) -> dict:
    """What the manifest states of one parameter's ROM (all but its files): `read` holds an export to it."""
    param = graph.params[pname]
    own = "tiles" if tiles and param.words.ndim == 4 else layout if param.words.ndim == 2 else "flat"
    depth, width = rom_layout.shape_of(_stored(param.words, own, tiles).shape, own, param.format.bits)
    entry = {"depth": depth, "width": width, "bits": param.format.bits, "exp": param.format.exp,
             "format": str(param.format), "rounding": param.format.rounding, "overflow": param.format.overflow,
             "layout": own, "shape": list(param.words.shape),
             "what": graph.meta.get("param_notes", {}).get(pname, "")}
    if own == "tiles":
        entry["tiles"] = list(tiles)
    return entry


def write(graph: IntegerGraph, folder: Path, name: str, layout: str, formats: list[str], recipe: dict,
          extra_files: dict[str, str] | None = None, tiles: tuple[int, int] | None = None,
          rom_max_bits: int | None = None, hls: dict | None = None) -> dict:
    """Write the ROMs and headers of `graph` into `folder`; return the manifest.

    `extra_files` maps further files already written into the folder (ONNX model, test
    vectors) to a line saying what they are, so the manifest lists and hashes them too.
    `tiles` = (Tcout, Tcin) stores (Cout, Cin, K, K) weights tile by tile (`rom_layout`);
    `rom_max_bits` leaves larger parameters out of the memory images (not out of the blob
    or the headers). `hls` ({pixel_tiles, cases}) also writes the HLS accelerator's source,
    test bench and layer vectors (`hls_source`), which read the blob and the C header.
    """
    folder = Path(folder)
    files: dict[str, str] = {}
    roms = {}
    blob = []
    for pname, param in graph.params.items():
        entry = {**_rom_entry(graph, pname, layout, tiles), "files": {}}
        own, depth, width = entry["layout"], entry["depth"], entry["width"]
        stored = _stored(param.words, own, tiles)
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
    if hls is not None:
        files.update(hls_source.write(graph, folder, f"{source_headers.file_stem(name)}.h", index, tiles,
                                      hls["pixel_tiles"], hls["cases"], __version__, name))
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


def _hashes(manifest: dict, where: Path) -> dict[str, str]:
    entries = manifest.get("files", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) and isinstance(e.get("sha256"), str)
                                                for e in entries):
        raise UserError(f"{where}: 'files' is not a list of {{path, sha256}} entries (edited manifest?)")
    return {_file_name(entry.get("path"), where): entry["sha256"] for entry in entries}


def _file_name(name, where: Path) -> str:
    """`name` if it names a file directly inside the export folder; anything else is refused.

    The manifest is a user's file: a path of `../..` or `/etc/...` in it must not make verify
    read or hash a file outside the export."""
    if not isinstance(name, str) or not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        raise UserError(f"{where}: file entry {quote(name)} is not a file name inside the export folder "
                        f"(edited manifest?)")
    if (where.parent / name).is_symlink():
        raise UserError(f"{where.parent / name}: a link; the export's files are read only as plain files")
    return name


def _check_hash(path: Path, hashes: dict[str, str]) -> None:
    if artifacts.sha256(path) != hashes.get(path.name):
        raise UserError(f"{path}: its bytes differ from the sha256 in manifest.json (edited after export?)")


def check_unchanged(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """The export folder's manifest-listed files ending in `suffixes`, each checked against its sha256."""
    folder = Path(folder)
    hashes = _hashes(artifacts.read_json(folder / "manifest.json"), folder / "manifest.json")
    paths = [folder / name for name in sorted(hashes) if name.endswith(suffixes)]
    for path in paths:
        if not path.exists():
            raise UserError(f"{path}: listed in manifest.json but missing")
        _check_hash(path, hashes)
    return paths


def read(folder: Path, source: str = "coe") -> IntegerGraph:
    """Rebuild the integer graph from an export folder, its parameters read from `source` files.

    The graph comes from the manifest's `graph` section and the words from the files; every
    other statement of the manifest a hardware engineer builds from (each ROM's format, bits,
    exponent, depth, width, layout, shape; the whole `arithmetic` section) must then be what
    that graph gives, or the export is refused: an edited statement is never taken on trust."""
    folder = Path(folder)
    manifest = artifacts.read_json(folder / "manifest.json")
    where = folder / "manifest.json"
    if manifest.get("manifest_version") != MANIFEST_VERSION:
        raise UserError(f"{where}: manifest version {quote(manifest.get('manifest_version'))}, "
                        f"this toolchain reads {MANIFEST_VERSION}")
    hashes = _hashes(manifest, where)
    blob = {entry.get("name"): entry for entry in manifest.get("blob", {}).get("entries", [])
            if isinstance(entry, dict)}
    roms = manifest.get("roms")
    if not isinstance(roms, dict) or not all(isinstance(rom, dict) for rom in roms.values()):
        raise UserError(f"{where}: 'roms' is not an object of ROM entries (edited manifest?)")
    words = {}
    for pname, rom in roms.items():
        file = rom.get("files", {}).get(source) if isinstance(rom.get("files"), dict) else None
        if file is None:
            raise UserError(f"{where}: ROM {pname} was not exported as {source} (export.formats"
                            + (", export.rom_max_bits" if source in memory_files.FORMATS else "") + ")")
        path = folder / _file_name(file, where)
        if path.exists() and source != "bin":      # the blob is checked per parameter, naming the offset
            _check_hash(path, hashes)
        try:
            fmt = Fixed.parse(manifest["graph"]["params"][pname]["format"])
            shape = tuple(int(n) for n in manifest["graph"]["params"][pname]["shape"])
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: ROM {pname} has no valid format and shape in the graph ({exc})") from None
        if source == "bin":
            if pname not in blob:
                raise UserError(f"{where}: the blob index has no entry for {pname}")
            words[pname] = _unstored(weight_blob.read(path, blob[pname]), rom, shape, path)
        elif source in memory_files.FORMATS:
            contents = memory_files.read(path, source, _count(rom, "width", where, pname),
                                         _count(rom, "depth", where, pname))
            if rom.get("layout") == "tiles":
                words[pname] = _unstored(rom_layout.unpack(contents, fmt, (rom["depth"],), "flat"), rom, shape, path)
            else:
                try:
                    words[pname] = rom_layout.unpack(contents, fmt, shape, rom.get("layout"))
                except (KeyError, TypeError, ValueError) as exc:
                    raise UserError(f"{path}: its words do not fit the graph's shape {list(shape)} with layout "
                                    f"{quote(rom.get('layout'))} ({exc})") from None
        else:
            reader = source_headers.read_c if source == "c" else source_headers.read_vhdl
            words[pname] = _unstored(reader(path, pname), {"layout": "flat"}, shape, path)
    if source == "bin" and blob:
        _check_hash(folder / BLOB, hashes)          # every parameter matched; this catches the bytes between
    graph = IntegerGraph.from_description(manifest["graph"], words, str(where))
    _check_statements(manifest, graph, where)
    return graph


def _count(rom: dict, key: str, where: Path, pname: str) -> int:
    value = rom.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise UserError(f"{where}: roms.{pname}.{key} is {quote(value)}, not a positive whole number")
    return value


def _check_statements(manifest: dict, graph: IntegerGraph, where: Path) -> None:
    """Every ROM entry and the arithmetic section must be what the rebuilt graph gives."""
    if set(manifest["roms"]) != set(graph.params):
        raise UserError(f"{where}: 'roms' lists {sorted(manifest['roms'])[:8]}, the graph's parameters are "
                        f"{sorted(graph.params)[:8]} (edited manifest?)")
    for pname, rom in manifest["roms"].items():
        tiles = rom.get("tiles") if rom.get("layout") == "tiles" else None
        try:
            expected = _rom_entry(graph, pname, manifest.get("layout"), tuple(tiles) if tiles else None)
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: roms.{pname}: its layout cannot hold the graph's words ({exc})") from None
        for key, value in expected.items():
            if rom.get(key) != value or type(rom.get(key)) is not type(value):
                raise UserError(f"{where}: roms.{pname}.{key} says {quote(rom.get(key))}, but the graph's "
                                f"parameter gives {quote(value)} (edited manifest?)")
    difference = _first_difference(manifest.get("arithmetic"), json.loads(json.dumps(contract.arithmetic(graph))),
                                   "arithmetic")
    if difference:
        raise UserError(f"{where}: {difference}, but the graph gives otherwise (edited manifest?)")


def _first_difference(stated, expected, path: str) -> str | None:
    """Where `stated` (read from JSON) first differs from `expected`, as "<path> says <value>"; or None."""
    if isinstance(expected, dict) and isinstance(stated, dict):
        for key in [*expected, *(k for k in stated if k not in expected)]:
            found = _first_difference(stated.get(key), expected.get(key), f"{path}.{key}")
            if found:
                return found
        return None
    if isinstance(expected, list) and isinstance(stated, list) and len(expected) == len(stated):
        for i, (a, b) in enumerate(zip(stated, expected)):
            found = _first_difference(a, b, f"{path}[{i}]")
            if found:
                return found
        return None
    if stated == expected and type(stated) is type(expected):
        return None
    return f"{path} says {quote(stated)}"


def _unstored(flat: np.ndarray, rom: dict, shape: tuple, path: Path) -> np.ndarray:
    """Stored words -> the parameter's shape (undoing the tile order)."""
    try:
        if rom.get("layout") == "tiles":
            return rom_layout.untile_words(flat, shape, *rom["tiles"])
        return flat.reshape(shape)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: its words do not fit the graph's shape {list(shape)} ({exc})") from None
