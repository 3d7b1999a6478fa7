"""Peak memory per pixel of the fruit sorter's front end (`fruit_dataset.scene_objects`), and
what it projects to at the recipe's default `limits.image_pixels` with every worker busy.

    python benchmarks/fruit_frontend_memory.py [--pixels 4000000] [--scenes 3] [--seed 0]
                                               [--style lab] [--workers 2] [--close-up]

Renders scene pairs of about `--pixels` (4:3, the renderer's own fruits at that scale, 3-4 of
them touching in one cluster, through the JPEG quality the dataset stores them at; with
`--close-up` the frame is one fruit-coloured ellipse filling the rendered platform, the case
where every pixel is an object's) and runs the front end on each in a fresh child process,
which measures
- the NumPy peak above the decoded pair (tracemalloc: every array NumPy and OpenCV's Python
  binding allocate), and
- the process's peak resident size above what it held with the decoded pair in memory (its
  getrusage before the front end; the peak, its rusage from the parent's wait4: OpenCV's own
  buffers too);
then prints the worst scene's bytes per pixel, with the pair itself (6 bytes per pixel, what a
worker holds while it runs the front end) added, against `fruit_vision.PEAK_BYTES_PER_PIXEL` (the
bound the default limit is held to, `tests/test_fruit_memory.py`), and the projected peak of
`--workers` processes (plus each one's interpreter and imports) on pairs at the default limit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

# The parent imports no NumPy, OpenCV or toolchain: a child's peak RSS (ru_maxrss) starts from
# its parent's at the fork, so the rendering, the schema (which imports torch) and the
# measurement each run in a child of their own.

PAIR_BYTES_PER_PIXEL = 6          # the decoded background and frame (BGR uint8) a worker holds


def _render(path: str, pixels: int, index: int, seed: int, style: str, close_up: bool) -> None:
    """Render scene `index` of about `pixels`, through its JPEG quality, saved to `path` (.npy)."""
    import cv2
    import numpy as np

    from toolchain.data import fruit_scenes

    width = max(96, int(round(math.sqrt(pixels * 4 / 3))))
    height = max(96, int(round(width * 3 / 4)))
    background, frame, _, _, quality = fruit_scenes.scene_pair(index, seed, width, height, style, per_scene=(3, 4),
                                                               touching=1.0)
    if close_up:
        frame = background.copy()
        cv2.ellipse(frame, (width // 2, height // 2), (width // 2, height // 2), 10, 0, 360, (40, 120, 200), -1)
    encode = [cv2.IMWRITE_JPEG_QUALITY, quality]
    pair = [cv2.imdecode(cv2.imencode(".jpg", image, encode)[1], cv2.IMREAD_COLOR) for image in (background, frame)]
    np.save(path, np.stack(pair))
    print(json.dumps({"pixels": width * height}))


def _info() -> None:
    """The schema's default limit and the front end's stated bound."""
    from toolchain.features import fruit_vision
    from toolchain.pipelines.fruit_schema import SCHEMA

    print(json.dumps({"limit": SCHEMA.children["limits"].children["image_pixels"].default,
                      "bound": getattr(fruit_vision, "PEAK_BYTES_PER_PIXEL", None),
                      "budget": getattr(fruit_vision, "MEMORY_BUDGET", 12 * 2 ** 30)}))


def _child(path: str) -> None:
    """Run the front end once on the saved pair; print the baseline RSS and the NumPy peak."""
    import cv2
    import numpy as np

    from toolchain.features.fruit_dataset import FrontEnd, scene_objects

    cv2.setNumThreads(1)                      # as a worker runs it (`parallel._single_threaded`)
    background, frame = np.load(path)
    front = FrontEnd()
    scene_objects(background[:64, :64].copy(), frame[:64, :64].copy(), front)   # imports and caches warm
    before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    labels, rows = scene_objects(background, frame, front)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    print(json.dumps({"before_kib": before_kib, "numpy_peak": peak, "objects": len(rows)}))


def _run(*argv: str) -> dict:
    """This script in a child process: its last line of output (JSON), with "peak_kib" its own
    peak RSS (wait4's rusage of that one child; RUSAGE_CHILDREN would hold the largest of all)."""
    with tempfile.TemporaryFile("w+") as err:           # not a pipe: the child never waits on it
        child = subprocess.Popen([sys.executable, __file__, *argv], stdout=subprocess.PIPE, stderr=err, text=True)
        out = child.stdout.read()
        _, status, usage = os.wait4(child.pid, 0)
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode:
            err.seek(0)
            sys.exit(err.read())
    return {**json.loads(out.strip().splitlines()[-1]), "peak_kib": usage.ru_maxrss}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pixels", type=int, default=4_000_000, help="pixels of each rendered pair")
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--style", default="lab")
    parser.add_argument("--workers", type=int, default=2, help="front-end processes at once (2 cores: 2)")
    parser.add_argument("--close-up", action="store_true", help="one fruit filling the frame")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--render", help=argparse.SUPPRESS)
    parser.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--info", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(args.child)
    if args.render:
        return _render(args.render, args.pixels, args.index, args.seed, args.style, args.close_up)
    if args.info:
        return _info()
    if args.pixels < 96 * 96 or args.scenes < 1 or args.workers < 1:
        parser.error("--pixels: at least 9216; --scenes, --workers: at least 1")
    info = _run("--info")
    limit, bound, budget = info["limit"], info["bound"], info["budget"]
    worst_numpy = worst_rss = 0.0
    baseline = 0                              # a worker's RSS without any pair (interpreter, imports)
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(args.scenes):
            path = str(Path(tmp) / f"pair{index}.npy")
            pixels = _run("--render", path, "--pixels", str(args.pixels), "--index", str(index), "--seed",
                          str(args.seed), "--style", args.style, *(["--close-up"] if args.close_up else []))["pixels"]
            result = _run("--child", path)
            peak_kib = result["peak_kib"]
            numpy_bpp = result["numpy_peak"] / pixels
            rss_bpp = max(peak_kib - result["before_kib"], 0) * 1024 / pixels
            worst_numpy, worst_rss = max(worst_numpy, numpy_bpp), max(worst_rss, rss_bpp)
            baseline = max(baseline, result["before_kib"] * 1024 - PAIR_BYTES_PER_PIXEL * pixels)
            print(f"scene {index}: {pixels} pixels, {result['objects']} objects: NumPy peak {numpy_bpp:.1f} B/pixel, "
                  f"RSS peak {rss_bpp:.1f} B/pixel above the decoded pair (peak RSS "
                  f"{peak_kib / 2 ** 20:.2f} GiB)")
    total = max(worst_numpy, worst_rss) + PAIR_BYTES_PER_PIXEL
    print(f"front end: {worst_numpy:.1f} B/pixel (NumPy), {worst_rss:.1f} B/pixel (RSS); with the pair: "
          f"{total:.1f} B/pixel" + (f" (bound PEAK_BYTES_PER_PIXEL = {bound})" if bound is not None else ""))
    peak = args.workers * (baseline + total * limit)
    print(f"default limits.image_pixels {limit:,}: {args.workers} workers x ({baseline / 2 ** 20:.0f} MiB + "
          f"{total:.1f} B/pixel x {limit:,}) = {peak / 2 ** 30:.2f} GiB at peak (budget {budget / 2 ** 30:.0f} GiB: "
          f"{(budget / args.workers - baseline) / total / 1e6:.0f} M pixels a pair)")


if __name__ == "__main__":
    main()
