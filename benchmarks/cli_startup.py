"""How long the `toolchain` command takes to start: `--help` and `validate` of each shipped recipe.

    python benchmarks/cli_startup.py [--runs 5]

Prints the median wall time of `toolchain --help` and of `toolchain validate NAME` for every
shipped recipe (each a fresh `python -m toolchain` process, as a user's shell starts it). These
commands only read recipes, so they should not pay for torch, cv2 or a family's stages (goal:
under 1.5 s on the project's 2-core machine); `python -X importtime -m toolchain validate NAME`
shows where the time goes when they do.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def wall(argv: list[str], runs: int) -> float:
    """Median seconds of `python -m toolchain ARGV` over `runs` runs; a failing command stops the benchmark."""
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "toolchain", *argv], capture_output=True, text=True)
        times.append(time.perf_counter() - started)
        if done.returncode != 0:
            sys.exit(f"toolchain {' '.join(argv)} exited {done.returncode}: {done.stderr.strip()[:300]}")
    return statistics.median(times)


def main() -> None:
    options = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    options.add_argument("--runs", type=int, default=5, help="runs per command (the median is printed)")
    args = options.parse_args()
    commands = [["--help"]] + [["validate", str(path)] for path in sorted(RECIPES.glob("*.yaml"))]
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    print(f"median of {args.runs} runs, {sys.executable}, load average {load}")
    for argv in commands:
        shown = " ".join(argv[:1] + [Path(a).name for a in argv[1:]])
        print(f"  {wall(argv, args.runs):6.2f} s  toolchain {shown}")


if __name__ == "__main__":
    main()
