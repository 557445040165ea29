"""The paper's hyperparameter tables (appendix, Hyperparameters) as named presets: how a
preset is looked up, overridden and checked, and turned into an RLlib 2.61 (new API stack)
config. The tables themselves, their bounds and their RLlib translation are the algorithms'
(:mod:`harness.rl.algos`: ``dqn``, ``rainbow``, ``ppo`` and ``ppo-xland``, ``sac``).

- Every preset has ``intrinsic_reward`` (none, icm, rnd or disagreement:
  :mod:`harness.rl.intrinsic`) and ``intrinsic_coef``; only the SAC table names one (RND,
  0.01). ``--intrinsic`` and ``--intrinsic-coef`` override them.
- An override (``--hp KEY=VALUE``, a YAML file, a submission's policy.json) must name a key the
  preset has, of its type, within the algorithm's bounds.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from harness import families

from . import algos
from .algos import PresetError

#: What ``--intrinsic`` takes (harness.rl.intrinsic: the exploration bonus).
INTRINSICS = ("none", "icm", "rnd", "disagreement")
#: Every algorithm's presets, by name.
PRESETS: Mapping[str, Mapping[str, Any]] = algos.all_presets()
#: Hyperparameters that take one of a few words.
CHOICES = {"intrinsic_reward": INTRINSICS}
BOOL_WORDS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def bool_word(value: Any) -> bool | None:
    """``value`` as a bool: itself, or one of :data:`BOOL_WORDS` ("--hp x=false" arrives as
    a string, and bool("false") is True); None for anything else."""
    return value if isinstance(value, bool) else BOOL_WORDS.get(str(value).strip().lower())


def presets_of(algo: str) -> tuple[str, ...]:
    """The presets an algo's modules may be built from (its own, and per-family ones)."""
    return tuple(dict.fromkeys(f.preset(algo) for f in families.all_families()))


def preset(name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The named preset with ``overrides`` (from the CLI or a YAML file) applied; an override
    of a key the preset does not have is an error naming it."""
    if name not in PRESETS:
        raise PresetError(f"unknown preset {name!r}; use {', '.join(PRESETS)}")
    owner = algos.owner(name)
    out = dict(PRESETS[name])
    for key, value in (overrides or {}).items():
        if key not in out:
            raise PresetError(f"preset {name}: no hyperparameter {key!r}; it has "
                              f"{', '.join(sorted(out))}")
        kind = type(out[key])
        if kind is bool:
            word = bool_word(value)
            if word is None:
                raise PresetError(f"preset {name}: {key} must be true or false, not {value!r}")
            value = word
        elif key in CHOICES:
            value = str(value).strip().lower()
            if value not in CHOICES[key]:
                raise PresetError(f"preset {name}: {key} must be one of "
                                  f"{', '.join(CHOICES[key])}, not {value!r}")
        elif kind in (int, float):
            try:
                number = float(value)
                if not math.isfinite(number) or isinstance(value, bool):
                    raise ValueError("not finite")
                value = int(number) if kind is int else number
                if kind is int and value != number:
                    raise ValueError("not whole")
            except (TypeError, ValueError, OverflowError):
                raise PresetError(f"preset {name}: {key} must be a finite "
                                  f"{'whole number' if kind is int else 'number'}, not "
                                  f"{value!r}") from None
        bound = owner.bound(key)
        if bound is not None and not bound[0] <= value <= bound[1]:
            low, high = bound
            raise PresetError(f"preset {name}: {key} = {value!r} is out of bounds "
                              f"[{low:g}, {high:g}]")
        out[key] = value
    return out


def rllib_config(name: str, total_timesteps: int | None = None,
                 overrides: Mapping[str, Any] | None = None):
    """An RLlib AlgorithmConfig (no env, no module yet) carrying the preset's values."""
    p = preset(name, overrides)
    return algos.owner(name).rllib_config(name, p, int(total_timesteps or p["total_timesteps"]))


__all__ = ["BOOL_WORDS", "CHOICES", "INTRINSICS", "PRESETS", "PresetError", "bool_word",
           "preset", "presets_of", "rllib_config"]
