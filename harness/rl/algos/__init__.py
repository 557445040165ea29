"""The algorithms ``--algo`` takes, one module each; :func:`get` gives the registered object.

Adding an algorithm is one module here (an :class:`Algorithm` subclass, registered);
docs/layout.md's "Adding an algorithm" walks through it.
"""

from .base import (
    Algorithm,
    AlgorithmError,
    PresetError,
    all_algorithms,
    all_presets,
    get,
    names,
    owner,
    register,
    where,
)
from . import dqn, ppo, sac  # noqa: E402,F401 - registration order is --algo's help order

__all__ = [
    "Algorithm",
    "AlgorithmError",
    "PresetError",
    "all_algorithms",
    "all_presets",
    "get",
    "names",
    "owner",
    "register",
    "where",
]
