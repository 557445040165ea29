"""MiniGrid and BabyAI environments: construction, a fixed-layout wrapper and the env API text
that a labeling-function prompt gives the model (the paper's appendix prompt)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from harness.envs import UnsupportedEnvError

PREFIXES = ("MiniGrid-", "BabyAI-")

MINIGRID_API = """\
Labeling functions take one argument, env: the unwrapped MiniGrid / BabyAI environment, read
after the step. Use only these attributes and methods:

env.grid.get(x, y)     # the object at column x, row y, or None for an empty cell
env.agent_pos          # (x, y) position of the agent (the agent is not an object of the grid)
env.agent_dir          # direction the agent faces: 0 right (+x), 1 down (+y), 2 left, 3 up
env.front_pos          # (x, y) of the cell in front of the agent
env.carrying           # the object the agent holds, or None
env.width, env.height  # grid dimensions; (0, 0) is the top-left cell
env.mission            # the mission string, e.g. "pick up the red ball"

Objects cannot be imported as classes: check their attributes.
- Every object has .type and .color (red, green, blue, purple, yellow, grey).
- Types: "wall", "floor", "door", "key", "ball", "box", "goal", "lava".
- A door (.type == "door") has .is_open and .is_locked (a locked door is closed; the agent can
  stand on a door cell only when the door is open, and grid.get still returns the door there).
- Keys, balls and boxes can be picked up; a key opens the locked door of its own color.
- The agent stands on a goal cell when env.grid.get(*env.agent_pos).type == "goal".
Functions must return a bool, must not change env, and may not import anything.
"""


def _steps(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def describe_view(env) -> str:
    """The agent's view of an unwrapped MiniGrid env as text (the ReAct agent's observation):
    the cell ahead, then every object it sees by position relative to it, then what it
    carries. The view is MiniGrid's own (``gen_obs``): 7x7, the agent at the bottom middle
    facing up, cells behind walls unseen."""
    from minigrid.core.constants import IDX_TO_COLOR, IDX_TO_OBJECT

    image = env.gen_obs()["image"]  # [x, y, (type, color, state)]
    width, height = image.shape[:2]
    ax, ay = width // 2, height - 1  # the agent's cell in its own view
    door_state = {0: "open", 1: "closed", 2: "locked"}

    def name(x: int, y: int) -> str:
        kind, color, state = (int(v) for v in image[x, y])
        obj = IDX_TO_OBJECT.get(kind, "unseen")
        if obj in ("empty", "unseen", "floor"):
            return obj if obj != "floor" else "empty"
        if obj == "door":
            return f"a {door_state.get(state, 'closed')} {IDX_TO_COLOR[color]} door"
        if obj in ("wall", "lava"):
            return obj
        if obj == "goal":
            return "the green goal square"
        return f"a {IDX_TO_COLOR[color]} {obj}"

    ahead = name(ax, ay - 1)
    seen = []
    for y in range(height - 1, -1, -1):
        for x in range(width):
            what = name(x, y)
            if (x, y) == (ax, ay) or what in ("empty", "unseen", "wall"):
                continue
            forward, side = ay - y, x - ax
            where = []
            if forward:
                where.append(_steps(forward, "step ahead", "steps ahead"))
            if side:
                where.append(_steps(abs(side), "step", "steps") + (" right" if side > 0
                                                                    else " left"))
            seen.append(f"{what} {' and '.join(where) or 'here'}")
    carrying = env.carrying
    held = f"a {carrying.color} {carrying.type}" if carrying is not None else "nothing"
    return (f"Ahead of you: {ahead if ahead not in ('empty', 'unseen') else 'an empty cell'}. "
            f"You see: {'; '.join(seen) if seen else 'no objects'}. You carry {held}.")


class FixedLayout(gym.Wrapper):
    """Reset every episode with ``layout_seed``, whatever seed the caller passes, so that each
    episode starts from the same layout (the paper's fixed-layout DoorKey).

    Example:
        >>> import gymnasium as gym, minigrid
        >>> env = FixedLayout(gym.make("MiniGrid-DoorKey-8x8-v0"), layout_seed=3)
        >>> _ = env.reset(seed=0)
        >>> first = env.unwrapped.grid.encode(), tuple(env.unwrapped.agent_pos)
        >>> _ = env.reset(seed=1)
        >>> bool((first[0] == env.unwrapped.grid.encode()).all())
        True
        >>> first[1] == tuple(env.unwrapped.agent_pos)
        True
    """

    def __init__(self, env: gym.Env, layout_seed: int):
        super().__init__(env)
        self.layout_seed = int(layout_seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        return self.env.reset(seed=self.layout_seed, options=options)


class ImageOnly(gym.ObservationWrapper):
    """``Dict(obs=Dict(image, ...), larm)`` -> ``Dict(obs=image, larm)`` (MiniGrid)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Dict(obs=space["obs"]["image"], larm=space["larm"])

    def observation(self, observation: dict) -> dict:
        return {"obs": observation["obs"]["image"], "larm": observation["larm"]}


def register_ids() -> None:
    """Registers MiniGrid's and BabyAI's ids, and the harness's own MiniGrid envs
    (:mod:`harness.envs.tile_sequence`), with gymnasium."""
    import minigrid  # noqa: F401 - registers the MiniGrid and BabyAI ids

    from harness.envs.tile_sequence import register

    register()


def make_minigrid(env_id: str, layout_seed: int | None = None, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id)`` for a ``MiniGrid-*`` or ``BabyAI-*`` id (no env checker), wrapped in
    :class:`FixedLayout` when ``layout_seed`` is given; ``kwargs`` go to ``gym.make``."""
    register_ids()
    if not env_id.startswith(PREFIXES) or env_id not in gym.registry:
        raise UnsupportedEnvError(f"unknown MiniGrid/BabyAI environment id {env_id!r}: "
                                  "expected a registered MiniGrid-* or BabyAI-* id, e.g. "
                                  "MiniGrid-DoorKey-8x8-v0")
    env = gym.make(env_id, disable_env_checker=True, **kwargs)
    if layout_seed is not None:
        env = FixedLayout(env, layout_seed)
    return env


__all__ = ["MINIGRID_API", "FixedLayout", "ImageOnly", "make_minigrid", "register_ids"]
