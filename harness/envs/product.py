"""The product MDP: a LARM stepped beside an environment, as a gymnasium wrapper.

The policy sees ``{"obs": env observation, "larm": z_u}`` where ``z_u`` is the embedding of the
current LARM state's instruction, and is paid ``R_env + R_RM`` (the paper's Algorithm 1). The
ablation modes of the paper drop one part or both while keeping every shape the same, so one
policy network serves all four.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Literal

import gymnasium as gym
import numpy as np

from harness.errors import HarnessError
from harness.larm.labeling import LabelingFunctions, LabelingRuntimeError
from harness.larm.model import LARM
from harness.larm.runtime import compile_larm, machine_values, potential_rewards

Variant = Literal["full", "no-rm-reward", "no-embedding", "baseline"]
VARIANTS: tuple[str, ...] = ("full", "no-rm-reward", "no-embedding", "baseline")

#: What the labeling functions of a family take, from the wrapped env and its last step.
LabelArgs = Callable[[gym.Env, Any, dict], tuple]
#: The env's own success signal, from its last step: ``(reward, terminated, info) -> bool``.
SuccessFn = Callable[[float, bool, dict], bool]


def unwrapped_env(env: gym.Env, obs: Any, info: dict) -> tuple:
    """MiniGrid / BabyAI labeling input: ``(env.unwrapped,)``."""
    return (env.unwrapped,)


def obs_and_info(env: gym.Env, obs: Any, info: dict) -> tuple:
    """Meta-World labeling input: ``(obs, info)``."""
    return (obs, info)


def positive_reward_on_termination(reward: float, terminated: bool, info: dict) -> bool:
    """MiniGrid success: the episode terminated with a positive reward."""
    return bool(terminated and reward > 0)


def info_success(reward: float, terminated: bool, info: dict) -> bool:
    """Meta-World success: ``info["success"]``."""
    return bool(info.get("success", 0.0) > 0)


#: Events per machine that ``all_labels`` can pack into one int64 bitmask.
MAX_LABELED_EVENTS = 63


class LARMLabelingError(HarnessError, RuntimeError):
    """A labeling function failed while stepping a task; names the task and the function."""


class LARMWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Run ``larm`` beside ``env``; observation ``Dict(obs=..., larm=Box(dim))``.

    ``embeddings`` has one row per compiled state (:func:`instruction_embeddings` gives it).
    ``info`` gains ``larm_state``, ``larm_event`` (``"else"`` when no event held),
    ``larm_final``, ``reward_env``, ``reward_rm``, ``task_id`` and ``success`` (the env's own).
    With ``all_labels`` every event is labeled at every step (not only until the first that
    fires) and ``info["larm_labels"]`` holds them as a bitmask (bit j: ``tables.events[j]``):
    what counterfactual experience (:mod:`harness.rl.crm`) replays the other states with.

    Modes: ``full``; ``no-rm-reward`` (z_u kept, R_RM dropped); ``no-embedding`` (R_RM kept,
    z_u replaced by zeros of the same shape); ``baseline`` (neither).

    Example:
        >>> import gymnasium as gym, minigrid, numpy as np
        >>> from harness.larm.text import parse_larm
        >>> from harness.larm.labeling import load_labeling
        >>> larm = parse_larm('''REWARD_MACHINE:
        ... STATES: u0, u1
        ... INITIAL_STATE: u0
        ... TRANSITION_FUNCTION:
        ... (u0, turned) -> u1
        ... (u0, else) -> u0
        ... (u1, else) -> u1
        ... REWARD_FUNCTION:
        ... (u0, turned, u1) -> 0.5''')
        >>> lab = load_labeling("def turned(env):\\n    return env.agent_dir != 0", larm.events)
        >>> env = LARMWrapper(gym.make("MiniGrid-Empty-5x5-v0"), larm, lab,
        ...                   np.eye(2, dtype=np.float32), task_id="demo")
        >>> obs, info = env.reset(seed=0)
        >>> obs["larm"].tolist(), info["larm_state"]
        ([1.0, 0.0], 'u0')
        >>> obs, reward, *_, info = env.step(1)  # turn right: agent_dir becomes 1
        >>> info["larm_state"], info["reward_rm"], reward
        ('u1', 0.5, 0.5)

    Warning:
        Labeling functions see the state *after* the env step, and at most one LARM
        transition fires per env step: a machine whose events can all hold at once still
        advances one state per step.
    """

    def __init__(self, env: gym.Env, larm: LARM, labeling: LabelingFunctions | Callable[..., bool],
                 embeddings: np.ndarray, task_id: str = "", variant: Variant = "full",
                 label_args: LabelArgs = unwrapped_env,
                 success: SuccessFn = positive_reward_on_termination,
                 terminate_on_final: bool = False, all_labels: bool = False,
                 shaping_gamma: float | None = None):
        gym.utils.RecordConstructorArgs.__init__(
            self, larm=larm, labeling=labeling, embeddings=embeddings, task_id=task_id,
            variant=variant, label_args=label_args, success=success,
            terminate_on_final=terminate_on_final, all_labels=all_labels,
            shaping_gamma=shaping_gamma)
        gym.Wrapper.__init__(self, env)
        if variant not in VARIANTS:
            raise ValueError(f"task {task_id!r}: variant {variant!r} is not one of "
                             f"{', '.join(VARIANTS)}")
        self.tables = compile_larm(larm)
        if all_labels and len(self.tables.events) > MAX_LABELED_EVENTS:
            raise ValueError(f"task {task_id!r}: {len(self.tables.events)} events; labeling "
                             f"all of them at once takes at most {MAX_LABELED_EVENTS}")
        self.all_labels = all_labels
        # Potential-based shaping: R_RM becomes V*(u) - gamma V*(u') (V*(u) where the episode
        # terminates: Phi = 0 there), the form that keeps the env's optimal policies.
        self.shaping_gamma = shaping_gamma
        if shaping_gamma is not None:
            self.values = machine_values(self.tables, shaping_gamma)
            self.tables = replace(self.tables,
                                  reward=potential_rewards(self.tables, shaping_gamma))
        embeddings = np.asarray(embeddings, np.float32)
        if embeddings.ndim != 2 or embeddings.shape[0] != len(self.tables.states):
            raise ValueError(f"task {task_id!r}: embeddings must be [{len(self.tables.states)}, "
                             f"dim] (one row per state), got {list(embeddings.shape)}")
        if variant in ("no-embedding", "baseline"):
            embeddings = np.zeros_like(embeddings)
        self.embeddings = embeddings
        self.labeling, self.task_id, self.variant = labeling, task_id, variant
        self.label_args, self.success_fn = label_args, success
        self.terminate_on_final = terminate_on_final
        self.use_rm_reward = variant in ("full", "no-embedding")
        self.observation_space = gym.spaces.Dict({
            "obs": env.observation_space,
            "larm": gym.spaces.Box(-np.inf, np.inf, (embeddings.shape[1],), np.float32)})
        self.u = self.tables.initial

    def _observe(self, obs: Any) -> dict[str, Any]:
        return {"obs": obs, "larm": self.embeddings[self.u]}

    def _info(self, info: dict, event: str | None, reward_env: float, reward_rm: float,
              success: bool) -> dict:
        return {**info, "larm_state": self.tables.states[self.u], "larm_event": event,
                "larm_final": bool(self.tables.final[self.u]), "reward_env": reward_env,
                "reward_rm": reward_rm, "task_id": self.task_id, "success": success}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.u = self.tables.initial
        if self.all_labels:  # the labels of s_0, for counterfactual experience's consistency
            try:
                info = {**info, "larm_labels": self._mask(self._holds(obs, info))}
            except LARMLabelingError:
                pass  # functions written for step infos (Meta-World's success): none, read as 0
        return self._observe(obs), self._info(info, None, 0.0, 0.0, False)

    def _holds(self, obs, info) -> Callable[[int], bool]:
        """Whether event ``column`` holds in the env as it is now (after ``obs``)."""
        args = self.label_args(self.env, obs, info)
        events = self.tables.events

        def holds(column: int) -> bool:
            try:
                return self.labeling(events[column], *args)
            except LabelingRuntimeError as e:
                raise LARMLabelingError(f"task {self.task_id!r}, LARM state "
                                        f"{self.tables.states[self.u]}: {e}") from e

        return holds

    def _mask(self, holds: Callable[[int], bool]) -> int:
        return sum(1 << j for j in range(len(self.tables.events)) if holds(j))

    def step(self, action):
        obs, reward_env, terminated, truncated, info = self.env.step(action)
        holds, events = self._holds(obs, info), self.tables.events
        if self.all_labels:  # label every event once, then step on the mask (same rule)
            mask = self._mask(holds)
            info = {**info, "larm_labels": mask}
            self.u, reward_rm, column = self.tables.step(self.u, lambda j: bool(mask >> j & 1))
        else:
            self.u, reward_rm, column = self.tables.step(self.u, holds)
        event = events[column] if column < len(events) else "else"
        success = self.success_fn(float(reward_env), bool(terminated), info)
        if self.shaping_gamma is not None and terminated and not self.tables.final[self.u]:
            reward_rm += self.shaping_gamma * float(self.values[self.u])  # Phi(terminal) = 0
        reward_rm = reward_rm if self.use_rm_reward else 0.0
        if self.terminate_on_final and self.tables.final[self.u]:
            terminated = True
        return (self._observe(obs), float(reward_env) + reward_rm, terminated, truncated,
                self._info(info, event, float(reward_env), reward_rm, success))
