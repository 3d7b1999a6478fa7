"""One module per network family; a recipe's `task` key picks one.

Each family has a schema module (`<family>_schema.py`: `SCHEMA`, its recipe keys) and a
pipeline module (`COMMANDS`: CLI command -> stage). `SCHEMAS` is all a recipe needs to be
checked, and the schema modules load no torch and no stage, so `toolchain validate` and
`--help` stay quick; `pipeline(task)` imports a family's stages only when a command runs one.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from toolchain.pipelines import chaincode_schema, detector_schema, fruit_schema

SCHEMAS = {"chaincode": chaincode_schema.SCHEMA, "detector": detector_schema.SCHEMA,
           "fruit_sorter": fruit_schema.SCHEMA}


def pipeline(task: str) -> ModuleType:
    """The pipeline module of `task` (a key of SCHEMAS), imported now if it was not yet."""
    if task not in SCHEMAS:
        raise KeyError(task)
    return importlib.import_module(f"{__name__}.{task}")
