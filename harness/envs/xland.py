"""XLand-MiniGrid with LARMs: a gymnasium vector env in which every sub-env has its own ruleset
and its own LARM, and a single-env gymnasium Env for tools that want one.

The vector env is :class:`harness.envs.jax_larm.LARMVectorEnv` (one compiled call steps
every sub-env, its labeling functions, its LARM and the embedding gather; NEXT_STEP
autoreset) over ``vmap(env.step)`` of xminigrid, each sub-env with its own ruleset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from harness.envs.jax_larm import LARMVectorEnv, VectorTaskError
from harness.envs.xland_rules import DEFAULT_ENV, Ruleset
from harness.larm.labeling import XLAND
from harness.larm.model import LARM

ACTIONS = ("forward", "turn right", "turn left", "pick up", "put down", "toggle")

XLAND_API = """\
XLand-MiniGrid labeling functions have the signature `def event(state) -> bool` and must be
traceable by JAX (`jax.jit(jax.vmap(event))`): use `jnp` (jax.numpy) only, no Python `if` on
array values (use `&`, `|`, `jnp.where`), no loops over traced values. They are evaluated
after every env step on the new state:
- `state.grid`: uint8 array [H, W, 2]; `state.grid[row, col]` is (tile, colour).
- `state.agent.position`: int array (row, col); `state.agent.direction`: 0 up, 1 right,
  2 down, 3 left; `state.agent.pocket`: (tile, colour) held, (0, 0) when empty.
- `state.step_num`: steps taken in the episode.
Directions are absolute: up is row - 1 (towards row 0), right is col + 1.
Tiles: 0 empty, 1 floor, 2 wall, 3 ball, 4 square, 5 pyramid, 6 goal, 7 key, 8 locked door,
9 closed door, 10 open door, 11 hex, 12 star. Colours: 0 empty, 1 red, 2 green, 3 blue,
4 purple, 5 yellow, 6 grey, 7 black, 8 orange, 9 white, 10 brown, 11 pink.
A tile "exists" when it is on the grid or in the pocket. Write tile codes inside
`jnp.array([...])` literals, e.g. `jnp.all(state.agent.pocket == jnp.array([7, 3]))` holds
while the agent carries the blue key.
"""


#: The observation is xminigrid's egocentric view plus one row below it for what the view
#: hides and a policy needs: the heading (XLand's goals and rules use absolute directions,
#: which an egocentric view cannot tell apart) and the pocket (xminigrid leaves the carried
#: object out of the view, where MiniGrid draws it at the agent's cell). In that row cell 0
#: is (HEADING_TILE + direction, 0) and cell 1 the pocket's (tile, colour); the rest is empty.
#: xland-minigrid's own baselines feed the direction to their network for the same reason
#: (its DirectionObservationWrapper).
HEADING_TILE = 13  # after xminigrid's 13 tiles: 13 up, 14 right, 15 down, 16 left


def observe(timestep) -> jax.Array:
    """The observation of ``timestep`` (batched or not): the view and the heading/pocket row."""
    view, agent = timestep.observation, timestep.state.agent
    row = jnp.zeros(view.shape[:-3] + (1,) + view.shape[-2:], view.dtype)
    row = row.at[..., 0, 0, 0].set((HEADING_TILE + agent.direction).astype(view.dtype))
    row = row.at[..., 0, 1, :].set(agent.pocket.astype(view.dtype))
    return jnp.concatenate([view, row], axis=-3)


def observation_space(env, params) -> gym.spaces.Box:
    h, w, c = env.observation_shape(params)
    return gym.spaces.Box(0, 255, (h + 1, w, c), np.uint8)


class XLandTaskError(VectorTaskError):
    """A task the XLand env cannot run; the message names the task."""


@dataclass(frozen=True)
class XLandTask:
    """One sub-env's task: its ruleset, LARM, labeling source and state embeddings."""

    task_id: str
    ruleset: Ruleset
    larm: LARM
    labeling_source: str
    embeddings: np.ndarray  # [U, dim], one row per compiled LARM state


def _make(env_id: str, ruleset: Ruleset | None = None):
    import xminigrid

    try:
        env, params = xminigrid.make(env_id)
    except Exception as e:  # noqa: BLE001 - xminigrid raises bare errors for unknown ids
        raise XLandTaskError(f"unknown XLand env id {env_id!r} ({e})") from None
    if ruleset is not None:
        # Pad to a bucket of 16 (padding rules and tiles are no-ops), so that rulesets of
        # different sizes share one compiled reset/step instead of one compile each.
        params = params.replace(ruleset=_ruleset_arrays(
            ruleset, _bucket(len(ruleset.rules)), _bucket(len(ruleset.init_tiles))))
    return env, params


def _bucket(n: int, size: int = 16) -> int:
    return size * max(1, -(-n // size))


def _ruleset_arrays(ruleset: Ruleset, n_rules: int | None = None, n_tiles: int | None = None):
    from xminigrid.types import RuleSet

    enc = ruleset.encode(n_rules, n_tiles)
    return RuleSet(goal=jnp.asarray(enc["goal"]), rules=jnp.asarray(enc["rules"]),
                   init_tiles=jnp.asarray(enc["init_tiles"]))


# ------------------------------------------------------------------ the vector env

class XLandVectorEnv(LARMVectorEnv):
    """``len(tasks)`` XLand sub-envs, sub-env ``b`` running ``tasks[b]``
    (:class:`~harness.envs.jax_larm.LARMVectorEnv`, whose observation here is
    ``obs=uint8 [B, 6, 5, 2]``: the symbolic 5x5 view and the heading/pocket row,
    :func:`observe`).

    Example:
        >>> from harness.envs.xland_rules import Goal, Ruleset, Tile
        >>> from harness.envs.xland_reference import compile_ruleset
        >>> rs = Ruleset(Goal("hold", (Tile(3, 1),)), (), (Tile(3, 1),))
        >>> ref = compile_ruleset(rs)
        >>> task = XLandTask("hold-red-ball", rs, ref.larm, ref.labeling_source,
        ...                  np.eye(2, dtype=np.float32))
        >>> env = XLandVectorEnv([task, task])
        >>> obs, infos = env.reset(seed=0)
        >>> obs["obs"].shape, obs["larm"].shape, infos["larm_state"].tolist()
        ((2, 6, 5, 2), (2, 2), [0, 0])

    Warning:
        Sub-envs share the env id (grid size) and the compiled step; rules, goals, object
        counts and LARMs may all differ. The first step compiles (seconds).
    """

    Error = XLandTaskError
    policy = XLAND

    def __init__(self, tasks: Sequence[XLandTask], env_id: str = DEFAULT_ENV,
                 variant: str = "full", reset_slots: int | Sequence[int] = (8, 64),
                 with_larm: bool = True):
        from xminigrid.types import RuleSet

        if not tasks:
            raise XLandTaskError("XLandVectorEnv needs at least one task")
        self.env, params = _make(env_id)
        n_rules = max(1, max(len(t.ruleset.rules) for t in tasks))
        n_tiles = max(1, max(len(t.ruleset.init_tiles) for t in tasks))
        encoded = [t.ruleset.encode(n_rules, n_tiles) for t in tasks]
        self.params = params.replace(ruleset=RuleSet(
            goal=jnp.asarray(np.stack([e["goal"] for e in encoded])),
            rules=jnp.asarray(np.stack([e["rules"] for e in encoded])),
            init_tiles=jnp.asarray(np.stack([e["init_tiles"] for e in encoded]))))
        self._setup(tasks, variant, reset_slots, with_larm,
                    observation_space(self.env, params), self.env.num_actions(params))

    # -- the env's part (an env state is an xminigrid TimeStep)
    def _label_shape(self):
        one = jax.tree.map(lambda x: x[0], self.params)
        return jax.eval_shape(self.env.reset, one, jax.random.key(0)).state

    def _label_input(self, timestep):
        return timestep.state

    def _env_reset(self, rows, keys):
        return jax.vmap(self.env.reset)(jax.tree.map(lambda x: x[rows], self.params), keys)

    def _env_step(self, timestep, actions, key):
        return jax.vmap(self.env.step)(self.params, timestep, actions)

    def _observe(self, timestep):
        return observe(timestep)

    def _outcome(self, timestep):
        last = timestep.step_type == 2
        terminated = last & (timestep.discount == 0)
        return {"obs": observe(timestep), "reward_env": timestep.reward,
                "terminated": terminated, "truncated": last & ~terminated,
                "success": terminated & (timestep.reward > 0)}

    def timestep(self, b: int):
        """Sub-env ``b``'s current xminigrid TimeStep (for :class:`XLandEnv` comparisons)."""
        return jax.tree.map(lambda x: x[b], self._carry[0])


# ------------------------------------------------------------------ one env

class XLandEnv(gym.Env):
    """One XLand-MiniGrid episode stream for one ruleset, as a plain gymnasium Env.

    ``self.state`` is the xminigrid ``State`` after the last call (what labeling functions
    take: use ``label_args=xland_state`` with :class:`LARMWrapper`). ``reset(options=
    {"timestep": ts})`` continues from a given TimeStep, e.g. one sub-env of an
    :class:`XLandVectorEnv` (:meth:`XLandVectorEnv.timestep`), so the two can be compared
    step by step.
    """

    metadata = {"render_modes": []}

    def __init__(self, ruleset: Ruleset, env_id: str = DEFAULT_ENV):
        self.ruleset = ruleset
        self.env, self.params = _make(env_id, ruleset)
        self.observation_space = observation_space(self.env, self.params)
        self.action_space = gym.spaces.Discrete(self.env.num_actions(self.params))
        self._reset, self._step = _jitted(env_id)
        self.timestep = None

    @property
    def state(self):
        return self.timestep.state

    def reset_from(self, timestep):
        """Continue from an existing xminigrid TimeStep (e.g. one sub-env of a vector env)."""
        self.timestep = timestep
        return np.asarray(observe(timestep)), {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options={"timestep": ts}`` continues from ``ts`` instead of a fresh episode."""
        super().reset(seed=seed)
        if options and "timestep" in options:
            return self.reset_from(options["timestep"])
        key = jax.random.key(int(self.np_random.integers(2**31)))
        return self.reset_from(self._reset(self.params, key))

    def step(self, action):
        if self.timestep is None:
            raise RuntimeError("call reset() before step()")
        self.timestep = self._step(self.params, self.timestep, jnp.asarray(action, jnp.int32))
        ts = self.timestep
        last = bool(ts.step_type == 2)
        terminated = last and float(ts.discount) == 0.0
        return (np.asarray(observe(ts)), float(ts.reward), terminated,
                last and not terminated, {})


_JITTED: dict[str, tuple[Callable, Callable]] = {}


def _jitted(env_id: str) -> tuple[Callable, Callable]:
    """One compiled reset/step per env id, shared by every XLandEnv (rulesets are inputs)."""
    if env_id not in _JITTED:
        env, _ = _make(env_id)
        _JITTED[env_id] = (jax.jit(env.reset), jax.jit(env.step))
    return _JITTED[env_id]


def xland_state(env: gym.Env, obs: Any, info: dict) -> tuple:
    """XLand labeling input for :class:`LARMWrapper`: ``(state,)``."""
    return (env.unwrapped.state,)
