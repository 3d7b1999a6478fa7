"""Width and height of an image from its header, without decoding it.

An image is size-checked before it is decoded: a file of a few bytes can claim 60000 x 60000
pixels, and decoding it would allocate gigabytes (or end in an OpenCV traceback). `image_size`
reads the header of every format the toolchain accepts (JPEG, PNG, BMP, TIFF, WebP) and
returns (width, height) as stored in the file; EXIF orientation, which OpenCV applies when
it decodes, may swap the two but never changes the pixel count.

It sniffs the content, not the suffix, as `cv2.imdecode` does: a PPM, Radiance HDR or OpenEXR
file named `.jpg` is not one of these formats and gives None, as does a truncated or
malformed header, and the caller refuses the file. Given bytes, only those are read; given a binary file
object, it seeks and reads just the parts it needs (a JPEG's frame header may follow
64 KiB EXIF segments, a TIFF's first directory may lie at the end of the file).
"""

from __future__ import annotations

import struct
from typing import BinaryIO, Callable

# A JPEG's frame header follows its APPn / COM / table segments; real files have a few dozen
# (a large ICC profile a hundred). Past this many the file is not one we want to read on.
MAX_JPEG_SEGMENTS = 1024
# TIFF directories list a few dozen tags; a count far above this is a damaged file.
MAX_TIFF_ENTRIES = 4096
# TIFF (42) and BigTIFF (43) first directories: entry count format, bytes per entry, each
# entry's value count format, where its value starts, and the types a size tag may have
# (SHORT, LONG and BigTIFF's LONG8).
TIFF_LAYOUT = {42: ("H", 12, "I", 8, {3: "H", 4: "I"}), 43: ("Q", 20, "Q", 12, {3: "H", 4: "I", 16: "Q"})}
# Start-of-frame markers: C0..CF except DHT (C4), JPG (C8) and DAC (CC).
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers without a length field: TEM and the restart markers.
JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])


class _Bad(Exception):
    """The header is truncated or not what its format requires."""


Reader = Callable[[int, int], bytes]


def image_size(head: bytes | BinaryIO) -> tuple[int, int] | None:
    """(width, height) from an image's header bytes or binary file; None if not a readable header.

    `head` is the file's first bytes (as many as the header needs: what lies beyond them
    counts as truncated) or a binary file object, which is read with seeks (its position
    is left anywhere; a read error is raised as the file's OSError).
    """
    read = _reader(head)
    try:
        start = read(0, 12)
        for magic, parse in _FORMATS:
            if start.startswith(magic):
                width, height = parse(read)
                return (width, height) if width > 0 and height > 0 else None
    except (_Bad, struct.error):
        return None
    return None


def _reader(source) -> Reader:
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        return lambda offset, count: data[offset:offset + count]

    def read(offset: int, count: int) -> bytes:
        source.seek(offset)
        return source.read(count)
    return read


def _exactly(read: Reader, offset: int, count: int) -> bytes:
    data = read(offset, count)
    if len(data) != count:
        raise _Bad("truncated")
    return data


def _png(read: Reader) -> tuple[int, int]:
    # The IHDR chunk comes first: length 13, type, width, height (big-endian).
    length, kind, width, height = struct.unpack(">I4sII", _exactly(read, 8, 16))
    if length != 13 or kind != b"IHDR" or width >= 2**31 or height >= 2**31:
        raise _Bad("no IHDR")
    return width, height


def _jpeg(read: Reader) -> tuple[int, int]:
    offset = 2                                    # after SOI
    for _ in range(MAX_JPEG_SEGMENTS):
        if _exactly(read, offset, 1) != b"\xff":
            raise _Bad("no marker")
        while (marker := _exactly(read, offset + 1, 1)[0]) == 0xFF:    # fill bytes before a marker
            offset += 1
        offset += 2
        if marker in JPEG_STANDALONE:
            continue
        if marker in (0xD8, 0xD9, 0xDA):          # SOI, EOI or a scan before any frame header
            raise _Bad("no frame header")
        length = struct.unpack(">H", _exactly(read, offset, 2))[0]
        if length < 2:
            raise _Bad("bad segment length")
        if marker in JPEG_SOF:
            # length, precision, lines, samples per line; lines = 0 (the height set by a later
            # DNL segment, which libjpeg does not support) gives None.
            if length < 8:
                raise _Bad("short frame header")
            height, width = struct.unpack(">HH", _exactly(read, offset + 3, 4))
            return width, height
        offset += length
    raise _Bad("too many segments")


def _bmp(read: Reader) -> tuple[int, int]:
    header_size = struct.unpack("<I", _exactly(read, 14, 4))[0]
    if header_size == 12:                         # OS/2 BITMAPCOREHEADER: unsigned 16-bit sizes
        return struct.unpack("<HH", _exactly(read, 18, 4))
    if header_size < 40:
        raise _Bad("unknown BMP header")
    width, height = struct.unpack("<ii", _exactly(read, 18, 8))
    return width, abs(height)                     # a negative height is a top-down bitmap


def _tiff(read: Reader) -> tuple[int, int]:
    order = "<" if _exactly(read, 0, 2) == b"II" else ">"
    version = struct.unpack(order + "H", _exactly(read, 2, 2))[0]
    if version == 42:
        offset = struct.unpack(order + "I", _exactly(read, 4, 4))[0]
    else:
        offset_size, _, offset = struct.unpack(order + "HHQ", _exactly(read, 4, 12))
        if offset_size != 8:
            raise _Bad("bad BigTIFF header")
    count_format, entry_size, number_format, value_at, types = TIFF_LAYOUT[version]
    count_size = struct.calcsize(count_format)
    count = struct.unpack(order + count_format, _exactly(read, offset, count_size))[0]
    if not 0 < count <= MAX_TIFF_ENTRIES:
        raise _Bad("bad directory")
    entries = _exactly(read, offset + count_size, count * entry_size)
    size = {}
    for start in range(0, len(entries), entry_size):
        item = entries[start:start + entry_size]
        tag, kind = struct.unpack(order + "HH", item[:4])
        if tag in (256, 257):                     # ImageWidth, ImageLength: one value, held in the entry
            number = struct.unpack(order + number_format, item[4:value_at])[0]
            if kind not in types or number != 1:
                raise _Bad("bad size tag")
            size[tag] = struct.unpack_from(order + types[kind], item, value_at)[0]
    if len(size) != 2:
        raise _Bad("no size tags")
    return size[256], size[257]


def _webp(read: Reader) -> tuple[int, int]:
    if _exactly(read, 8, 4) != b"WEBP":
        raise _Bad("not WebP")
    kind = _exactly(read, 12, 4)
    if kind == b"VP8 ":
        data = _exactly(read, 20, 10)
        # Frame tag (bit 0 clear on a key frame), start code, 14-bit width and height.
        if data[0] & 1 or data[3:6] != b"\x9d\x01\x2a":
            raise _Bad("not a VP8 key frame")
        width, height = struct.unpack("<HH", data[6:10])
        return width & 0x3FFF, height & 0x3FFF
    if kind == b"VP8L":
        # Signature 0x2f, then 14 bits width - 1, 14 bits height - 1, alpha, 3-bit version 0.
        data = _exactly(read, 20, 5)
        bits = struct.unpack("<I", data[1:5])[0]
        if data[0] != 0x2F or bits >> 29:
            raise _Bad("not VP8L")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8X":
        # Flags, 3 reserved bytes, then the canvas width - 1 and height - 1 as 24-bit numbers.
        data = _exactly(read, 20, 10)
        return int.from_bytes(data[4:7], "little") + 1, int.from_bytes(data[7:10], "little") + 1
    raise _Bad("unknown WebP chunk")


_FORMATS = (
    (b"\xff\xd8", _jpeg),
    (b"\x89PNG\r\n\x1a\n", _png),
    (b"BM", _bmp),
    (b"II*\x00", _tiff), (b"MM\x00*", _tiff), (b"II+\x00", _tiff), (b"MM\x00+", _tiff),
    (b"RIFF", _webp),
)
