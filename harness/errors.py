"""The root of the harness's own errors.

A :class:`HarnessError` is a problem with what the user gave (a task set, a config, a model's
answer that cannot be kept, a submission, a store): its message names the place and the
problem, and the CLI prints it as one line with its ``exit_code``. Any other exception is a bug
in the harness and keeps its traceback.
"""

from __future__ import annotations


class HarnessError(Exception):
    """A user-facing error: ``str(e)`` is the message, ``exit_code`` what the CLI exits with."""

    exit_code: int = 2

    def __init__(self, message: str = "", exit_code: int | None = None):
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code
