"""What the fruit sorter's front end makes of each labelled fruit (seed 002): rows, fruits lost
or merged, and extra objects (objects holding no fruit's centre), with where the extras lie.

    python benchmarks/fruit_extra_objects.py [--scenes 200] [--seed 1] [--style shifted]
                                             [--platform R G B] [--set field=value ...]

Renders the scenes `toolchain data ... data.scenes.style=STYLE seed=SEED` writes (the same
pairs, through the same JPEG encoding), runs the front end (`FrontEnd` with the recipe's
defaults, `--set` changes a field) and prints per style: fruits, rows, fruits lost (no
object) and merged, extra objects and the error they add (extras / (fruits + extras)), and
of the extras how many lie inside one labelled fruit's box (a piece of that fruit), by kind.
The held-out `belt` style needs `--platform 152 160 172` (its belt, `belt_scenes.BELT_RGB`).
"""

from __future__ import annotations

import argparse
import tempfile
from collections import Counter
from pathlib import Path

from toolchain.data import fruit_scenes
from toolchain.errors import UserError
from toolchain.features.fruit_dataset import FrontEnd, labelled_rows, read_scene


def _within(box, fruit_box, slack: int = 2) -> bool:
    return (fruit_box[0] - slack <= box[0] and fruit_box[1] - slack <= box[1] and box[2] <= fruit_box[2] + slack
            and box[3] <= fruit_box[3] + slack)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--style", default="shifted", choices=fruit_scenes.STYLES)
    parser.add_argument("--platform", type=int, nargs=3, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error("--scenes must be at least 1")
    if any("=" not in item for item in args.set):
        parser.error("--set takes FIELD=VALUE")
    fields = {key: int(value) if value.lstrip("-").isdigit() else value
              for key, value in (item.split("=", 1) for item in args.set)}
    if args.platform:
        fields["platform"] = tuple(args.platform)
    try:
        front = FrontEnd(**fields)
    except (TypeError, UserError) as exc:    # a field FrontEnd does not have, or a value it refuses
        parser.error(f"--set: {exc}")
    kinds = list(fruit_scenes.KINDS)
    with tempfile.TemporaryDirectory() as work:
        root = Path(work) / "scenes"
        fruit_scenes.write_dataset(root, args.scenes, args.seed, style=args.style, workers=0)
        rows = labelled_rows(root, kinds, front, workers=0)
        truths = {name: read_scene(root / name, kinds)[0] for name in sorted({u.split(": ")[0] for u in rows.unlabelled})}
        fruits = len(rows.labels) + len(rows.misses)
        pieces = Counter()
        for extra in rows.unlabelled:
            name, box = extra.split(": ", 1)
            box = [int(v) for v in box.strip("[]").split(",")]
            holders = [t["kind"] for t in truths[name] if "box" in t and _within(box, t["box"])]
            pieces[holders[0] if len(holders) == 1 else "elsewhere"] += 1
    merged = sum(" (merged with " in m for m in rows.misses)
    extras = len(rows.unlabelled)
    print(f"{args.style} scenes (seed {args.seed}, {args.scenes}): {fruits} fruits, {len(rows.labels)} rows, "
          f"{len(rows.misses) - merged} lost, {merged} merged, {extras} extra objects "
          f"({extras / max(fruits + extras, 1):.4f} of fruits + extras)")
    print("extra objects inside one fruit's box, by kind: "
          + (", ".join(f"{kind} {n}" for kind, n in pieces.most_common()) or "none"))


if __name__ == "__main__":
    main()
