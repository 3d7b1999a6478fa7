"""Ctrl-C (SIGINT) and SIGTERM as a request a training loop honours at its next step boundary.

Stopping between steps leaves a state that is exactly that of a finished step, so the
checkpoint saved then resumes bit for bit. A second signal stops at once.
"""

from __future__ import annotations

import signal
import threading

import torch
import torch.distributed as dist


class StopRequest:
    """SIGINT / SIGTERM become a flag the loop reads between steps; a second one stops at once."""

    def __init__(self):
        self.requested = False
        self.previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def agreed(self, world, device: torch.device) -> bool:
        """Whether any rank was asked to stop (every rank must stop at the same step)."""
        if world.size == 1:
            return self.requested
        flag = torch.tensor([float(self.requested)], device=device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item())
