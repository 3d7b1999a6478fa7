"""The `toolchain` command: `toolchain <command> RECIPE [key.sub=value ...] [--out DIR]`, and `toolchain recipes`.

RECIPE is a YAML file or a shipped recipe's name (`toolchain recipes` lists them;
shipped_recipes.py). The recipe's `task` picks the pipeline (toolchain/pipelines/); the command
picks the stage. Output goes to --out (default exports/<recipe name>, under the working
folder). Exit codes: 0 success, 1 a runtime failure (or a failed gate), 2 a usage or recipe
error; a user's mistake never prints a traceback.
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import time
from pathlib import Path

from toolchain import __version__, recipe as recipes, run_lock, shipped_recipes
from toolchain.errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, RunFailure, UserError
from toolchain.messages import say
from toolchain.train import stop_request

COMMANDS = {
    "data": "render the synthetic dataset, check the images of data.path, or --convert labels to YOLO",
    "anchors": "detector recipes: k-means anchors for the training boxes, beside the cfg's",
    "train": "pre-process the images and train the network",
    "prune": "detector recipes: head contributions, drop heads, prune channels by the BN layers, fine-tune",
    "eval": "evaluate the trained network on the test split, or on --data DIR",
    "quantize": "dynamic fixed point: the trained network as an integer graph",
    "qat": "chaincode and detector recipes: fine-tune the quantized graph in its own arithmetic (qat.epochs)",
    "export": "write ROM images (COE/MEM/MIF), C and VHDL headers, ONNX, test vectors, manifest",
    "verify": "run the exported files bit-true on the test split (or --data DIR) and apply the gate",
    "run": "every stage in order, from data to verify",
    "validate": "check a recipe and list every problem in it",
}
LISTING = "list the shipped recipes (each runs by its name) and where they are installed"


class _Parser(argparse.ArgumentParser):
    def error(self, message):             # usage errors: one line and exit 2, as argparse does
        self.print_usage(sys.stderr)
        say(f"error: {message}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def _folder(text: str) -> Path:
    # An empty --out would be the current folder (Path("") is "."): never what was meant.
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; name a folder")
    return Path(text)


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="toolchain", description="Small neural networks from training to FPGA hardware files.",
                  epilog="example: toolchain run recipes/chaincode-mlp.yaml train.epochs=2000 --out exports/try1")
    top.add_argument("--version", action="version", version=f"toolchain {__version__}")
    commands = top.add_subparsers(dest="command", metavar="<command>", required=True, parser_class=_Parser)
    for name, summary in COMMANDS.items():
        sub = commands.add_parser(name, help=summary, description=summary)
        sub.add_argument("recipe", metavar="RECIPE",
                         help="a recipe YAML file, or a shipped recipe's name (toolchain recipes lists them)")
        sub.add_argument("overrides", metavar="key.sub=value", nargs="*", default=[],
                         help="override a recipe key, for example train.lr=0.01")
        if name != "validate":
            sub.add_argument("--out", metavar="DIR", type=_folder,
                             help="run folder (default: exports/<recipe name>)")
            sub.add_argument("--device", metavar="DEV", help="torch device, shorthand for device=DEV")
        if name == "data":
            sub.add_argument("--convert", metavar="SRC", type=_folder,
                             help="detector recipes: convert a Labelme folder or a COCO .json into a YOLO dataset")
        if name in ("eval", "verify"):
            sub.add_argument("--data", metavar="DIR", type=_folder,
                             help="a labelled folder of the recipe's kind instead of the test split: class folders "
                                  "(chaincode), a YOLO folder (detector), scene folders (fruit_sorter)")
    commands.add_parser("recipes", help=LISTING, description=LISTING)
    return top


def main(argv: list[str] | None = None) -> int:
    # Before torch loads: OpenMP threads that spin-wait for work make a run 3-5x slower when
    # another process shares the cores, and cost nothing measurable when idle.
    os.environ.setdefault("GOMP_SPINCOUNT", "10000")
    cli = parser()
    # Overrides may come after options too (`train r.yaml --out x a.b=1`): argparse leaves
    # those over, and they are taken here if they look like key=value.
    args, extra = cli.parse_known_args(argv)
    strays = [item for item in extra if item.startswith("-") or "=" not in item or args.command == "recipes"]
    if strays:
        cli.error(f"unrecognized arguments: {' '.join(strays)}")
    args.overrides = list(getattr(args, "overrides", [])) + extra
    try:
        return _dispatch(args)
    except UserError as exc:
        for line in exc.problems or [str(exc)]:
            say(f"error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except RunFailure as exc:
        say(f"failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        stop_request.absorb_repeats()      # a second Ctrl-C now would turn this one line into a traceback
        say("interrupted", file=sys.stderr)
        return EXIT_FAILURE
    except RecursionError:               # a user's YAML or JSON nested thousands deep
        say("error: an input file is nested too deeply to read (thousands of levels); refusing it",
            file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:               # a full disk, a read-only file system, a folder we may not create
        say(f"failed: {_os_problem(exc)}", file=sys.stderr)
        return EXIT_FAILURE


def _os_problem(exc: OSError) -> str:
    """One line for an I/O failure: the file and what the system said, nothing written half (see artifacts)."""
    what = exc.strerror or (str(exc).splitlines() or [type(exc).__name__])[0][:200]
    return f"{exc.filename}: {what}" if exc.filename else what


def _dispatch(args) -> int:
    from toolchain.pipelines import SCHEMAS, pipeline

    if args.command == "recipes":
        return _list_recipes(SCHEMAS)
    overrides = list(args.overrides)
    if getattr(args, "device", None):
        overrides.append(f"device={args.device}")
    recipe = recipes.load(shipped_recipes.resolve(args.recipe), overrides, SCHEMAS)
    if args.command == "validate":
        given = sum(1 for path in recipes.key_paths(SCHEMAS[recipe.task]))
        say(f"ok: {args.recipe} is a valid {recipe.task} recipe ({given} keys)")
        return EXIT_OK

    commands = pipeline(recipe.task).COMMANDS
    stage = commands.get(args.command)
    if stage is None:
        raise UserError(f"{args.recipe}: task {recipe.task} has no {args.command} command "
                        f"(it has {', '.join(commands)})")
    out = args.out or Path("exports") / recipe.name
    started = time.perf_counter()
    extra = {"data_dir": getattr(args, "data", None), "convert": getattr(args, "convert", None)}
    extra = {key: value for key, value in extra.items() if value is not None}
    accepted = inspect.signature(stage).parameters
    for key in extra:
        if key not in accepted:
            flag = {"data_dir": "--data", "convert": "--convert"}[key]
            raise UserError(f"{args.recipe}: {args.command} of a {recipe.task} recipe takes no {flag}")
    distributed = _world_size() > 1
    if distributed and not (recipe.task == "detector" and args.command in ("train", "prune")):
        raise UserError(f"{args.command}: under torchrun only a detector's train and prune run (they train on "
                        f"every process); run the other commands as one process")
    with run_lock.locked(out, args.command):
        headline = stage(recipe, out, **extra)
    say(f"{headline}  [{time.perf_counter() - started:.1f} s{' in all' if args.command == 'run' else ''}]")
    return EXIT_OK


def _list_recipes(schemas) -> int:
    """`toolchain recipes`: each shipped recipe's name, task and one-line description, and their folder."""
    paths = {name: shipped_recipes.path_of(name) for name in shipped_recipes.names()}
    rows = [(name, recipes.load(path, [], schemas).task, shipped_recipes.description(path))
            for name, path in paths.items()]
    say(f"{len(rows)} shipped recipes in {shipped_recipes.folder()} (run one by name: toolchain run NAME):")
    width = max((len(name) for name, _, _ in rows), default=0)
    for name, task, text in rows:
        say(f"  {name:<{width}}  {task:<12}  {text}")
    return EXIT_OK


# What torchrun sets for every process besides WORLD_SIZE; without them a process group cannot form.
TORCHRUN_VARIABLES = ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


def _world_size() -> int:
    """WORLD_SIZE, checked with the rest of torchrun's variables before any stage starts.

    A WORLD_SIZE left in a shell (or set by hand) without torchrun would otherwise end in
    torch's own traceback deep inside training."""
    text = os.environ.get("WORLD_SIZE", "1").strip() or "1"
    if not text.isdigit():
        raise UserError(f"environment: WORLD_SIZE={text[:20]!r} is not a number of processes; "
                        f"start distributed runs with torchrun, or unset it")
    size = int(text)
    missing = [name for name in TORCHRUN_VARIABLES if not os.environ.get(name, "").strip()]
    if size > 1 and missing:
        raise UserError(f"environment: WORLD_SIZE={size} but {', '.join(missing)} not set: start distributed runs "
                        f"with torchrun (torchrun --nproc_per_node={size} -m toolchain ...), or unset WORLD_SIZE")
    return size
