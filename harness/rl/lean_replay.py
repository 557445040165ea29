"""The lean off-policy training step that DQN, Rainbow and SAC share
(:class:`LeanReplayStep`), its config keys (:class:`LeanStepConfig`) and its replay
(:class:`TransitionReplay`). It reads only what the three have in common: a replay of
transitions, ``Learner._update`` on a batch, target updates after; each algorithm's own learner
and config are in :mod:`harness.rl.lean_dqn` and :mod:`harness.rl.lean_sac`.

- a transition ring buffer in numpy with n-step returns formed as transitions arrive and
  proportional prioritized replay on a sum tree; each distinct z_u is stored once and
  transitions keep its index, so a 1M-transition MiniGrid buffer takes about 300 MB instead
  of 3.4 GB; with counterfactual experience (``--crm``) every record stands for one transition
  per machine state (:mod:`harness.rl.crm`);
- the batch goes straight to ``Learner._update`` as tensors (no connector pipeline), and the
  learner's metrics are reduced once per training step, not per update;
- with a local env runner (``num_env_runners=0``, the default on XLand) the runner acts with the
  learner's own module, so there is no weight copy at all;
- with remote runners, sampling overlaps learning: while this process learns on one sample the
  runners already collect the next, acting with the weights of one training step before (the
  same staleness as Ape-X style actors; the updates per sampled step are unchanged).

With an exploration bonus (``--intrinsic``, :mod:`harness.rl.intrinsic`) each replayed batch's
rewards get the bonus of its transitions (for n-step ones, of the window's first and last
observations) and the bonus module learns one step on the batch.

The update ratio is the paper's: ``training_intensity`` replayed transitions per sampled one.
Prioritized replay's beta is annealed from beta0 to 1 over the run, as "beta0" in the paper's
table implies (RLlib keeps it fixed). The replay buffer is not part of a checkpoint; a resumed
run refills it before learning again.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict, deque
from typing import Any, Self

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.algorithms.dqn.dqn_learner import DQNLearner
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import TargetNetworkAPI
from ray.rllib.utils.metrics import (ENV_RUNNER_RESULTS, LAST_TARGET_UPDATE_TS,
                                     LEARNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME,
                                     NUM_ENV_STEPS_TRAINED_LIFETIME, NUM_TARGET_UPDATES)

from .crm import CRMError, CRMMachines
from .encoders import is_product_space
from .intrinsic import IntrinsicError, intrinsic_of
from .tensors import to_torch

#: The per-update TD error a learner logs for prioritized replay's priorities.
TD_ERROR_KEY = "td_error"
logger = logging.getLogger(__name__)


class SumTree:
    """Proportional sampling over ``capacity`` priorities, vectorised over a batch."""

    def __init__(self, capacity: int):
        self.depth = max(1, int(capacity - 1).bit_length())
        self.size = 1 << self.depth
        self.tree = np.zeros(2 * self.size, np.float64)

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def update(self, index: np.ndarray, priority: np.ndarray) -> None:
        node = np.asarray(index, np.int64) + self.size
        self.tree[node] = priority
        # Every leaf is at the same depth, so each pass is one level. A repeated node is
        # written twice with the same sum, which is cheaper than deduplicating each level.
        for _ in range(self.depth):
            node >>= 1
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` leaf indices, stratified: one from each of n equal slices of the mass."""
        mass = (np.arange(n) + rng.random(n)) * (self.total / n)
        node = np.ones(n, np.int64)
        while node[0] < self.size:
            left = self.tree[2 * node]
            right = mass > left
            mass = np.where(right, mass - left, mass)
            node = 2 * node + right
        return node - self.size


class TransitionReplay:
    """n-step transitions from RLlib episode chunks, in preallocated numpy arrays.

    Chunks of the same episode (same ``id_``) continue each other: the last observation of a
    chunk is the first of the next. A transition is emitted once n rewards are known, or at the
    episode's end with the rewards left (``n_step`` then says how many); a truncated episode is
    bootstrapped, a terminated one is not.

    With ``crm`` (:class:`harness.rl.crm.CRMMachines`) a record also keeps, per step of its
    window, the env reward and every event's labels (from the episode's infos), and sampling
    draws (record, machine state) pairs, each expanded to its counterfactual transition; the
    returned indices are then the pairs' leaves (record * max_states + u). ``crm_real`` of
    every uniform batch is drawn at its records' real machine states (from the infos'
    ``larm_state``), the rest uniformly over pairs. With ``crm_consistent`` a record expands
    only to the states consistent with its s (:meth:`CRMMachines.resting` on the labels of s,
    from the info before the step; the lived state always, and only it where the env ended).
    """

    def __init__(self, observation_space: gym.Space, capacity: int, n_step: int = 1,
                 gamma: float = 0.99, alpha: float | None = None, seed: int = 0,
                 crm: CRMMachines | None = None, action_space: gym.Space | None = None,
                 crm_real: float = 0.0, crm_consistent: bool = False):
        self.capacity, self.n_step, self.gamma, self.alpha = int(capacity), n_step, gamma, alpha
        self.product = is_product_space(observation_space)
        if crm is not None and not self.product:
            raise CRMError("counterfactual experience needs the product observation (obs, z_u)")
        if not 0.0 <= crm_real <= 1.0:
            raise CRMError(f"crm_real = {crm_real}: the fraction of a batch drawn at the real "
                           "machine state lies in [0, 1]")
        if crm_real > 0 and alpha is not None:
            raise CRMError(f"crm_real = {crm_real}: it mixes uniform batches (DQN, SAC); "
                           "prioritized replay (Rainbow) draws every pair by its priority")
        self.crm, self.crm_real, self.crm_consistent = crm, float(crm_real), bool(crm_consistent)
        obs_space = observation_space["obs"] if self.product else observation_space
        shape, dtype = (self.capacity, *obs_space.shape), obs_space.dtype
        self.obs, self.next_obs = np.zeros(shape, dtype), np.zeros(shape, dtype)
        if self.product and crm is None:  # z_u: an index into self.larm_table
            self.larm_table: list[np.ndarray] = []
            self._larm_ids: dict[bytes, int] = {}
            self.larm = np.zeros(self.capacity, np.int32)
            self.next_larm = np.zeros(self.capacity, np.int32)
        if action_space is None or isinstance(action_space, gym.spaces.Discrete):
            self.actions = np.zeros(self.capacity, np.int64)
        else:  # a Box (SAC): the action vector as it is
            self.actions = np.zeros((self.capacity, *action_space.shape), action_space.dtype)
        self.rewards = np.zeros(self.capacity, np.float32)
        self.terminated = np.zeros(self.capacity, np.float32)
        self.steps = np.zeros(self.capacity, np.float32)
        if crm is not None:  # the compact record: task, and per window step labels, r_env
            self.task = np.zeros(self.capacity, np.int32)
            self.real_u = np.zeros(self.capacity, np.int32)  # the machine state lived in
            self.labels = np.zeros((self.capacity, n_step), np.int64)
            self.env_rewards = np.zeros((self.capacity, n_step), np.float32)
            self._task_index = crm.index()
            self._starts = crm.starts  # [B, U]: the non-final states of each task's machine
            # [capacity, U]: the pairs (record, u) each record expands to
            self.pairs = np.zeros((self.capacity, crm.max_states), bool)
            self._pairs = 0  # how many pairs the stored records expand to
        # One priority per (record, machine state) under CRM, per record otherwise.
        leaves = self.capacity * (crm.max_states if crm is not None else 1)
        self.tree = SumTree(leaves) if alpha is not None else None
        self.max_priority = 1.0
        self.rng = np.random.default_rng(seed)
        self.cursor = self.count = 0
        self._pending: dict[str, deque] = defaultdict(deque)
        # the new records' leaves and priorities, written to the tree once per add_episodes
        self._fresh: list[tuple[np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return self.count

    def _larm_id(self, z: np.ndarray) -> int:
        key = z.tobytes()
        if key not in self._larm_ids:
            self._larm_ids[key] = len(self.larm_table)
            self.larm_table.append(np.array(z, np.float32))
            self._table = np.stack(self.larm_table)  # stacked once per new z_u, not per sample
        return self._larm_ids[key]

    def _split(self, observations) -> tuple[np.ndarray, list[int] | None]:
        if not self.product:
            return np.asarray(observations), None
        if self.crm is not None:  # z_u comes from (task, u) at sampling
            return np.asarray(observations["obs"]), None
        return np.asarray(observations["obs"]), [self._larm_id(z) for z in observations["larm"]]

    def add_episodes(self, episodes) -> int:
        """Adds every transition that became complete; returns how many env steps were read."""
        steps = 0
        for episode in episodes:
            actions = np.asarray(episode.get_actions())
            if len(actions) == 0:
                continue
            steps += len(actions)
            obs, larm = self._split(episode.get_observations())
            rewards = np.asarray(episode.get_rewards(), np.float32)
            labels = self._labels(episode) if self.crm is not None else None
            pending = self._pending[episode.id_]
            last = len(actions) - 1
            for t in range(len(actions)):
                pending.append((t, obs[t], None if larm is None else larm[t], actions[t],
                                rewards[t], None if labels is None else labels[t]))
                if len(pending) == self.n_step:  # obs[t + 1] may be the terminal one
                    self._emit(pending, obs[t + 1], larm and larm[t + 1],
                               t == last and episode.is_terminated)
            if episode.is_done:
                while pending:
                    self._emit(pending, obs[-1], larm and larm[-1], episode.is_terminated)
                del self._pending[episode.id_]
        if self._fresh:
            leaves, priorities = zip(*self._fresh)
            self.tree.update(np.concatenate(leaves), np.concatenate(priorities))
            self._fresh.clear()
        return steps

    def _labels(self, episode) -> list[tuple]:
        """Per step t of an episode chunk: (labels of s_{t+1}, r_env of step t, task row, the
        machine state at s_t: -1 where the infos do not say and ``crm_real`` is 0, and with
        ``crm_consistent`` the states the labels of s_t leave at rest, bool [U]: the labels
        read 0 where the info before the step has none)."""
        out, before_labels = [], []
        infos = episode.get_infos()
        for t, info in enumerate(infos[1:]):
            if not isinstance(info, dict) or "larm_labels" not in info:
                raise CRMError(f"step {t} of an episode: its info has no larm_labels; "
                               "counterfactual experience needs envs made with all_labels=True")
            task = self._task_index.get(info.get("task_id"))
            if task is None:
                raise CRMError(f"step {t} of an episode: task {info.get('task_id')!r} is not "
                               f"one of the machines' ({', '.join(self.crm.task_ids[:5])})")
            before = infos[t] if isinstance(infos[t], dict) else {}
            u = self.crm.state_row(task, before["larm_state"]) if "larm_state" in before else -1
            if u < 0 and self.crm_real > 0:
                raise CRMError(f"step {t} of an episode (task {self.crm.task_ids[task]!r}): "
                               f"machine state {before.get('larm_state')!r} is not one of its "
                               "machine's; crm_real needs the real state in every info")
            out.append((int(info["larm_labels"]), float(info["reward_env"]), task, u, None))
            before_labels.append(int(before.get("larm_labels", 0)))
        if self.crm_consistent and out:  # one vectorized machine step for the whole chunk
            rest = self.crm.resting(np.array([o[2] for o in out]), np.array(before_labels))
            out = [o[:4] + (row,) for o, row in zip(out, rest)]
        return out

    def _emit(self, pending: deque, next_obs, next_larm, terminated: bool) -> None:
        _, obs, larm, action, _, extra = pending[0]
        ret = sum(self.gamma ** k * item[4] for k, item in enumerate(pending))
        i = self.cursor
        self.obs[i], self.next_obs[i] = obs, next_obs
        if self.product and self.crm is None:
            self.larm[i], self.next_larm[i] = larm, next_larm
        self.actions[i], self.rewards[i] = action, ret
        self.terminated[i], self.steps[i] = float(terminated), len(pending)
        if self.crm is None:
            if self.tree is not None:
                self._fresh.append((np.array([i]), np.array([self.max_priority ** self.alpha])))
        else:
            self._emit_record(i, extra[2], extra[3], extra[4], [item[5] for item in pending],
                              terminated)
        self.cursor = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)
        pending.popleft()

    def _emit_record(self, i: int, task: int, real_u: int, resting: np.ndarray | None,
                     window: list[tuple], terminated: bool) -> None:
        """Slot ``i``'s CRM record; its pairs (i, u) get the max priority, its padded and
        final states (and, with ``crm_consistent``, its inconsistent ones) none."""
        if self.count == self.capacity:  # overwriting a record: its pairs leave
            self._pairs -= int(self.pairs[i].sum())
        self.task[i], self.real_u[i] = task, real_u
        self.labels[i], self.env_rewards[i] = 0, 0.0
        for k, (labels, reward_env, *_) in enumerate(window):
            self.labels[i, k], self.env_rewards[i, k] = labels, reward_env
        starts = self._starts[task].copy()
        if self.crm_consistent:
            # Where the env ended the window, its reward and its end answer the lived state:
            # an env that keeps task state of its own (TileSequence's progress) would have
            # gone on, unpaid, in another, so those records keep their lived pair only.
            starts &= resting & (not terminated)
            if real_u >= 0:
                starts[real_u] = self._starts[task, real_u]
        self.pairs[i] = starts
        self._pairs += int(starts.sum())
        if self.tree is not None:
            u_max = len(starts)
            self._fresh.append((np.arange(i * u_max, (i + 1) * u_max),
                                np.where(starts, self.max_priority ** self.alpha, 0.0)))

    def sample(self, batch_size: int, beta: float = 0.4) -> tuple[np.ndarray, dict[str, Any]]:
        """(indices, a batch of numpy arrays in RLlib's column names)."""
        if self.crm is not None:
            return self._sample_crm(batch_size, beta)
        if self.tree is None:
            index = self.rng.integers(self.count, size=batch_size)
            weights = np.ones(batch_size, np.float32)
        else:
            index = np.minimum(self.tree.sample(batch_size, self.rng), self.count - 1)
            p = self.tree.tree[index + self.tree.size] / self.tree.total
            weights = (self.count * p) ** -beta
            weights = (weights / weights.max()).astype(np.float32)
        obs, next_obs = self.obs[index], self.next_obs[index]
        if self.product:
            table = self._table
            obs = {"obs": obs, "larm": table[self.larm[index]]}
            next_obs = {"obs": next_obs, "larm": table[self.next_larm[index]]}
        return index, {Columns.OBS: obs, Columns.NEXT_OBS: next_obs,
                       Columns.ACTIONS: self.actions[index],
                       Columns.REWARDS: self.rewards[index],
                       Columns.TERMINATEDS: self.terminated[index],
                       "n_step": self.steps[index], "weights": weights}

    def _sample_pairs(self, batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(record, u, importance weight before beta) for ``batch_size`` pairs: uniform over
        the stored pairs, or in proportion to their priorities."""
        u_max = self.crm.max_states
        if self.tree is None:  # uniform over pairs: draw (record, slot), keep real starts
            i, u = np.empty(0, np.int64), np.empty(0, np.int64)
            if self.crm_real > 0:  # the lived pairs first (a final lived state has none)
                ci = self.rng.integers(self.count, size=int(round(self.crm_real * batch_size)))
                cu = self.real_u[ci].astype(np.int64)
                keep = (cu >= 0) & self.pairs[ci, np.maximum(cu, 0)]
                i, u = ci[keep], cu[keep]
            if self._pairs == 0:  # no draw below could ever be kept
                raise CRMError(f"none of the {self.count} stored records has a counterfactual "
                               "pair (every lived state final, no consistent start)")
            while len(i) < batch_size:
                need = 2 * (batch_size - len(i)) + 8
                ci, cu = self.rng.integers(self.count, size=need), self.rng.integers(u_max,
                                                                                    size=need)
                keep = self.pairs[ci, cu]
                i, u = np.concatenate([i, ci[keep]]), np.concatenate([u, cu[keep]])
            return i[:batch_size], u[:batch_size], np.ones(batch_size)
        leaf = self.tree.sample(batch_size, self.rng)
        i, u = np.minimum(leaf // u_max, self.count - 1), leaf % u_max
        # Rounding can land the mass on an empty leaf: take that record's first start instead.
        bad = ~self.pairs[i, u]
        u[bad] = self.pairs[i[bad]].argmax(axis=1)
        p = self.tree.tree[i * u_max + u + self.tree.size] / self.tree.total
        return i, u, self._pairs * np.maximum(p, 1e-12)

    def _sample_crm(self, batch_size: int, beta: float) -> tuple[np.ndarray, dict[str, Any]]:
        i, u, scale = self._sample_pairs(batch_size)
        task = self.task[i]
        ret, done, steps, u_end = self.crm.expand(task, u, self.labels[i], self.env_rewards[i],
                                                  self.steps[i].astype(np.int64),
                                                  self.terminated[i] > 0, self.gamma)
        weights = scale ** -beta if self.tree is not None else scale
        z = self.crm.embeddings
        obs = {"obs": self.obs[i], "larm": z[task, u]}
        next_obs = {"obs": self.next_obs[i], "larm": z[task, u_end]}
        index = i * self.crm.max_states + u  # the pair's leaf, for its priority
        return index, {Columns.OBS: obs, Columns.NEXT_OBS: next_obs,
                       Columns.ACTIONS: self.actions[i], Columns.REWARDS: ret,
                       Columns.TERMINATEDS: done.astype(np.float32),
                       "n_step": steps.astype(np.float32),
                       "weights": (weights / weights.max()).astype(np.float32)}

    def update_priorities(self, index: np.ndarray, td_error: np.ndarray) -> None:
        if self.tree is None:
            return
        priority = np.abs(np.asarray(td_error, np.float64)) + 1e-6
        self.max_priority = max(self.max_priority, float(priority.max()))
        self.tree.update(index, priority ** self.alpha)


class LeanLearner:
    """The per-update costs the lean DQN and SAC learners share, made flat (a mixin before
    RLlib's learner class):

    - one fused finiteness check of all gradients, where RLlib checks each parameter twice
      (1.3 ms an update on Rainbow's module; 6 ms of SAC's 177 ms env step under cProfile);
      an update whose gradients are not finite is skipped;
    - the target networks' update in place: RLlib's ``DQNLearner.after_gradient_based_update``
      (every ``target_network_update_freq`` env steps, Polyak's average with ``tau``, its
      counters) with one ``lerp_`` over the tensors, where RLlib builds a new state dict and
      loads it (5 ms of SAC's env step, where the targets follow every update).
    """

    def apply_gradients(self, gradients_dict) -> None:
        grads = [g for g in gradients_dict.values() if g is not None]
        if grads and not bool(torch.isfinite(torch.stack(torch._foreach_norm(grads))).all()):
            logger.warning("skipping an update whose gradients are not finite")
            return
        super().apply_gradients(gradients_dict)  # its own checks are off (LeanStepConfig)

    def after_gradient_based_update(self, *, timesteps) -> None:
        super(DQNLearner, self).after_gradient_based_update(timesteps=timesteps)
        timestep = timesteps.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0)
        for module_id, module in self.module._rl_modules.items():
            config = self.config.get_config_for_module(module_id)
            last = self.last_update_ts_by_mid[module_id]
            if (timestep - last < config.target_network_update_freq
                    or not isinstance(module.unwrapped(), TargetNetworkAPI)):
                continue
            pairs = [(w, t) for main, target in module.unwrapped().get_target_network_pairs()
                     for w, t in zip(main.state_dict().values(), target.state_dict().values())
                     if t.is_floating_point()]
            with torch.no_grad():
                torch._foreach_lerp_([t for _, t in pairs], [w for w, _ in pairs],
                                     float(config.tau))
            self.metrics.log_value((module_id, NUM_TARGET_UPDATES), 1, reduce="lifetime_sum")
            self.last_update_ts_by_mid[module_id] = timestep
            self.metrics.log_value((module_id, LAST_TARGET_UPDATE_TS), timestep, reduce="max")


class LeanStepConfig:
    """What the lean off-policy step reads, for DQN's config and SAC's (a mixin)."""

    def _lean_defaults(self) -> None:
        # The lean learners check gradients themselves (LeanLearner); this turns RLlib's
        # per-parameter checks off (with it on they would run again).
        self.torch_skip_nan_gradients = True
        self.beta_final = 1.0  # prioritized replay's beta at the end of the run
        self.total_timesteps = 0  # the run's length, for beta's schedule
        self.lean_step = True  # False: RLlib's own training step (for comparisons)
        self.crm = None  # CRMMachines: replay counterfactual experience (harness.rl.crm)
        self.crm_real = 0.0  # the fraction of a batch drawn at the lived machine state
        self.crm_consistent = False  # counterfactuals only from states consistent with s
        self.intrinsic_reward, self.intrinsic_coef = "none", 0.0  # harness.rl.intrinsic
        self.intrinsic_decay = 0.0

    def lean(self, *, lean_step: bool = True, total_timesteps: int = 0,
             beta_final: float = 1.0, intrinsic_reward: str = "none",
             intrinsic_coef: float = 0.0, intrinsic_decay: float = 0.0) -> Self:
        self.lean_step, self.total_timesteps, self.beta_final = (lean_step, total_timesteps,
                                                                 beta_final)
        self.intrinsic_reward, self.intrinsic_coef = intrinsic_reward, float(intrinsic_coef)
        self.intrinsic_decay = float(intrinsic_decay)
        return self

    def counterfactual(self, crm: CRMMachines | None, real: float = 0.0,
                       consistent: bool = False) -> Self:
        """Replay counterfactual experience over ``crm``'s machines (None: off), ``real`` of
        each uniform batch at the machine state the agent was in; ``consistent``: only from
        the states consistent with each transition's s."""
        self.crm, self.crm_real, self.crm_consistent = crm, float(real), bool(consistent)
        return self


class LeanReplayStep:
    """The lean off-policy training step, mixed in before RLlib's algorithm class
    (``class LeanDQN(LeanReplayStep, DQN)``); with ``lean_step=False`` it is RLlib's own."""

    def setup(self, config) -> None:
        super().setup(config)
        self._lean = self.config.lean_step
        if not self._lean and self.config.crm is not None:
            raise CRMError("counterfactual experience lives in the lean off-policy step "
                           "(lean_step=True)")
        if not self._lean and self.config.intrinsic_reward != "none":
            raise IntrinsicError(f"--intrinsic {self.config.intrinsic_reward} lives in the lean "
                                 "off-policy step (lean_step=True); pass --intrinsic none")
        if not self._lean:
            return
        buffer = self.config.replay_buffer_config
        prioritized = "Prioritized" in str(buffer.get("type", ""))
        self._learner = self.learner_group._learner  # a local learner (num_learners=0)
        if self._learner is None and self.config.crm is not None:
            raise CRMError("counterfactual experience lives in the lean off-policy step, which "
                           "needs a local learner (num_learners=0)")
        if self._learner is None and self.config.intrinsic_reward != "none":
            raise IntrinsicError(f"--intrinsic {self.config.intrinsic_reward} lives in the lean "
                                 "off-policy step, which needs a local learner (num_learners=0); "
                                 "pass --intrinsic none")
        if self._learner is None:  # remote learners (num_learners > 0): RLlib's own step
            logger.warning("the lean off-policy step needs a local learner (num_learners=0); "
                           "using RLlib's own training step")
            self._lean = False
            return
        space = self._learner.module[DEFAULT_MODULE_ID].observation_space
        module = self._learner.module[DEFAULT_MODULE_ID]
        self.replay = TransitionReplay(space, buffer["capacity"], self.config.n_step,
                                       self.config.gamma,
                                       buffer.get("alpha", 0.6) if prioritized else None,
                                       seed=self.config.seed or 0, crm=self.config.crm,
                                       action_space=module.action_space,
                                       crm_real=self.config.crm_real,
                                       crm_consistent=self.config.crm_consistent)
        self.intrinsic = intrinsic_of(self.config, space, module.action_space,
                                      self._learner._device)
        self._owed_updates = 0.0
        self._shared = self.config.num_env_runners == 0
        self._link_module()

    def _link_module(self) -> None:
        if self._shared:  # act with the learner's own module: no weight copies
            self.env_runner.module = self._learner.module[DEFAULT_MODULE_ID]

    def restore_from_path(self, *args, **kwargs):
        super().restore_from_path(*args, **kwargs)
        if self._lean:
            self._link_module()  # in case restoring built new module objects

    def set_state(self, state) -> None:
        super().set_state(state)
        if self._lean:
            self._link_module()

    def _beta(self, t: int) -> float:
        beta0 = self.config.replay_buffer_config.get("beta", 0.4)
        total = max(1, self.config.total_timesteps)
        return beta0 + (self.config.beta_final - beta0) * min(1.0, t / total)

    def training_step(self) -> None:
        if not self._lean:
            return super().training_step()
        episodes = self._sample_local() if self._shared else self._sample_remote()
        sampled = self.replay.add_episodes(episodes)
        now = int(self.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME),
                                    default=0))
        if now < self.config.num_steps_sampled_before_learning_starts or not len(self.replay):
            return
        batch_size = self.config.train_batch_size_per_learner
        self._owed_updates += sampled * self.config.training_intensity / batch_size
        learner, device = self._learner, self._learner._device
        beta = self._beta(now)
        updates = int(self._owed_updates)
        self._owed_updates -= updates
        bonuses: list[float] = []
        for _ in range(updates):
            index, batch = self.replay.sample(batch_size, beta)
            batch = to_torch(batch, device)
            if self.intrinsic is not None:  # the bonus of the transition's first step
                bonus = self.intrinsic.bonus(batch[Columns.OBS], batch[Columns.ACTIONS],
                                             batch[Columns.NEXT_OBS])
                batch[Columns.REWARDS] = batch[Columns.REWARDS] + bonus
                bonuses.append(float(bonus.mean()))
            learner._update({DEFAULT_MODULE_ID: batch})
            if self.replay.tree is not None:
                td = learner.metrics.peek((DEFAULT_MODULE_ID, TD_ERROR_KEY), compile=False)
                self.replay.update_priorities(index, torch.as_tensor(td[-1]).cpu().numpy())
        if updates:
            learner.after_gradient_based_update(timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: now})
            learner.metrics.delete(DEFAULT_MODULE_ID, TD_ERROR_KEY, key_error=False)
            learner.metrics.log_value(NUM_ENV_STEPS_TRAINED_LIFETIME, updates * batch_size,
                                      reduce="lifetime_sum")
            if bonuses:
                learner.metrics.log_value((DEFAULT_MODULE_ID, "intrinsic_reward_mean"),
                                          float(np.mean(bonuses)), window=1)
                learner.metrics.log_value((DEFAULT_MODULE_ID, "intrinsic_weight"),
                                          self.intrinsic.weight, window=1)
            self.metrics.aggregate([learner.metrics.reduce()], key=LEARNER_RESULTS)

    def _sample_local(self):
        episodes = self.env_runner.sample()
        self.metrics.aggregate([self.env_runner.get_metrics()], key=ENV_RUNNER_RESULTS)
        return episodes

    def _sample_remote(self, timeout_s: float = 600.0):
        """The remote runners' last sample; their next one starts at once (with the weights as
        they are now) and runs while this process learns on the last one. A runner that died
        (its node was lost) ends its request with an error, which RLlib drops and counts; the
        others' samples are used, and RLlib restores the lost runner before a later step
        (``restart_failed_env_runners``)."""
        group = self.env_runner_group
        if not group.num_in_flight_async_reqs(tag="sample"):
            group.foreach_env_runner_async(_sample_with_metrics, tag="sample")
        results, deadline = [], time.monotonic() + timeout_s
        while group.num_in_flight_async_reqs(tag="sample"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"env runners sent {len(results)} samples and kept "
                                   f"{group.num_in_flight_async_reqs(tag='sample')} back "
                                   f"for {timeout_s:.0f} s")
            results += [r for _, r in group.fetch_ready_async_reqs(tags="sample",
                                                                   timeout_seconds=1.0)]
        group.sync_weights(from_worker_or_learner_group=self.learner_group, inference_only=True)
        group.foreach_env_runner_async(_sample_with_metrics, tag="sample")
        self.metrics.aggregate([m for _, m in results], key=ENV_RUNNER_RESULTS)
        return [e for episodes, _ in results for e in episodes]


def _sample_with_metrics(runner):
    return runner.sample(), runner.get_metrics()
