"""TileSequence: a MiniGrid room whose task state the observation does not show.

Three floor tiles of different colors lie in a walled room. The mission names an order; stepping
on the tile that comes next in it advances the episode's hidden progress, stepping on any other
tile does nothing, and the episode succeeds (MiniGrid's reward, 1 - 0.9 * steps / max_steps) on
the last one. The tiles look the same before and after they are stepped on, so how far the agent
has come is in no observation: only a reward machine's state (z_u) carries it. That is the kind
of task counterfactual experience (CRM) was made for, unlike DoorKey, whose machine state the
image shows (a carried key, an open door).

Registered with gymnasium as ``MiniGrid-TileSequence-7x7-v0`` and ``-11x11-v0`` (built on
MiniGrid's own ``MiniGridEnv``, not one of MiniGrid's ids); ``order`` is a constructor
keyword, so a task set picks the order with ``env_kwargs``.

Example:
    >>> import gymnasium as gym
    >>> from harness.envs.tile_sequence import register
    >>> register()
    >>> env = gym.make("MiniGrid-TileSequence-7x7-v0", disable_env_checker=True)
    >>> _ = env.reset(seed=0)
    >>> env.unwrapped.mission
    'step on the red tile, then the blue tile, then the yellow tile'
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Floor
from minigrid.minigrid_env import MiniGridEnv

ENV_ID = "MiniGrid-TileSequence-7x7-v0"
#: every registered id -> its grid size (walls included)
ENV_IDS = {ENV_ID: 7, "MiniGrid-TileSequence-11x11-v0": 11}
COLORS = ("red", "green", "blue", "purple", "yellow", "grey")


def mission_text(order: Sequence[str]) -> str:
    return "step on the " + ", then the ".join(f"{c} tile" for c in order)


def _mission(first: str, second: str, third: str) -> str:
    # module level, not a lambda: solved episodes and probes pickle the env
    return mission_text((first, second, third))


class TileSequenceEnv(MiniGridEnv):
    """Step on the floor tiles of ``order`` in that order (see the module's docstring); tile
    and agent positions are drawn anew every episode. ``progress`` is how many tiles of the
    order the agent has stepped on so far."""

    def __init__(self, size: int = 7, order: Sequence[str] = ("red", "blue", "yellow"),
                 max_steps: int | None = None, **kwargs):
        order = tuple(order)
        if len(order) != 3 or len(set(order)) != 3 or not set(order) <= set(COLORS):
            raise ValueError(f"TileSequence order {order!r}: expected three distinct colors "
                             f"among {', '.join(COLORS)}")
        self.order, self.progress = order, 0
        space = MissionSpace(mission_func=_mission, ordered_placeholders=[[c] for c in order])
        super().__init__(mission_space=space, grid_size=size,
                         max_steps=max_steps or 4 * size * size, **kwargs)

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        for color in sorted(self.order, key=COLORS.index):  # the layout does not follow the order
            self.place_obj(Floor(color))
        self.place_agent()
        self.progress = 0
        self.mission = mission_text(self.order)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        cell = self.grid.get(*self.agent_pos)
        if cell is not None and cell.type == "floor" and cell.color == self.order[self.progress]:
            self.progress += 1
            if self.progress == len(self.order):
                terminated, reward = True, self._reward()
        return obs, reward, terminated, truncated, info


def register() -> None:
    """Registers :data:`ENV_IDS` with gymnasium (once)."""
    for env_id, size in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:TileSequenceEnv",
                         kwargs={"size": size})


__all__ = ["ENV_ID", "ENV_IDS", "TileSequenceEnv", "mission_text", "register"]
