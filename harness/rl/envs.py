"""Training envs: the product MDP in the form RLlib's env runners take.

- Each family gives the observation its encoder reads (``Family.rl_observation``: MiniGrid's
  policy sees the image only, the paper's DQN input).
- :class:`MultiTaskEnv` runs one task per episode, drawn from the train split with the env's
  own RNG: every task keeps its own LARM and labeling functions, one policy sees them all.
- A vectorized family (XLand, Craftax) trains on its compiled vector env
  (``Family.vector_env``: one call steps every sub-env and its LARM); :class:`VectorTrainEnv`
  gives it the same episode summary. The train tasks are dealt to the sub-envs in turn, so
  every task has ``num_envs / n_tasks`` of them.
- Env runners must not load a sentence-transformers model each: the driver embeds every
  instruction once and ships the table (:class:`TableEmbedder`).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

from harness import families
from harness.errors import HarnessError
from harness.envs.product import VARIANTS


class TrainEnvError(HarnessError, ValueError):
    """Tasks that cannot be trained together (no tasks, other spaces, other grids)."""


class TableEmbedder:
    """An embedder that answers from a precomputed {text: vector} table."""

    def __init__(self, table: Mapping[str, np.ndarray]):
        self.table = {t: np.asarray(v, np.float32) for t, v in table.items()}
        dims = {v.shape for v in self.table.values()}
        if len(dims) != 1:
            raise ValueError(f"embedding table with mixed shapes {sorted(dims)}")
        (self.dim,) = dims.pop()

    @classmethod
    def of(cls, larms: Sequence, embedder) -> "TableEmbedder":
        texts = sorted({t for larm in larms for t in larm.instructions.values()})
        return cls(dict(zip(texts, embedder.embed(texts))))

    def embed(self, texts: Sequence[str]) -> np.ndarray:
        missing = [t for t in texts if t not in self.table]
        if missing:
            raise KeyError(f"instructions not in the embedding table: {missing[:3]}")
        return np.stack([self.table[t] for t in texts])


def product_env(task, embedder, variant: str = "full", larm=None, labeling_source=None,
                all_labels: bool = False, shaping_gamma: float | None = None,
                **env_overrides: Any) -> gym.Env:
    """``task``'s product MDP with the observation the encoders read."""
    if variant not in VARIANTS:
        raise ValueError(f"variant {variant!r}: use one of {', '.join(VARIANTS)}")
    env = task.make_product_env(embedder, variant=variant, larm=larm,
                                labeling_source=labeling_source, all_labels=all_labels,
                                shaping_gamma=shaping_gamma, **env_overrides)
    return families.get(task.family).rl_observation(env)


class MultiTaskEnv(gym.Env):
    """One of ``envs`` per episode, drawn uniformly; ``info["task_id"]`` says which, and the
    last step's ``info["episode"]`` sums the episode up (env return, RM return, success)."""

    def __init__(self, envs: Sequence[gym.Env], task_ids: Sequence[str]):
        if not envs:
            raise TrainEnvError("a multi-task env needs at least one task")
        spaces = {(repr(e.observation_space), repr(e.action_space)) for e in envs}
        if len(spaces) != 1:
            raise TrainEnvError("the tasks' observation or action spaces differ: "
                                f"{sorted(spaces)[:2]}")
        self.envs, self.task_ids = list(envs), list(task_ids)
        self.observation_space = envs[0].observation_space
        self.action_space = envs[0].action_space
        self.current = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.current = int(self.np_random.integers(len(self.envs)))
        self._returns = [0.0, 0.0]  # env, RM
        self._success = False
        obs, info = self.envs[self.current].reset(seed=int(self.np_random.integers(2**31)),
                                                  options=options)
        return obs, {**info, "task_id": self.task_ids[self.current]}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.envs[self.current].step(action)
        self._returns[0] += float(info.get("reward_env", reward))
        self._returns[1] += float(info.get("reward_rm", 0.0))
        self._success = self._success or bool(info.get("success", False))
        info = {**info, "task_id": self.task_ids[self.current]}
        if terminated or truncated:  # what the training metrics read at an episode's end
            info["episode"] = {"task_id": self.task_ids[self.current],
                               "return_env": self._returns[0], "return_rm": self._returns[1],
                               "success": float(self._success)}
        return obs, reward, terminated, truncated, info

    def larm_wrappers(self) -> list:
        """Each task's product wrapper (:class:`harness.envs.product.LARMWrapper`)."""
        from harness.envs.product import LARMWrapper

        out = []
        for env in self.envs:
            while not isinstance(env, LARMWrapper):
                env = env.env
            out.append(env)
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()


class VectorTrainEnv(gym.vector.VectorWrapper):
    """A compiled LARM vector env with :class:`MultiTaskEnv`'s episode summary: at a sub-env's
    last step ``infos["episode"]`` holds its task id, env return, RM return and success."""

    def __init__(self, env):
        super().__init__(env)
        n = env.num_envs
        self.task_ids = np.array([t.task_id for t in env.tasks], dtype=object)
        self._returns = np.zeros((2, n))
        self._success = np.zeros(n, bool)
        self._after_end = np.zeros(n, bool)

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._returns[:], self._success[:], self._after_end[:] = 0, False, False
        return obs, infos

    def step(self, actions):
        obs, reward, terminated, truncated, infos = self.env.step(actions)
        # NEXT_STEP autoreset: the step after an episode's end is that sub-env's reset.
        self._returns[:, self._after_end] = 0
        self._success[self._after_end] = False
        self._returns[0] += infos["reward_env"]
        self._returns[1] += infos["reward_rm"]
        self._success |= infos["success"].astype(bool)
        ended = terminated | truncated
        if ended.any():
            infos["episode"] = {"task_id": self.task_ids, "return_env": self._returns[0].copy(),
                                "return_rm": self._returns[1].copy(),
                                "success": self._success.astype(np.float64)}
            infos["_episode"] = ended
        self._after_end = ended
        infos["task_id"] = self.task_ids  # what counterfactual experience keys machines by
        return obs, reward, terminated, truncated, infos


def vector_train_env(triples, embedder, variant: str, num_envs: int,
                     with_larm: bool = True) -> VectorTrainEnv:
    """``num_envs`` sub-envs of a vectorized family over the (task, LARM, labeling source)
    ``triples``, dealt in turn."""
    family = triples[0][0].kind
    return VectorTrainEnv(family.vector_env(triples, embedder, variant, num_envs, with_larm))
