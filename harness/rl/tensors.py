"""Nested numpy <-> torch helpers for the lean training steps (observations are dicts)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch


def map_nested(value: Any, fn: Callable) -> Any:
    """``fn`` applied to every leaf of a (possibly nested) dict."""
    if isinstance(value, dict):
        return {k: map_nested(v, fn) for k, v in value.items()}
    return fn(value)


def to_torch(value: Any, device) -> Any:
    """Arrays (or dicts of them) as tensors on ``device``; read-only arrays (JAX's outputs
    are read-only views) are copied first, since torch needs writable memory."""
    def one(a):
        a = np.ascontiguousarray(a)
        return torch.from_numpy(a if a.flags.writeable else a.copy()).to(device)
    return map_nested(value, one)
