"""Craftax-Classic with LARMs: the open-world crafting tasks (collect wood, ..., mine a
diamond) as a compiled vector env and as a single gymnasium Env.

A task is a goal achievement of Craftax-Classic (symbolic observations). The env pays 1 when
the goal achievement is first reached and ends the episode there (success); dying, or walking
into lava, ends it with 0; the step limit truncates it. Craftax's own per-achievement and
health rewards are not paid: the paper's diamond task is sparse, with the only reward on the
diamond. Labeling functions read the Craftax ``EnvState`` with ``jnp`` and are traced and
vmapped inside the vector env's compiled step, as XLand's are
(:class:`harness.envs.jax_larm.LARMVectorEnv`).

Full Craftax (the 9-floor game) is not wired: its state and achievements differ, and its step
is about 4x slower here; the family refuses its env ids with a message.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import ROUND_DOWN, Decimal
from typing import Any, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from harness.envs.jax_larm import LARMVectorEnv, VectorTaskError
from harness.larm.labeling import CRAFTAX
from harness.larm.model import ELSE, LARM, RewardEntry, Transition

ENV_IDS = ("Craftax-Classic-Symbolic-v1",)
DEFAULT_ENV = ENV_IDS[0]
DEFAULT_MAX_STEPS = 10_000  # Craftax-Classic's own episode limit

#: Craftax-Classic's achievements, in the order of ``state.achievements``.
ACHIEVEMENTS = (
    "collect_wood", "place_table", "eat_cow", "collect_sapling", "collect_drink",
    "make_wood_pickaxe", "make_wood_sword", "place_plant", "defeat_zombie", "collect_stone",
    "place_stone", "eat_plant", "defeat_skeleton", "make_stone_pickaxe", "make_stone_sword",
    "wake_up", "place_furnace", "collect_coal", "collect_iron", "collect_diamond",
    "make_iron_pickaxe", "make_iron_sword",
)
#: The tech tree's path to a diamond: each link needs the ones before it (coal and the furnace
#: could come in another order; the iron pickaxe needs both, the diamond needs the pickaxe).
DIAMOND_CHAIN = ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone",
                 "make_stone_pickaxe", "collect_coal", "collect_iron", "place_furnace",
                 "make_iron_pickaxe", "collect_diamond")
INSTRUCTIONS = {
    "collect_wood": "Collect wood from a tree",
    "place_table": "Collect more wood and place a crafting table",
    "make_wood_pickaxe": "Make a wooden pickaxe at the crafting table",
    "collect_stone": "Mine stone with the wooden pickaxe",
    "make_stone_pickaxe": "Make a stone pickaxe at a crafting table",
    "collect_coal": "Mine coal",
    "collect_iron": "Mine iron with the stone pickaxe",
    "place_furnace": "Place a furnace near a crafting table",
    "make_iron_pickaxe": "Make an iron pickaxe at a table and furnace",
    "collect_diamond": "Mine a diamond with the iron pickaxe",
}
ACTIONS = ("noop", "left", "right", "up", "down", "do", "sleep", "place_stone", "place_table",
           "place_furnace", "place_plant", "make_wood_pickaxe", "make_stone_pickaxe",
           "make_iron_pickaxe", "make_wood_sword", "make_stone_sword", "make_iron_sword")

CRAFTAX_API = """\
Craftax-Classic labeling functions have the signature `def event(state) -> bool` and must be
traceable by JAX (`jax.jit(jax.vmap(event))`): use `jnp` (jax.numpy) only, no Python `if` on
array values (use `&`, `|`, `jnp.where`), no loops over traced values. They are evaluated
after every env step on the new state:
- `state.achievements`: bool array [22], True once the achievement was reached this episode
  (it never turns False again). Indices: 0 collect_wood, 1 place_table, 2 eat_cow,
  3 collect_sapling, 4 collect_drink, 5 make_wood_pickaxe, 6 make_wood_sword, 7 place_plant,
  8 defeat_zombie, 9 collect_stone, 10 place_stone, 11 eat_plant, 12 defeat_skeleton,
  13 make_stone_pickaxe, 14 make_stone_sword, 15 wake_up, 16 place_furnace, 17 collect_coal,
  18 collect_iron, 19 collect_diamond, 20 make_iron_pickaxe, 21 make_iron_sword.
- `state.inventory.wood`, `.stone`, `.coal`, `.iron`, `.diamond`, `.sapling`,
  `.wood_pickaxe`, `.stone_pickaxe`, `.iron_pickaxe`, `.wood_sword`, `.stone_sword`,
  `.iron_sword`: int counts (crafting consumes wood, stone, coal and iron).
- `state.map`: int array [64, 64] of blocks; `state.player_position`: int array (row, col).
  Blocks: 2 grass, 3 water, 4 stone, 5 tree, 7 path, 8 coal, 9 iron, 10 diamond,
  11 crafting table, 12 furnace, 13 sand, 14 lava.
- `state.player_health`, `state.player_food`, `state.player_drink`, `state.player_energy`:
  ints 0-9; `state.timestep`: steps taken.
Prefer `state.achievements[i]` for "has done X": inventory counts go down when used.
"""


class CraftaxTaskError(VectorTaskError):
    """A Craftax task the env cannot run; the message names the task."""


def check_env_id(env_id: str, where: str = "") -> str:
    if env_id not in ENV_IDS:
        raise CraftaxTaskError(f"{where + ': ' if where else ''}env {env_id!r}: the craftax "
                               f"family runs {', '.join(ENV_IDS)} (full Craftax is not wired)")
    return env_id


def achievement_index(name: str, where: str = "") -> int:
    try:
        return ACHIEVEMENTS.index(name)
    except ValueError:
        raise CraftaxTaskError(f"{where + ': ' if where else ''}goal {name!r} is not a "
                               f"Craftax-Classic achievement ({', '.join(ACHIEVEMENTS)})") from None


def chain_to(goal: str) -> tuple[str, ...]:
    """The links of the tech tree up to ``goal`` (a link of :data:`DIAMOND_CHAIN`)."""
    if goal not in DIAMOND_CHAIN:
        raise CraftaxTaskError(f"goal {goal!r}: reference machines exist for the links of "
                               f"the diamond chain ({', '.join(DIAMOND_CHAIN)})")
    return DIAMOND_CHAIN[:DIAMOND_CHAIN.index(goal) + 1]


# ------------------------------------------------------------------ the reference machine

GOAL_REWARD = Decimal("1.0")


def reference_larm(goal: str) -> tuple[LARM, str]:
    """The ground-truth LARM of the task ``goal`` and its labeling source.

    States ``u0 .. u{n}``: ``u{i}`` means the first ``i`` links of the chain are done and asks
    for the next; ``u{n}`` is final. Each link pays ``0.5 / (n - 1)`` (rounded down to a
    cent) and the goal 1.0, so no path of sub-goals outweighs the goal and the machine is
    acyclic (Proposition 1). Every non-final state lists the goal first, so the machine is
    final exactly when the env's goal holds. Events read ``state.achievements``, which never
    turn False, so a link done early is caught up one step after the machine reaches it.
    """
    links = chain_to(goal)
    n = len(links)
    states = tuple(f"u{i}" for i in range(n + 1))
    sub = (Decimal("0.5") / max(1, n - 1)).quantize(Decimal("0.01"), rounding=ROUND_DOWN)
    transitions, rewards = [], []
    for i, link in enumerate(links):
        here = states[i]
        if link != goal:
            transitions.append(Transition(here, goal, states[n]))
            rewards.append(RewardEntry(here, goal, states[n], GOAL_REWARD))
        transitions.append(Transition(here, link, states[i + 1]))
        rewards.append(RewardEntry(here, link, states[i + 1],
                                   GOAL_REWARD if link == goal else sub))
        transitions.append(Transition(here, ELSE, here))
    transitions.append(Transition(states[n], ELSE, states[n]))
    instructions = {states[i]: INSTRUCTIONS[link] for i, link in enumerate(links)}
    instructions[states[n]] = "Task complete"
    larm = LARM(states=states, initial_state="u0", transitions=tuple(transitions),
                rewards=tuple(rewards), final_states=(states[n],), instructions=instructions)
    source = "\n\n".join(f"def {link}(state):\n    return state.achievements"
                         f"[{ACHIEVEMENTS.index(link)}]" for link in links) + "\n"
    return larm, source


# ------------------------------------------------------------------ the env, pure functions

def _craftax():
    """Craftax-Classic's pieces (imported on first use: a MiniGrid user never loads them)."""
    from craftax.craftax_classic.envs.craftax_state import EnvParams, StaticEnvParams
    from craftax.craftax_classic.game_logic import craftax_step
    from craftax.craftax_classic.renderer import render_craftax_symbolic
    from craftax.craftax_classic.world_gen import generate_world

    return EnvParams(), StaticEnvParams(), craftax_step, render_craftax_symbolic, generate_world


def _observation_space() -> gym.spaces.Box:
    from craftax.craftax_classic.envs.craftax_symbolic_env import (
        get_flat_map_obs_shape, get_inventory_obs_shape)

    return gym.spaces.Box(0.0, 1.0, (get_flat_map_obs_shape() + get_inventory_obs_shape(),),
                          np.float32)


def _outcome(state, goal, max_steps):
    """(goal reached, episode over without it, truncated) of one state."""
    from craftax.craftax_classic.constants import BlockType

    reached = state.achievements[goal]
    in_lava = state.map[state.player_position[0], state.player_position[1]] == \
        BlockType.LAVA.value
    failed = (state.player_health <= 0) | in_lava
    terminated = reached | failed
    return reached, terminated, (state.timestep >= max_steps) & ~terminated


@dataclass(frozen=True)
class CraftaxTask:
    """One sub-env's task: its goal achievement, LARM, labeling source and embeddings."""

    task_id: str
    goal: int  # index into ACHIEVEMENTS
    larm: LARM
    labeling_source: str
    embeddings: np.ndarray  # [U, dim], one row per compiled LARM state
    max_steps: int = DEFAULT_MAX_STEPS


class CraftaxVectorEnv(LARMVectorEnv):
    """``len(tasks)`` Craftax-Classic sub-envs, sub-env ``b`` after ``tasks[b]``'s goal
    (:class:`~harness.envs.jax_larm.LARMVectorEnv`; observation ``obs=float32 [B, 1345]``,
    Craftax's symbolic view; ``infos["achievements"]``: bool [B, 22]).

    Example:
        >>> larm, source = reference_larm("collect_wood")
        >>> task = CraftaxTask("wood", 0, larm, source, np.eye(2, dtype=np.float32))
        >>> env = CraftaxVectorEnv([task, task])
        >>> obs, infos = env.reset(seed=0)
        >>> obs["obs"].shape, infos["larm_state"].tolist()
        ((2, 1345), [0, 0])
    """

    Error = CraftaxTaskError
    policy = CRAFTAX
    achievement_names = ACHIEVEMENTS

    def __init__(self, tasks: Sequence[CraftaxTask], env_id: str = DEFAULT_ENV,
                 variant: str = "full", reset_slots: int | Sequence[int] = (8, 64),
                 with_larm: bool = True, reset_pool: int = 64):
        # A world costs ~0.8 ms to generate, one at a time or in a batch, and random play at
        # 256 envs ends ~1.5 episodes a step: 8 reset slots generated on every such step,
        # a pool of 64 refilled every ~40 steps costs a fifth of that (benchmarks/env_step.py).
        check_env_id(env_id)
        self.reset_pool = int(reset_pool)
        self.params, self.static, self._step_one, self._render, self._world = _craftax()
        self.goals = jnp.asarray([t.goal for t in tasks], jnp.int32)
        self.max_steps = jnp.asarray([t.max_steps for t in tasks], jnp.int32)
        self._setup(tasks, variant, reset_slots, with_larm, _observation_space(),
                    len(ACTIONS))

    def _label_shape(self):
        return jax.eval_shape(lambda k: self._world(k, self.params, self.static),
                              jax.random.key(0))

    def _env_reset(self, rows, keys):
        return jax.vmap(lambda k: self._world(k, self.params, self.static))(keys)

    def _env_step(self, state, actions, key):
        keys = jax.random.split(jax.random.fold_in(key, 1), self.num_envs)
        step = lambda k, s, a: self._step_one(k, s, a, self.params, self.static)[0]  # noqa: E731
        return jax.vmap(step)(keys, state, actions)

    def _observe(self, state):
        return jax.vmap(self._render)(state)

    def _outcome(self, state):
        reached, terminated, truncated = jax.vmap(_outcome)(state, self.goals, self.max_steps)
        return {"obs": self._observe(state), "reward_env": reached.astype(jnp.float32),
                "terminated": terminated, "truncated": truncated, "success": reached,
                "achievements": state.achievements}


# ------------------------------------------------------------------ one env

class CraftaxEnv(gym.Env):
    """One Craftax-Classic episode stream after one goal, as a plain gymnasium Env (the
    product wrapper, probe samples and the scripted solver use it). ``self.state`` is the
    Craftax ``EnvState`` after the last call, its arrays on the host."""

    metadata = {"render_modes": []}

    def __init__(self, goal: str = "collect_diamond", env_id: str = DEFAULT_ENV,
                 max_steps: int = DEFAULT_MAX_STEPS):
        check_env_id(env_id)
        self.goal, self.max_steps = achievement_index(goal), int(max_steps)
        self.observation_space = _observation_space()
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self._reset, self._step = _jitted()
        self.state, self._key = None, None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key = jax.random.key(int(self.np_random.integers(2**31)))
        self._key, sub = jax.random.split(self._key)
        obs, state = self._reset(sub)
        self.state = jax.device_get(state)
        return np.asarray(obs), {}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        self._key, sub = jax.random.split(self._key)
        obs, state, reached, terminated, truncated = self._step(
            sub, self.state, jnp.asarray(action, jnp.int32), self.goal, self.max_steps)
        self.state = jax.device_get(state)
        return (np.asarray(obs), float(reached), bool(terminated), bool(truncated),
                {"achievements": np.asarray(self.state.achievements)})


_JITTED: list = []


def _jitted():
    """One compiled reset and step for every CraftaxEnv (goal and limit are inputs)."""
    if not _JITTED:
        params, static, step_one, render, world = _craftax()

        def reset(key):
            state = world(key, params, static)
            return render(state), state

        def step(key, state, action, goal, max_steps):
            state = step_one(key, state, action, params, static)[0]
            return (render(state), state) + _outcome(state, goal, max_steps)

        _JITTED.extend((jax.jit(reset), jax.jit(step)))
    return tuple(_JITTED)


def craftax_state(env: gym.Env, obs: Any, info: dict) -> tuple:
    """Craftax labeling input for :class:`LARMWrapper`: ``(state,)``."""
    return (env.unwrapped.state,)
