"""A lean training step for RLlib's PPO on vector envs (``harness train --algo ppo`` on XLand).

Profiled on xland-10 (docs/results/training.md): RLlib 2.61's env runner keeps one episode object
per sub-env and appends every observation, action, reward and extra model output to it in
Python, then its learner connector rebuilds the batch from those episodes and computes GAE
episode by episode. With 256 sub-envs that glue took most of an iteration; with 1,024 it got
slower still, although the env itself steps 1,024 sub-envs in one compiled call. This step keeps
RLlib's parts (the RLModule with its actor-critic heads, the PPO Learner with its loss,
optimizer, learning-rate and entropy schedules, checkpoints and metrics) and replaces the glue:

- the rollout is a loop over the vector env's own arrays: one batched forward pass of the
  learner's module per step (actions, log-probs and values together; no weight copy, the
  runner acts with the learner's module), written into preallocated ``[T, B]`` arrays;
- GAE is computed over those arrays at once. Autoreset is gymnasium's NEXT_STEP: the step
  after a sub-env's last one returns its reset observation and ignores the action, so that row
  is left out of the loss, and its observation (the episode's last) bootstraps a truncated
  episode's value;
- the minibatches go straight to ``Learner._update`` as tensors.

With a recurrent encoder (``--hp memory=N``, :mod:`harness.rl.encoders`) the sampling forward
passes carry each sub-env's GRU state (zeroed where an episode starts), and a minibatch is a
set of whole sub-env columns ``[T, b]`` with the states they had before the rollout, so the
learner replays exactly what sampling saw; rows after an episode's end stay in the
sequence, masked out of the loss (``Columns.LOSS_MASK``).

Metrics keep RLlib's names where the rest of the harness reads them
(``env_runners/num_env_steps_sampled_lifetime``, ``episode_return_mean``) plus the product
env's episode summary (``return_env``, ``return_rm``, ``success``, per task).
The rollout continues across training steps (the env is not reset between them).
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict, deque
from contextlib import contextmanager

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.utils.metrics import (ENV_RUNNER_RESULTS, LEARNER_RESULTS,
                                     NUM_ENV_STEPS_SAMPLED_LIFETIME, NUM_EPISODES_LIFETIME,
                                     NUM_ENV_STEPS_TRAINED_LIFETIME)

from harness.cluster import usable_cores

from .encoders import (MEMORY_IN, MEMORY_RESET, EncoderError, initial_memory, memory_size,
                       recurrent_step)
from .intrinsic import IntrinsicError, intrinsic_of
from .tensors import map_nested, to_torch

ADVANTAGES, VALUE_TARGETS = "advantages", "value_targets"
logger = logging.getLogger(__name__)


def gae(rewards: np.ndarray, values: np.ndarray, last_values: np.ndarray,
        terminated: np.ndarray, ended: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Advantages ``[T, B]`` for a NEXT_STEP-autoreset rollout.

    ``values[t]`` is V(obs_t); ``last_values`` V(obs_T). At a step that ended an episode
    (``ended[t]``) the next row's observation is that episode's last one: a terminated episode
    is not bootstrapped, a truncated one is (with V of its last observation), and the advantage
    chain is cut either way. Rows that follow an end are not transitions; the caller drops them.
    """
    steps = len(rewards)
    adv = np.zeros_like(values)
    next_adv = np.zeros_like(last_values)
    next_values = last_values
    for t in range(steps - 1, -1, -1):
        delta = rewards[t] + gamma * next_values * (1.0 - terminated[t]) - values[t]
        next_adv = delta + gamma * lam * (1.0 - ended[t]) * next_adv
        adv[t] = next_adv
        next_values = values[t]
    return adv


def vector_env_of(env_runner) -> gym.vector.VectorEnv | None:
    """The gymnasium vector env an RLlib env runner steps, unwrapped from RLlib's own
    wrappers; None when it has none (a multi-agent runner, say)."""
    from gymnasium.wrappers.vector import DictInfoToList

    env = getattr(env_runner, "env", None)
    # RLlib wraps the env in DictInfoToList (infos as a list per sub-env): read below it.
    while env is not None and (isinstance(env, DictInfoToList) or
                               not isinstance(env, gym.vector.VectorEnv)):
        env = getattr(env, "env", None)
    if env is None:
        return None
    mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
    return env if mode == gym.vector.AutoresetMode.NEXT_STEP else None


class LeanPPOConfig(PPOConfig):
    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or LeanPPO)
        self.lean_step = True  # False: RLlib's own training step (for comparisons)
        self.torch_threads = 0  # torch's threads during the training step (0: leave as set)
        self.sample_threads = 0  # torch's threads while sampling (0: as torch_threads)
        self.intrinsic_reward, self.intrinsic_coef = "none", 0.0  # harness.rl.intrinsic
        self.intrinsic_decay = 0.0

    def lean(self, *, lean_step: bool | None = None, torch_threads: int | None = None,
             sample_threads: int | None = None, intrinsic_reward: str | None = None,
             intrinsic_coef: float | None = None,
             intrinsic_decay: float | None = None) -> "LeanPPOConfig":
        if lean_step is not None:
            self.lean_step = lean_step
        if torch_threads is not None:
            self.torch_threads = torch_threads
        if sample_threads is not None:
            self.sample_threads = sample_threads
        if intrinsic_reward is not None:
            self.intrinsic_reward = intrinsic_reward
        if intrinsic_coef is not None:
            self.intrinsic_coef = float(intrinsic_coef)
        if intrinsic_decay is not None:
            self.intrinsic_decay = float(intrinsic_decay)
        return self


class LeanPPO(PPO):
    @classmethod
    def get_default_config(cls) -> LeanPPOConfig:
        return LeanPPOConfig()

    def setup(self, config) -> None:
        super().setup(config)
        self._lean = self.config.lean_step
        if not self._lean:
            return
        why = None
        self._learner = self.learner_group._learner
        if self._learner is None:
            why = "it needs a local learner (num_learners=0)"
        elif self.config.num_env_runners:
            why = "it samples in this process (num_env_runners=0)"
        else:
            self._env = vector_env_of(self.env_runner)
            if self._env is None:
                why = "the env runner has no NEXT_STEP-autoreset gymnasium vector env"
        if why and self.config.intrinsic_reward != "none":
            raise IntrinsicError(f"--intrinsic {self.config.intrinsic_reward} lives in the lean "
                                 f"PPO step, which is off: {why}")
        if why and int((self.config.model_config or {}).get("memory", 0)):
            raise EncoderError(f"--hp memory (a recurrent encoder) needs the lean PPO step, "
                               f"which is off: {why}")
        if why:
            logger.warning("the lean PPO step is off (%s); using RLlib's own PPO step", why)
            self._lean = False
            return
        module = self.module
        self.intrinsic = intrinsic_of(self.config, module.observation_space,
                                      module.action_space, self._learner._device)
        self._obs = None
        self._ended = np.zeros(self._env.num_envs, bool)  # the last step ended that sub-env
        self._memory = memory_size(module)
        if self._memory:  # each sub-env's GRU states; the next row starts an episode
            self._state = initial_memory(module, self._env.num_envs)
            self._first = np.ones(self._env.num_envs, bool)
        self._episode_return = np.zeros(self._env.num_envs)
        window = max(100, self._env.num_envs)
        self._recent = defaultdict(lambda: deque(maxlen=window))
        self.timings = dict.fromkeys(("sample", "policy", "env", "gae", "learn"), 0.0)

    @property
    def module(self):
        return self._learner.module[DEFAULT_MODULE_ID]

    # -- sampling
    def _policy(self, obs, commit: bool = True):
        """(actions, log-probs, values, logits) for a batch of observations, no gradients.
        A recurrent module steps its states (kept unless ``commit`` is off)."""
        module = self.module
        with torch.no_grad():
            batch = {Columns.OBS: to_torch(obs, self._learner._device)}
            if self._memory:
                reset = torch.from_numpy(self._first).to(self._learner._device)
                logits, values, state = recurrent_step(module, batch[Columns.OBS],
                                                       self._state, reset)
                if commit:
                    self._state = state
            else:
                out = module._forward_train(batch)
                values = module.compute_values(batch, embeddings=out.get(Columns.EMBEDDINGS))
                logits = out[Columns.ACTION_DIST_INPUTS]
            dist = module.get_train_action_dist_cls().from_logits(logits)
            actions = dist.sample()
            logp = dist.logp(actions)
        return (actions.cpu().numpy(), logp.cpu().numpy(), values.cpu().numpy(),
                logits.cpu().numpy())

    def _rollout(self, steps: int) -> dict:
        env, n = self._env, self._env.num_envs
        if self._obs is None:
            self._obs, _ = env.reset(seed=self.config.seed)
        obs_buf = gym.vector.utils.create_empty_array(env.single_observation_space, steps * n)
        obs_buf = _reshape(obs_buf, (steps, n))
        actions = np.zeros((steps, n), np.int64)
        logp, values, rewards = (np.zeros((steps, n), np.float32) for _ in range(3))
        logits = np.zeros((steps, n, env.single_action_space.n), np.float32)
        terminated, ended, valid, reset = (np.zeros((steps, n), bool) for _ in range(4))
        memory_in = {k: v.clone() for k, v in self._state.items()} if self._memory else None
        for t in range(steps):
            _write(obs_buf, t, self._obs)
            valid[t] = ~self._ended  # a row after an end is a reset, not a transition
            if self._memory:
                reset[t] = self._first
            t0 = time.perf_counter()
            actions[t], logp[t], values[t], logits[t] = self._policy(self._obs)
            t1 = time.perf_counter()
            self._obs, rewards[t], terminated[t], truncated, infos = env.step(actions[t])
            self.timings["policy"] += t1 - t0
            self.timings["env"] += time.perf_counter() - t1
            ended[t] = terminated[t] | truncated
            self._episode_return[self._ended] = 0.0
            self._episode_return += rewards[t]
            if ended[t].any():
                self._record_episodes(infos, ended[t])
            self._ended = ended[t]
            if self._memory:  # the row after a reset row is a new episode's first
                self._first = ~valid[t]
        # V(obs_T) bootstraps; with memory, the state it steps to is the next rollout's
        last_values = self._policy(self._obs, commit=False)[2]
        self._log_windows()
        self.metrics.log_value((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME),
                               int(steps * n), reduce="lifetime_sum")
        return {"obs": obs_buf, "actions": actions, "logp": logp, "values": values,
                "logits": logits, "rewards": rewards, "terminated": terminated, "ended": ended,
                "valid": valid, "last_values": last_values, "last_obs": self._obs,
                "memory_in": memory_in, "reset": reset}

    def _bonus(self, roll: dict, rows: np.ndarray) -> np.ndarray:
        """``[T, B]``: the intrinsic reward of each transition row (0 on reset rows); the
        module learns one step on the rollout's transitions. Row t's next observation is row
        t + 1's (after an episode's last step, that episode's last observation)."""
        steps, n = roll["actions"].shape
        next_obs = _shifted(roll["obs"], roll["last_obs"])
        flat = lambda a: a.reshape(-1, *a.shape[2:])[rows]  # noqa: E731
        bonus = self.intrinsic.bonus(map_nested(roll["obs"], flat),
                                     flat(roll["actions"]), map_nested(next_obs, flat))
        out = np.zeros(steps * n, np.float32)
        out[rows] = bonus.cpu().numpy()
        self._learner.metrics.log_value((DEFAULT_MODULE_ID, "intrinsic_reward_mean"),
                                        float(out[rows].mean()), window=1)
        self._learner.metrics.log_value((DEFAULT_MODULE_ID, "intrinsic_weight"),
                                        self.intrinsic.weight, window=1)
        return out.reshape(steps, n)

    def _record_episodes(self, infos: dict, ended: np.ndarray) -> None:
        """Keep the ended episodes' summaries in rolling windows (see _log_windows)."""
        rows = np.flatnonzero(ended)
        self._recent["episode_return_mean"].extend(self._episode_return[rows].tolist())
        # RLlib's own count, which the curves' "episodes" (and steps-to-success) read
        self.metrics.log_value((ENV_RUNNER_RESULTS, NUM_EPISODES_LIFETIME), len(rows),
                               reduce="lifetime_sum")
        summary = infos.get("episode")
        if not isinstance(summary, dict):
            return
        rows = np.flatnonzero(np.asarray(infos.get("_episode", ended), bool))
        tasks = summary.get("task_id")
        for key in ("return_env", "return_rm", "success"):
            if key in summary:
                values = np.asarray(summary[key], np.float64)[rows]
                self._recent[key].extend(values.tolist())
                if tasks is not None:
                    for task, v in zip(np.asarray(tasks)[rows], values):
                        self._recent[f"{key}/{task}"].append(float(v))

    def _log_windows(self) -> None:
        """Each metric is the mean over the last max(100, num_envs) episodes that ended, as of
        this iteration, logged once num_envs episodes have ended. Not a per-iteration mean:
        sub-envs that start together time out together, so one iteration may see only
        timeouts and the next only early successes; and the first episodes to end are the
        early successes, so the first point waits for as many episodes as there are envs."""
        if len(self._recent["episode_return_mean"]) < self._env.num_envs:
            return
        for key, values in self._recent.items():
            if values:
                self.metrics.log_value((ENV_RUNNER_RESULTS, key), float(np.mean(values)),
                                       window=1)

    # -- the training step
    def training_step(self) -> None:
        if not self._lean:
            return super().training_step()
        with torch_threads(self.config.torch_threads):
            self._lean_step()

    @property
    def rollout_steps(self) -> int:
        """Steps of every sub-env in one iteration's rollout."""
        cfg = self.config
        return cfg.rollout_fragment_length if isinstance(cfg.rollout_fragment_length, int) \
            else max(1, cfg.train_batch_size_per_learner // self._env.num_envs)

    @property
    def minibatches(self) -> int:
        """Minibatches an epoch splits the rollout's batch into."""
        cfg = self.config
        return max(1, round(cfg.train_batch_size_per_learner / cfg.minibatch_size))

    def _lean_step(self) -> None:
        t0 = time.perf_counter()
        with torch_threads(self.config.sample_threads):
            roll = self._rollout(self.rollout_steps)
        t1 = time.perf_counter()
        batch, size = self.batch_of(roll)
        t2 = time.perf_counter()
        self._learn(batch, size, roll["memory_in"])
        t3 = time.perf_counter()
        for key, dt in (("sample", t1 - t0), ("gae", t2 - t1), ("learn", t3 - t2)):
            self.timings[key] += dt

    def batch_of(self, roll: dict) -> tuple[dict, int]:
        """The learner's batch of a rollout (advantages by GAE, normalised; value targets) and
        its number of transitions."""
        cfg = self.config
        valid = roll["valid"].reshape(-1)
        rows = np.flatnonzero(valid)
        if self.intrinsic is not None:
            roll["rewards"] = roll["rewards"] + self._bonus(roll, rows)
        adv = gae(roll["rewards"], roll["values"], roll["last_values"],
                  roll["terminated"].astype(np.float32), roll["ended"].astype(np.float32),
                  cfg.gamma, cfg.lambda_)
        # feed-forward: the transitions only; recurrent: every row, in order, masked
        keep = np.arange(valid.size) if self._memory else rows
        flat = lambda a: a.reshape(-1, *a.shape[2:])[keep]  # noqa: E731
        obs = map_nested(roll["obs"], flat)
        advantages = flat(adv)
        targets = advantages + flat(roll["values"])
        mean, std = float(adv.reshape(-1)[rows].mean()), float(adv.reshape(-1)[rows].std())
        batch = {Columns.OBS: obs, Columns.ACTIONS: flat(roll["actions"]),
                 Columns.ACTION_LOGP: flat(roll["logp"]),
                 Columns.ACTION_DIST_INPUTS: flat(roll["logits"]),
                 Columns.VF_PREDS: flat(roll["values"]),
                 ADVANTAGES: ((advantages - mean) / max(1e-4, std)).astype(np.float32),
                 VALUE_TARGETS: targets.astype(np.float32)}
        if self._memory:
            batch[Columns.LOSS_MASK] = valid
            batch[MEMORY_RESET] = roll["reset"].reshape(-1)
        return batch, len(rows)

    def _learn(self, batch: dict, size: int, memory_in: dict | None = None) -> None:
        """Epochs of minibatch updates over ``batch`` (``size`` transitions). With
        ``memory_in`` (recurrent) the batch holds every row ``[T, B]`` time-major and a
        minibatch is a random set of sub-env columns, all T rows of each."""
        cfg, learner = self.config, self._learner
        minibatches = self.minibatches
        device = learner._device
        tensors = to_torch(batch, device)
        rng = np.random.default_rng((cfg.seed or 0) + self.iteration)
        n = self._env.num_envs
        for _ in range(cfg.num_epochs):
            if memory_in is None:
                parts = np.array_split(rng.permutation(size), minibatches)
            else:  # whole columns: rows t * n + column for every t
                steps = len(batch[Columns.ACTIONS]) // n
                columns = np.array_split(rng.permutation(n), min(minibatches, n))
                parts = [(np.arange(steps)[:, None] * n + c[None]).reshape(-1) for c in columns]
            for i, part in enumerate(parts):
                index = torch.from_numpy(part).to(device)
                mb = map_nested(tensors, lambda x: x[index])
                if memory_in is not None:
                    cols = torch.from_numpy(columns[i]).to(device)
                    mb[MEMORY_IN] = {k: v[cols] for k, v in memory_in.items()}
                learner._update({DEFAULT_MODULE_ID: mb})
        now = int(self.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME),
                                    default=0))
        learner.after_gradient_based_update(timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: now})
        learner.metrics.log_value(NUM_ENV_STEPS_TRAINED_LIFETIME, size * cfg.num_epochs,
                                  reduce="lifetime_sum")
        self.metrics.aggregate([learner.metrics.reduce()], key=LEARNER_RESULTS)


@contextmanager
def torch_threads(n: int):
    """torch on ``n`` threads (no more than the cores this process may run on; 0: as set)."""
    threads = torch.get_num_threads()
    if n:
        torch.set_num_threads(min(n, len(usable_cores())))
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _reshape(value, lead: tuple[int, int]):
    return map_nested(value, lambda a: a.reshape(*lead, *a.shape[1:]))


def _shifted(obs, last):
    """Rows 1..T-1 of a ``[T, B]`` buffer (nested or not), then ``last``: each row's next."""
    if isinstance(obs, dict):
        return {k: _shifted(obs[k], last[k]) for k in obs}
    return np.concatenate([obs[1:], np.asarray(last)[None]])


def _write(buf, t: int, obs) -> None:
    if isinstance(buf, dict):
        for k in buf:
            _write(buf[k], t, obs[k])
    else:
        buf[t] = obs
