"""Table-driven LARM stepping, for one machine and for a padded batch of machines.

A machine compiles to integer tables indexed by (state, event), xland-minigrid style: no Python
objects on the hot path. Event columns follow :attr:`LARM.events`; one extra column, ``else``,
is last. ``priority[u, e]`` is the position of ``e`` among ``u``'s listed transitions
(:data:`NOT_LISTED` when ``u`` lists no ``e``), so the step rule "the first listed event that
holds fires" is an ``argmin`` over the events that hold. Final states list nothing and loop on
``else`` with reward 0: they are absorbing without a special case.

The step functions are pure and take the array module as ``xp`` (``numpy`` by default,
``jax.numpy`` works unchanged under ``jit``/``vmap``), so environments can step thousands of
machines per call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from harness.errors import HarnessError

from .model import ELSE, LARM

NOT_LISTED = np.iinfo(np.int32).max


@dataclass(frozen=True)
class LARMTables:
    """One compiled machine. ``states[i]`` / ``events[j]`` name the rows / columns."""

    states: tuple[str, ...]
    events: tuple[str, ...]
    initial: int
    next_state: np.ndarray  # int32 [U, E + 1]; column E is else
    reward: np.ndarray  # float32 [U, E + 1]
    priority: np.ndarray  # int32 [U, E]
    final: np.ndarray  # bool [U]
    outgoing: tuple[tuple[int, ...], ...]  # per state, its listed event columns in order

    @property
    def else_column(self) -> int:
        return len(self.events)

    def step(self, u: int, holds: Callable[[int], bool]) -> tuple[int, float, int]:
        """One step, asking ``holds(event_column)`` lazily in listed order (short-circuit):
        the cheap path for one environment whose events are Python predicates."""
        for e in self.outgoing[u]:
            if holds(e):
                return int(self.next_state[u, e]), float(self.reward[u, e]), e
        e = self.else_column
        return int(self.next_state[u, e]), float(self.reward[u, e]), e


class LARMCompileError(HarnessError, ValueError):
    pass


def compile_larm(larm: LARM) -> LARMTables:
    """Tables for ``larm``. Any parsed machine with an initial state compiles; the step rule
    is defined for malformed ones too (undeclared states become rows; shadowed transitions
    are dropped exactly as :meth:`LARM.outgoing` drops them)."""
    if larm.initial_state is None:
        raise LARMCompileError("the machine has no initial state")
    states, events = larm.referenced_states, larm.events
    s_index = {s: i for i, s in enumerate(states)}
    e_index = {e: j for j, e in enumerate(events)}
    n_s, n_e = len(states), len(events)
    next_state = np.repeat(np.arange(n_s, dtype=np.int32)[:, None], n_e + 1, axis=1)
    reward = np.zeros((n_s, n_e + 1), np.float32)
    priority = np.full((n_s, n_e), NOT_LISTED, np.int32)
    final = np.array([s in larm.final_states for s in states], bool)
    rewards = larm.reward_table()
    outgoing = []
    for i, s in enumerate(states):
        listed = []
        if not final[i]:
            for t in larm.outgoing(s):
                col = n_e if t.event == ELSE else e_index[t.event]
                next_state[i, col] = s_index[t.target]
                reward[i, col] = float(rewards.get((s, t.event, t.target), 0))
                if t.event != ELSE:
                    priority[i, col] = len(listed)
                    listed.append(col)
            if not any(t.event == ELSE for t in larm.outgoing(s)):
                reward[i, n_e] = float(rewards.get((s, ELSE, s), 0))
        outgoing.append(tuple(listed))
    return LARMTables(tuple(states), tuple(events), s_index[larm.initial_state], next_state,
                      reward, priority, final, tuple(outgoing))


def machine_values(tables: LARMTables, gamma: float, tol: float = 1e-10,
                   max_iterations: int = 100_000) -> np.ndarray:
    """V*(u): the most discounted machine reward from each state, one transition per step,
    with final states worth 0 (value iteration over the listed transitions and ``else``).
    Potential-based shaping uses Phi = -V* (:func:`potential_rewards`)."""
    if not 0 < gamma < 1:
        raise ValueError(f"gamma = {gamma}: a discount is in (0, 1)")
    u = np.arange(len(tables.states))
    columns = [list(out) + [tables.else_column] for out in tables.outgoing]
    values = np.zeros(len(u))
    for _ in range(max_iterations):
        new = np.array([0.0 if tables.final[i] else max(
            float(tables.reward[i, c]) + gamma * values[tables.next_state[i, c]]
            for c in columns[i]) for i in u])
        if np.max(np.abs(new - values), initial=0.0) < tol:
            return new
        values = new
    raise LARMCompileError(f"machine values did not converge in {max_iterations} iterations")


def potential_rewards(tables: LARMTables, gamma: float) -> np.ndarray:
    """The reward table of potential-based shaping (Ng et al. 1999) with Phi(u) = -V*(u):
    ``gamma * Phi(u') - Phi(u) = V*(u) - gamma * V*(u')`` for every (state, event column).
    Along the machine's best path it pays what the machine pays; any walk's shaped return
    telescopes to V*(u0) (with Phi = 0 where the episode terminates), so it changes no
    optimal policy of the env, and no cycle can be farmed."""
    values = machine_values(tables, gamma)
    return (values[:, None] - gamma * values[tables.next_state]).astype(np.float32)


@dataclass(frozen=True)
class BatchTables:
    """B machines padded to the largest: ``[B, U_max, E_max + 1]``; the else column is
    ``E_max`` for every machine. Padded rows are absorbing, padded events never hold."""

    next_state: np.ndarray  # int32 [B, U, E + 1]
    reward: np.ndarray  # float32 [B, U, E + 1]
    priority: np.ndarray  # int32 [B, U, E]
    final: np.ndarray  # bool [B, U]
    initial: np.ndarray  # int32 [B]
    n_states: np.ndarray  # int32 [B]
    n_events: np.ndarray  # int32 [B]

    @property
    def else_column(self) -> int:
        return self.priority.shape[2]


def stack_tables(tables: Sequence[LARMTables]) -> BatchTables:
    n_b = len(tables)
    u_max = max(len(t.states) for t in tables)
    e_max = max(1, max(len(t.events) for t in tables))  # argmin needs one column at least
    next_state = np.broadcast_to(np.arange(u_max, dtype=np.int32)[None, :, None],
                                 (n_b, u_max, e_max + 1)).copy()  # padding loops in place
    reward = np.zeros((n_b, u_max, e_max + 1), np.float32)
    priority = np.full((n_b, u_max, e_max), NOT_LISTED, np.int32)
    final = np.zeros((n_b, u_max), bool)
    for b, t in enumerate(tables):
        n_u, n_e = len(t.states), len(t.events)
        next_state[b, :n_u, :n_e] = t.next_state[:, :n_e]
        next_state[b, :n_u, e_max] = t.next_state[:, n_e]
        reward[b, :n_u, :n_e] = t.reward[:, :n_e]
        reward[b, :n_u, e_max] = t.reward[:, n_e]
        priority[b, :n_u, :n_e] = t.priority
        final[b, :n_u] = t.final
    return BatchTables(next_state, reward, priority, final,
                       np.array([t.initial for t in tables], np.int32),
                       np.array([len(t.states) for t in tables], np.int32),
                       np.array([len(t.events) for t in tables], np.int32))


def batch_step(next_state, reward, priority, u, holds, xp=np):
    """Step B machines at once: ``u`` [B] current states, ``holds`` [B, E] truth of each
    machine's events (in its own column order). Returns ``(u_next, reward, fired)`` with
    ``fired`` the column that fired (``E`` for else). Pure; ``xp`` may be ``jax.numpy``."""
    next_state, reward, priority = xp.asarray(next_state), xp.asarray(reward), xp.asarray(priority)
    rows = xp.arange(u.shape[0])
    listed = priority[rows, u]  # [B, E]
    candidates = xp.where(holds, listed, NOT_LISTED)
    first = xp.argmin(candidates, axis=1)
    some_holds = candidates[rows, first] < NOT_LISTED
    fired = xp.where(some_holds, first, priority.shape[2])
    return next_state[rows, u, fired], reward[rows, u, fired], fired
