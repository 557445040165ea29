"""What an algorithm is to the harness: an :class:`Algorithm` object, registered by name.

``--algo NAME`` (and a policy's ``algo``) means ``algos.get(NAME)``. Each object owns its
presets (the paper's table, and the family-specific ones a family asks for with
``Family.presets``), the bounds of their sizes, the RLlib config a preset becomes, the catalog
that gives RLlib's modules the product encoder, its traits (a Q-learner: greedy, an evaluation
epsilon applies; a replaying learner: counterfactual experience applies; a recurrent module),
its env-runner defaults and batch rule, and its part of a run folder's name. No module outside
``harness/rl/algos/`` compares an algorithm's name (tests/test_layout.py); it asks the object.

Adding an algorithm is one module here (a subclass, registered); docs/layout.md's "Adding an
algorithm" walks through it.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar, Mapping

from harness.errors import HarnessError

#: The tables without an exploration bonus; the coefficient is the SAC table's, for --intrinsic.
#: intrinsic_decay: the bonus's weight shrinks by this factor per learning call (0: never).
NO_INTRINSIC = {"intrinsic_reward": "none", "intrinsic_coef": 0.01, "intrinsic_decay": 0.0}
#: The replaying learners' counterfactual mix (with --crm): the fraction of each batch drawn at
#: the machine state the agent was in, the rest uniformly over (transition, state) pairs. 0 is
#: uniform CRM as Toro Icarte et al. define it (harness.rl.crm).
#: crm_consistent: counterfactuals start only from the machine states the labels of s leave
#: at rest (harness.rl.crm: the states the agent could be in at s); False is uniform CRM.
CRM_MIX = {"crm_real": 0.0, "crm_consistent": False}

#: Bounds every algorithm's presets share. A submission's policy.json is untrusted: a negative
#: or zero learning rate trains nothing (or ascends), a discount past 1 diverges, and a step
#: count past 2**62 is no budget.
COMMON_BOUNDS: dict[str, tuple[float, float]] = {
    "lr": (1e-12, 10),
    "gamma": (0, 1),
    "total_timesteps": (1, 2**62),
    "intrinsic_coef": (0, 1e6),
    "intrinsic_decay": (0, 0.999999),
}
#: Bounds of the replaying learners' keys (DQN, Rainbow, SAC): a buffer of 2**27 transitions
#: is already tens of GB.
REPLAY_BOUNDS: dict[str, tuple[float, float]] = {
    "batch_size": (1, 1 << 16),
    "buffer_size": (1, 1 << 27),
    "learning_starts": (0, 2**62),
    "tau": (0, 1),
    "crm_real": (0, 1),
}


class PresetError(HarnessError, ValueError):
    """A preset or hyperparameter that cannot be used; the message names the key."""


class AlgorithmError(HarnessError, ValueError):
    """An algorithm name the harness does not have; the message lists the ones it has."""


class Algorithm:
    """One algorithm ``--algo`` takes. A subclass sets the class attributes and builds its
    RLlib config in :meth:`rllib_config`; the rest has defaults."""

    name: ClassVar[str]
    title: ClassVar[str]
    #: Its presets, its own (named like the algorithm) first: name -> the table's values.
    presets: ClassVar[Mapping[str, Mapping[str, Any]]]
    #: Bounds of its presets' numbers past COMMON_BOUNDS (a spec may ask for them).
    bounds: ClassVar[Mapping[str, tuple[float, float]]] = {}
    #: Rows of its paper table that RLlib's new stack lacks (said in the docs and the notes).
    unsupported: ClassVar[tuple[str, ...]] = ()
    #: Its policy is the argmax of Q: it acts greedily, and an evaluation epsilon applies.
    q_learner: ClassVar[bool] = False
    #: It replays transitions (the lean off-policy step): counterfactual experience applies.
    replays: ClassVar[bool] = False
    #: Its replay is uniform, so CRM's real-state mix (crm_real) applies; prioritized replay
    #: draws every pair by its priority.
    uniform_replay: ClassVar[bool] = True
    #: Its module may carry memory (a GRU after the encoder: the preset's ``memory``).
    recurrent: ClassVar[bool] = False
    #: What a ``harness run`` budget changes in its presets: budget -> preset -> overrides.
    budget_hp: ClassVar[Mapping[str, Mapping[str, Mapping[str, Any]]]] = {}

    # -- presets ---------------------------------------------------------------------------
    def bound(self, key: str) -> tuple[float, float] | None:
        return self.bounds.get(key) or COMMON_BOUNDS.get(key)

    def rllib_config(self, preset: str, p: Mapping[str, Any], total: int):
        """An RLlib AlgorithmConfig (no env, no module yet) carrying preset ``preset``'s
        checked values ``p`` for a run of ``total`` env steps."""
        raise NotImplementedError

    def catalog(self) -> type:
        """The RLlib catalog that gives its default module the product encoder."""
        raise NotImplementedError

    # -- traits ----------------------------------------------------------------------------
    def final_epsilon(self, p: Mapping[str, Any]) -> float:
        """The exploration epsilon its training ended at (a Q-learner's ``epsilon_end``), the
        field's evaluation epsilon for it; 0 for a learner that samples its own distribution."""
        return float(p["epsilon_end"]) if self.q_learner else 0.0

    def epsilon_applies(self, epsilon: float) -> bool:
        """Whether its policy can be evaluated with ``epsilon``: a probability, above 0 only
        for a Q-learner."""
        return 0.0 <= epsilon <= 1.0 and (epsilon == 0 or self.q_learner)

    # -- runs ------------------------------------------------------------------------------
    def default_env_runners(self, vectorized: bool) -> int:
        """Remote env runners when a run names none (0: sample in the learner's process)."""
        return 0

    def runner_settings(self, config, vectorized: bool) -> dict[str, Any]:
        """Its env-runner settings past the preset's: ``num_envs_per_env_runner`` (the default
        when ``--num-envs`` is not given) and what else a vector env asks of it."""
        return {"num_envs_per_env_runner": config.num_envs_per_env_runner}

    def fit_batch(self, config, num_envs: int) -> str | None:
        """Keep its batch rule when the run has ``num_envs`` envs, not the preset's; returns
        why it cannot (None: it fits)."""
        return None

    def folder_suffix(self, overrides: Mapping[str, Any]) -> str:
        """Its part of a run folder's name after the run's own (``-crm``, ``-potential``): a
        suffix for every override that makes another run rather than another setting of this
        one. Another exploration bonus is another run."""
        own = self.presets[self.name]["intrinsic_reward"]
        bonus = str(overrides.get("intrinsic_reward", own)).lower()
        return f"-{bonus}" if bonus != own else ""

    def __repr__(self) -> str:
        return f"<Algorithm {self.name}>"


_REGISTRY: dict[str, Algorithm] = {}


def register(cls: type[Algorithm]) -> type[Algorithm]:
    """Class decorator: one instance of ``cls`` under ``cls.name``."""
    if cls.name in _REGISTRY:
        raise AlgorithmError(f"algorithm {cls.name!r} is registered twice")
    if next(iter(cls.presets)) != cls.name:
        raise AlgorithmError(f"algorithm {cls.name!r}: its own preset comes first, by its name")
    _REGISTRY[cls.name] = cls()
    return cls


def get(name: str) -> Algorithm:
    """The algorithm called ``name``; an error lists the ones there are."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise AlgorithmError(
            f"unknown algorithm {name!r}; use one of {', '.join(names())}"
        ) from None


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def all_algorithms() -> tuple[Algorithm, ...]:
    return tuple(_REGISTRY.values())


def where(trait: str) -> tuple[str, ...]:
    """The names of the algorithms with ``trait`` (``"q_learner"``, ``"replays"``): for a
    message that says which would do."""
    return tuple(a.name for a in _REGISTRY.values() if getattr(a, trait))


def owner(preset: str) -> Algorithm:
    """The algorithm a preset belongs to."""
    for algo in _REGISTRY.values():
        if preset in algo.presets:
            return algo
    raise AlgorithmError(f"unknown preset {preset!r}; use {', '.join(all_presets())}")


def all_presets() -> dict[str, Mapping[str, Any]]:
    """Every preset of every algorithm, by name."""
    return {name: p for algo in _REGISTRY.values() for name, p in algo.presets.items()}


def intrinsic(p: Mapping[str, Any]) -> dict[str, Any]:
    """The exploration bonus's keys of a preset, as the lean steps' ``lean()`` takes them."""
    return {k: p[k] for k in ("intrinsic_reward", "intrinsic_coef", "intrinsic_decay")}


def one_core() -> bool:
    """Whether this machine has no second core for a remote env runner."""
    return (os.cpu_count() or 1) < 2
