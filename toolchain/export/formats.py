"""The hardware files a recipe's `export.formats` may name: the ROM images in each memory format
(export/memory_files.py), the C header and the VHDL package (export/source_headers.py).

Torch-free, so that a recipe's schema offers them without loading the writers.
"""

from toolchain.export.memory_files import FORMATS

SOURCES = (*FORMATS, "c", "vhdl")
