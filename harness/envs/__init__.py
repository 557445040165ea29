"""Environments: product-MDP wrappers and the families (MiniGrid, XLand-MiniGrid, Meta-World,
Craftax)."""

from harness.errors import HarnessError


class UnsupportedEnvError(HarnessError, ValueError):
    """An env id or task no family here can build; the message names it."""


class SolverError(RuntimeError):
    """A scripted solver found no solution of an episode (internal: callers try another)."""
