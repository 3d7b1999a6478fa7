"""The two kinds of failure the CLI tells apart, and the exit codes they map to.

A `UserError` is the user's to fix (a bad recipe, a missing file, a malformed input file):
the CLI prints its message on one line per problem and exits 2, without a traceback.
A `RunFailure` is the run's own failure (a failed accuracy gate, an interrupted training):
the CLI prints it and exits 1; so is a figure that would count nothing (`require_measured`).
Anything else is a bug and keeps its traceback.
"""

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


class UserError(Exception):
    """A mistake in what the user gave us; `problems` holds one line per problem."""

    def __init__(self, *problems: str):
        self.problems = [p for p in problems if p]
        super().__init__("\n".join(self.problems))


class RunFailure(Exception):
    """The run itself failed (for example an accuracy gate); the message is one line."""


def require_measured(count: int, what: str) -> None:
    """A figure over nothing (accuracy 0/0, mAP without boxes) is no figure: a RunFailure when
    `count` is 0, saying in `what` what there was nothing of and why."""
    if count == 0:
        raise RunFailure(f"nothing measured: {what}")
