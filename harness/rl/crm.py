"""Counterfactual experience for reward machines (CRM; Toro Icarte et al., JAIR 2022).

One real transition (s, a, s') with the labels of s' says what would have happened in *every*
machine state u: the machine steps u -> u' on those labels, pays R(u, L(s'), u'), and the
transition ends when u' is final (even where the real episode went on, in another state). The
replay (:class:`harness.rl.lean_replay.TransitionReplay`) keeps one compact record per real
transition: the env's observations, its env rewards, and the labels of every event of the
task's machine as a bitmask, one per step of the n-step window. It expands a record to the
(transition, u) pair it samples here, with rewards, ends and z_u from the compiled tables: no
observation is stored once per machine state.

An n-step counterfactual follows its own machine path through the window's labels,
u_0 = u, u_{k+1} = delta(u_k, L(s_{t+k+1})), with the return
sum_k gamma^k (r_env_k + R(u_k, ., u_{k+1})) up to the step where u_{k+1} is final (it ends
there, with that many steps) or to the window's end (it ends if the env terminated there, and
bootstraps from z_{u_n} otherwise).

Counterfactuals start from the machine's real, non-final states: a final state is absorbing
with reward 0, and every transition into one ends, so nothing bootstraps from it.

A counterfactual start u is *consistent* with s when the machine would rest in u on the labels
of s (delta(u, L(s)) = u): a machine that reached u by s would have moved on if an event it
listens to held there. The other pairs are states no episode can be in at s, and where the
agent sees only part of the env they do harm: an event that holds throughout (standing on a
tile, a door open out of view) fires on every action from them, so a policy that cannot tell
them from lived pairs by its observation learns that any action pays. ``crm_consistent`` keeps
only the consistent pairs (the lived state always is one), and none but the lived one where
the env ended the window: the env's reward and end there answer the task state the agent
lived, and an env that tracks the task itself (TileSequence's progress, an env's success)
would have gone on, unpaid, in another. Counterfactuals still take the env's reward of the
steps before, so a dense env reward that depends on the task's progress breaks them.

Sampling uniformly over pairs (CRM as Toro Icarte et al. define it; ARM-FM itself replays no
counterfactuals) makes the state the agent was really in one pair among |U| - 1. ``crm_real``
(a preset hyperparameter) draws that fraction of every batch at the records' real machine
states instead, so a machine with many states does not thin out the experience the agent is
living.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from harness.errors import HarnessError
from harness.larm.runtime import NOT_LISTED, BatchTables, stack_tables

#: The variants counterfactual experience applies to: the policy sees z_u, so the transitions
#: of different machine states are different inputs. Without z_u (no-embedding) they would be
#: one input with several rewards; without a LARM (baseline) there is nothing to expand.
CRM_VARIANTS = ("full", "no-rm-reward")


class CRMError(HarnessError, ValueError):
    """Counterfactual experience that cannot be built (a variant without z_u, an env that does
    not label every event)."""


@dataclass(frozen=True)
class CRMMachines:
    """Every task's compiled machine, padded into one batch, with its z_u rows.

    ``task_ids[b]`` is the task of row ``b``; ``embeddings`` is [B, U, dim] (the variant's:
    what the policy sees); ``use_rm_reward`` is False for ``no-rm-reward``."""

    task_ids: tuple[str, ...]
    tables: BatchTables
    embeddings: np.ndarray
    use_rm_reward: bool
    # [B, U]: what R_RM adds when the env terminates with the machine in a non-final u'
    # (potential shaping's Phi = 0 at termination: gamma V*(u')); zeros without shaping.
    terminal_bonus: np.ndarray | None = None
    # Per task, its state names -> row: the product wrapper's info names the real state
    # (the compiled vector env gives its row already).
    state_index: tuple[dict[str, int], ...] = ()

    @classmethod
    def of(cls, wrappers: Sequence) -> "CRMMachines":
        """From the tasks' product wrappers (:class:`harness.envs.product.LARMWrapper`), which
        must label every event (``all_labels``)."""
        if not wrappers:
            raise CRMError("counterfactual experience needs at least one task")
        for w in wrappers:
            if not w.all_labels:
                raise CRMError(f"task {w.task_id!r}: its env labels only until an event fires; "
                               "counterfactual experience needs all_labels=True")
            if w.variant not in CRM_VARIANTS:
                raise CRMError(f"variant {w.variant}: counterfactual experience applies to "
                               f"{' and '.join(CRM_VARIANTS)} (the policy must see z_u)")
        return cls.build(tuple(w.task_id for w in wrappers), [w.tables for w in wrappers],
                         [w.embeddings for w in wrappers], bool(wrappers[0].use_rm_reward),
                         [None if w.shaping_gamma is None else w.shaping_gamma * w.values
                          for w in wrappers])

    @classmethod
    def build(cls, task_ids: Sequence[str], tables: Sequence, embeddings: Sequence[np.ndarray],
              use_rm_reward: bool, terminal_bonus: Sequence | None = None) -> "CRMMachines":
        """From each task's compiled tables and z_u rows [U, dim] (and, with potential
        shaping, gamma V*(u) per state)."""
        ids = tuple(task_ids)
        if len(set(ids)) != len(ids):
            raise CRMError(f"task ids repeat: {sorted(ids)}")
        u_max = max(len(t.states) for t in tables)
        z = np.zeros((len(ids), u_max, embeddings[0].shape[1]), np.float32)
        bonus = np.zeros((len(ids), u_max), np.float32)
        for b, (t, e) in enumerate(zip(tables, embeddings)):
            z[b, :len(t.states)] = e
            if terminal_bonus is not None and terminal_bonus[b] is not None:
                bonus[b, :len(t.states)] = terminal_bonus[b]
        return cls(ids, stack_tables(list(tables)), z, bool(use_rm_reward), bonus,
                   tuple({name: u for u, name in enumerate(t.states)} for t in tables))

    @property
    def max_states(self) -> int:
        return self.tables.final.shape[1]

    @property
    def starts(self) -> np.ndarray:
        """bool [B, U]: the states a counterfactual starts from (real and non-final)."""
        real = np.arange(self.max_states)[None, :] < self.tables.n_states[:, None]
        return real & ~self.tables.final

    def index(self) -> dict[str, int]:
        return {t: b for b, t in enumerate(self.task_ids)}

    def state_row(self, task: int, state) -> int:
        """The row of ``state`` (a name, or a row already) in task ``task``'s machine; -1 for
        one the machine does not have."""
        if isinstance(state, str):
            return self.state_index[task].get(state, -1)
        u = int(state)
        return u if 0 <= u < int(self.tables.n_states[task]) else -1

    def step(self, task: np.ndarray, u: np.ndarray, labels: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """One machine step of each (task, u) on a label bitmask: (u', R(u, ., u')). The rule
        is the wrapper's: the first listed event that holds fires, else ``else``."""
        t = self.tables
        n_e = t.else_column
        holds = (labels[:, None] >> np.arange(n_e, dtype=np.int64)[None, :]) & 1 == 1
        listed = t.priority[task, u]  # [N, E]
        candidates = np.where(holds, listed, NOT_LISTED)
        first = candidates.argmin(axis=1)
        fired = np.where(candidates[np.arange(len(u)), first] < NOT_LISTED, first, n_e)
        return t.next_state[task, u, fired], t.reward[task, u, fired]

    def resting(self, task: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """bool [N, U]: the states u of each record's machine that its ``labels`` (the labels
        of s) leave at rest, delta(u, L(s)) = u; padded rows are False."""
        n, u_max = len(task), self.max_states
        out = np.zeros((n, u_max), bool)
        for u in range(u_max):
            rows = np.full(n, u, np.int64)
            out[:, u] = self.step(task, rows, labels)[0] == rows
        return out & (np.arange(u_max)[None, :] < self.tables.n_states[task][:, None])

    def expand(self, task: np.ndarray, u: np.ndarray, labels: np.ndarray,
               env_rewards: np.ndarray, steps: np.ndarray, terminated: np.ndarray,
               gamma: float) -> tuple[np.ndarray, ...]:
        """The n-step counterfactuals of N (record, u) pairs: ``labels`` and ``env_rewards``
        are [N, n] (the window, ``steps`` of it filled), ``terminated`` says whether the env
        ended at the window's end. Returns (return, done, n_step, u_end), each [N]."""
        n = len(u)
        ret = np.zeros(n, np.float64)
        done = np.zeros(n, bool)
        used = np.zeros(n, np.int64)
        rm = 1.0 if self.use_rm_reward else 0.0
        for k in range(labels.shape[1]):
            active = (k < steps) & ~done
            if not active.any():
                break
            u_next, r_rm = self.step(task, u, labels[:, k])
            ret += np.where(active, gamma ** k * (env_rewards[:, k] + rm * r_rm), 0.0)
            u = np.where(active, u_next, u)
            used = np.where(active, k + 1, used)
            done |= active & self.tables.final[task, u]
        ended = terminated.astype(bool) & ~done  # the env ended the window, not the machine
        if self.terminal_bonus is not None:
            ret += np.where(ended, gamma ** (used - 1) * rm * self.terminal_bonus[task, u], 0.0)
        done |= ended
        return ret.astype(np.float32), done, used, u
