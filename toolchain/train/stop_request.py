"""Ctrl-C (SIGINT) and SIGTERM as a request a training loop honours at its next step boundary.

Stopping between steps leaves a state that is exactly that of a finished step, so the
checkpoint saved then resumes bit for bit. A second signal stops at once
(KeyboardInterrupt) and nothing is saved after it, since it may come mid-step; one that
Python swallows (it landed in a finalizer) still stops the loop at its next boundary
(`agreed` raises), without a save. Any later signal finds the run already stopping and is
absorbed, during training and for as long as repeats keep coming while the process winds
down (`REPEAT_WINDOW`: the failure line, interpreter shutdown), so that any number of
Ctrl-C ends the same way: exit 1, one line, no traceback.

Checkpoints are written with these signals held (`held_signals`): one that arrives then is
taken once the file and its ownership record are both in place, never between them.
"""

from __future__ import annotations

import atexit
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)
# Seconds after the last signal (or the end of an interrupted loop) in which another is a
# repeat of the same request; later, signals behave as they did before training.
REPEAT_WINDOW = 5.0


class StopRequest:
    """SIGINT / SIGTERM: the first is a flag read between steps, the second stops at once, later ones are absorbed."""

    def __init__(self):
        self.signals = 0
        self.previous = {}
        self._hook = None

    @property
    def requested(self) -> bool:
        return self.signals >= 1

    @property
    def forced(self) -> bool:
        return self.signals >= 2

    def __enter__(self):
        if _main_thread():
            for sig in SIGNALS:
                if signal.getsignal(sig) is not None:     # None: a handler set outside Python, not ours to replace
                    self.previous[sig] = signal.signal(sig, self._handle)
            self._hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        return self

    def _handle(self, signum, frame):
        self.signals += 1
        if self.signals == 2:
            raise KeyboardInterrupt

    def _unraisable(self, info):
        # Python prints an exception raised in a finalizer as "Exception ignored ..." and drops
        # it; a forced stop's KeyboardInterrupt there is taken at the next boundary instead.
        if self.forced and info.exc_type is not None and issubclass(info.exc_type, KeyboardInterrupt):
            return
        self._hook(info)

    def __exit__(self, *exc):
        if self._hook is not None and sys.unraisablehook == self._unraisable:
            sys.unraisablehook = self._hook
        for sig, handler in self.previous.items():
            signal.signal(sig, _Repeats(handler) if self.signals else handler)

    def agreed(self, world=None, device=None) -> bool:
        """Whether any rank was asked to stop (every rank must stop at the same step); raises
        KeyboardInterrupt if this rank's stop was forced and the loop has got here all the same."""
        if self.forced:
            raise KeyboardInterrupt
        if world is None or world.size == 1:
            return self.requested
        import torch                # here, so that the CLI can import this module before torch
        import torch.distributed as dist

        flag = torch.tensor([float(self.requested)], device=device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item())


def stopped_at_once(checkpoint_path, saved_at: str | None) -> str:
    """The line for a run stopped by a second Ctrl-C: what is on disk to go on from."""
    if saved_at is None:
        return "training interrupted at once by a second Ctrl-C, before any checkpoint: the same command starts afresh"
    return (f"training interrupted at once by a second Ctrl-C: nothing saved after {saved_at}; run the same command "
            f"again to resume from {checkpoint_path}")


class _Repeats:
    """A handler that absorbs a signal within REPEAT_WINDOW seconds of the last one; a later one
    puts `handler` back and goes to it."""

    def __init__(self, handler):
        self.handler = handler
        self.last = time.monotonic()
        _ignore_at_exit()

    def __call__(self, signum, frame):
        now = time.monotonic()
        if now - self.last < REPEAT_WINDOW:
            self.last = now
            return
        if signal.getsignal(signum) is self:
            signal.signal(signum, self.handler)
        _deliver(self.handler, signum, frame)


def absorb_repeats() -> None:
    """From now on, SIGINT / SIGTERM within REPEAT_WINDOW seconds of each other are absorbed.

    For code that is reporting an interruption and exiting (the CLI's KeyboardInterrupt
    handler): a repeat then would only turn its one line into a traceback.
    """
    if not _main_thread():
        return
    for sig in SIGNALS:
        current = signal.getsignal(sig)
        if isinstance(current, _Repeats):
            current.last = time.monotonic()
        elif current is not None:
            signal.signal(sig, _Repeats(current))


@contextmanager
def held_signals() -> Iterator[None]:
    """SIGINT / SIGTERM that arrive in the block wait for its end, then go to the handlers of before, in order.

    Blocking the signal mask would not do: the kernel hands a process's signal to any thread
    that does not block it (torch's), and Python runs the handler in the main thread anyway.
    """
    if not _main_thread():
        yield
        return
    caught = []
    previous = {}
    for sig in SIGNALS:
        if signal.getsignal(sig) is not None:
            previous[sig] = signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in caught:
            _deliver(previous[signum], signum, None)


_exit_hook = False


def _ignore_at_exit() -> None:
    """At interpreter exit, signals that repeats are absorbed for are ignored at the OS level.

    Python sets every signal with a Python handler back to its default action once the atexit
    callbacks have run, so a repeat in the last moments of an interrupted run would kill the
    process (exit status -2 instead of 1). Registered when the first repeat window opens, after
    the libraries' own callbacks, it runs before them.
    """
    global _exit_hook
    if not _exit_hook:
        _exit_hook = True
        atexit.register(_exit_ignoring_repeats)


def _exit_ignoring_repeats() -> None:
    for sig in SIGNALS:
        if isinstance(signal.getsignal(sig), _Repeats):
            signal.signal(sig, signal.SIG_IGN)


def _deliver(handler, signum: int, frame) -> None:
    if callable(handler):
        handler(signum, frame)
    elif handler == signal.SIG_DFL:
        signal.signal(signum, signal.SIG_DFL)
        signal.raise_signal(signum)            # the default action: for SIGTERM, the process ends


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()
