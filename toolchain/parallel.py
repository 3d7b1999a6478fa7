"""Map a function over items in worker processes, in order, with a progress bar.

Rendering scenes and pre-processing images are independent per item and pure Python/OpenCV,
so processes (not threads) use the cores. Results come back in input order, so output does
not depend on the number of workers. `fn` must live in a module that does not import torch,
so that workers start fast.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from typing import Callable, Sequence

from tqdm import tqdm


def worker_count(requested: int) -> int:
    """0 means one worker per CPU core this process may use."""
    if requested > 0:
        return requested
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:
        return max(os.cpu_count() or 1, 1)


def ordered_map(fn: Callable, items: Sequence, workers: int, desc: str) -> list:
    workers = min(worker_count(workers), max(len(items), 1))
    bar = dict(total=len(items), desc=desc, unit="img", leave=False, dynamic_ncols=True)
    if workers == 1:
        return [fn(item) for item in tqdm(items, **bar)]
    # Not plain fork: a child forked from a parent whose OpenCV or torch thread pools are
    # running can deadlock. The fork server is a fresh process that only imports `fn`'s module.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["toolchain.worker_signals", fn.__module__])
    chunk = max(1, min(32, len(items) // (workers * 8) or 1))
    # Leaving the `with` on any exception (Ctrl-C included) terminates the workers at once.
    with context.Pool(workers, initializer=_worker_start) as pool:
        return list(tqdm(pool.imap(fn, items, chunksize=chunk), **bar))


def _worker_start() -> None:
    # Again here for a fork server that was already running: see worker_signals.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A forked child must not use thread pools inherited from its parent; one thread each.
    import cv2

    cv2.setNumThreads(1)
