"""One module per network family; a recipe's `task` key picks one.

Each pipeline module has `SCHEMA` (its recipe keys) and `COMMANDS` (CLI command -> stage).
"""

from toolchain.pipelines import chaincode, detector, fruit_sorter

PIPELINES = {"chaincode": chaincode, "detector": detector, "fruit_sorter": fruit_sorter}
SCHEMAS = {task: module.SCHEMA for task, module in PIPELINES.items()}
