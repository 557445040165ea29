"""The ``harness`` command line, one module per command group. Each command parses its
options, calls one library function and renders what it returns; errors are caught in one
place (:class:`~harness.cli.common.HarnessGroup`)."""

import os

# XLand's and Craftax's steps (with the lifted labeling functions) compile with JAX in every
# process that runs them, seconds each; kept on disk, a repeated command and every Ray worker
# after the first load them instead (a second Craftax evaluation: 50 s against 99 s). An
# exported JAX_COMPILATION_CACHE_DIR wins. Set here, before Ray starts: its workers inherit it.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "armfm-harness", "jax"))

from .common import app  # noqa: E402

# Imported for their commands, in the order `harness --help` lists them.
from . import larm, tasksets, generate, train, evaluate, leaderboard, run, sweep  # noqa: E402,F401,I001


def main() -> None:  # pragma: no cover - console entry
    app()


__all__ = ["app", "main"]
