"""Wall time and peak memory of one toolchain command, workers included.

    python benchmarks/run_time.py run recipes/chaincode-mlp.yaml

runs `toolchain <args> --out <temporary folder>` in a child process and samples the
resident memory of its whole process tree (the main process plus rendering and
pre-processing workers) every 20 ms from /proc, so the peak is what the machine had to hold.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def tree_rss_bytes(root: int) -> int:
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = dict(line.split(":", 1) for line in (entry / "status").read_text().splitlines() if ":" in line)
        except OSError:
            continue
        pid = int(entry.name)
        children.setdefault(int(fields["PPid"]), []).append(pid)
        rss[pid] = int(fields.get("VmRSS", "0 kB").split()[0]) * 1024
    total, stack = 0, [root]
    while stack:
        pid = stack.pop()
        total += rss.get(pid, 0)
        stack += children.get(pid, [])
    return total


def main() -> None:
    args = sys.argv[1:] or ["run", "recipes/chaincode-mlp.yaml"]
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        child = subprocess.Popen([sys.executable, "-m", "toolchain", *args, "--out", out],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        peak = 0
        while child.poll() is None:
            peak = max(peak, tree_rss_bytes(child.pid))
            time.sleep(0.02)
        wall = time.perf_counter() - started
        output = child.stdout.read()
    print(output.strip())
    print(f"\ntoolchain {' '.join(args)}: exit {child.returncode}, wall {wall:.1f} s, "
          f"peak memory {peak / 2**20:.0f} MiB (process tree), {os.cpu_count()} CPUs")
    sys.exit(child.returncode)


if __name__ == "__main__":
    main()
