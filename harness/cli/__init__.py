"""The ``harness`` command line, one module per command group. Each command parses its
options, calls one library function and renders what it returns; errors are caught in one
place (:class:`~harness.cli.common.HarnessGroup`)."""

from .common import app

# Imported for their commands, in the order `harness --help` lists them.
from . import larm, tasksets, generate, train, evaluate, leaderboard, run, sweep  # noqa: E402,F401,I001


def main() -> None:  # pragma: no cover - console entry
    app()


__all__ = ["app", "main"]
