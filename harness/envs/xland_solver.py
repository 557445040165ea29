"""A scripted solver for XLand-MiniGrid rulesets: works the production chain with breadth-first
navigation, executing on a real :class:`XLandEnv`. Used by tests to produce solved episodes and
to check that generated tasks can be solved; it does not look at any LARM.

Works for the goals and rules our generator draws (hold, near, tile_near, with or without a
direction). It gives up (:class:`SolverError`) when a needed cell is blocked, e.g. the only
cell where a tile must go holds another object.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from harness.envs import SolverError
from harness.envs.xland import XLandEnv
from harness.envs.xland_rules import OFFSETS, Goal, Rule, Tile, production_chain

FORWARD, RIGHT, LEFT, PICK_UP, PUT_DOWN = 0, 1, 2, 3, 4
# xminigrid directions: 0 up, 1 right, 2 down, 3 left
_STEP = ((-1, 0), (0, 1), (1, 0), (0, -1))
_WALKABLE = (1, 6, 10)  # floor, goal, open door
_FLOOR = 1


class _Episode:
    def __init__(self, env: XLandEnv):
        self.env, self.actions, self.done = env, [], False

    # -- state
    @property
    def grid(self) -> np.ndarray:
        return np.asarray(self.env.state.grid)

    @property
    def pos(self) -> tuple[int, int]:
        return tuple(int(v) for v in np.asarray(self.env.state.agent.position))

    @property
    def pocket(self) -> Tile | None:
        k, c = (int(v) for v in np.asarray(self.env.state.agent.pocket))
        return None if k == 0 else Tile(k, c)

    def find(self, tile: Tile) -> tuple[int, int] | None:
        hits = np.argwhere((self.grid[:, :, 0] == tile.kind) & (self.grid[:, :, 1] == tile.color))
        return tuple(int(v) for v in hits[0]) if len(hits) else None

    def exists(self, tile: Tile) -> bool:
        return self.pocket == tile or self.find(tile) is not None

    # -- acting
    def act(self, action: int) -> None:
        if self.done:
            return
        _, _, terminated, truncated, _ = self.env.step(action)
        self.actions.append(action)
        self.done = terminated or truncated

    def navigate(self, arrived, via_forward: bool = False) -> None:
        """Shortest primitive path to an (pos, dir) with ``arrived(pos, dir)``; with
        ``via_forward`` the path must end with a forward action whose result arrives (a
        forward into a blocked cell counts: the agent stays, the action still fires)."""
        grid = self.grid
        start = (self.pos, int(np.asarray(self.env.state.agent.direction)))
        if not via_forward and arrived(*start):
            return
        parents = {start: None}
        queue = deque([start])
        while queue:
            node = queue.popleft()
            (r, c), d = node
            dr, dc = _STEP[d]
            ahead = (r + dr, c + dc)
            moved = ahead if grid[ahead][0] in _WALKABLE else (r, c)
            for action, nxt in ((FORWARD, (moved, d)), (RIGHT, ((r, c), (d + 1) % 4)),
                                (LEFT, ((r, c), (d - 1) % 4))):
                done = arrived(*nxt) and (action == FORWARD or not via_forward)
                if done or nxt not in parents:
                    parents.setdefault(nxt, (node, action))
                    if done:
                        path, at = [action], node
                        while parents[at] is not None:
                            at, a = parents[at]
                            path.append(a)
                        for a in reversed(path):
                            self.act(a)
                        return
                    queue.append(nxt)
        raise SolverError("no path to the next cell")

    def face(self, cell: tuple[int, int]) -> None:
        self.navigate(lambda p, d: (p[0] + _STEP[d][0], p[1] + _STEP[d][1]) == cell)

    def pick_up(self, tile: Tile) -> None:
        if self.pocket == tile:
            return
        self.drop_safely()
        at = self.find(tile)
        if at is None:
            raise SolverError(f"the {tile.name} is nowhere")
        self.face(at)
        self.act(PICK_UP)

    def put_down(self, cell: tuple[int, int]) -> None:
        if self.grid[cell][0] != _FLOOR:
            raise SolverError(f"cell {cell} is not free floor")
        self.face(cell)
        self.act(PUT_DOWN)

    def drop_safely(self) -> None:
        """Put the pocket's tile on a floor cell with only floor around (walls allowed when
        no such cell is left), so that it fires no rule and every side of it stays free."""
        if self.pocket is None:
            return
        grid, h, w = self.grid, *self.grid.shape[:2]
        for allowed in ((_FLOOR,), (_FLOOR, 2)):
            for r in range(1, h - 1):
                for c in range(1, w - 1):
                    around = [grid[r + dr, c + dc][0] for dr, dc in _STEP]
                    if grid[r, c][0] == _FLOOR and all(k in allowed for k in around) and \
                            (r, c) != self.pos:
                        self.put_down((r, c))
                        return
        raise SolverError("no free cell to drop the carried object")

    # -- sub-goals
    def near(self, tile: Tile, direction: str | None) -> None:
        offsets = [OFFSETS[direction]] if direction else list(OFFSETS.values())
        if self.pocket == tile:  # it must be on the grid to be next to the agent
            self.drop_safely()
            if self.find(tile) is None:
                return  # putting it down next to the agent fired the rule already
        at = self.find(tile)
        if at is None:
            raise SolverError(f"the {tile.name} is nowhere")

        def arrived(p, d):
            return any((p[0] + dr, p[1] + dc) == at for dr, dc in offsets)

        try:
            self.navigate(arrived, via_forward=True)
        except SolverError:  # e.g. "below the key" is a wall: move the tile into the open
            self.pick_up(tile)
            self.drop_safely()
            at = self.find(tile)
            self.navigate(arrived, via_forward=True)

    def tile_near(self, a: Tile, b: Tile, direction: str | None) -> None:
        """Make "b is <direction> of a" (any side when None) by carrying one to the other."""
        offsets = [OFFSETS[direction]] if direction else list(OFFSETS.values())
        carried, fixed, sign = (b, a, 1) if self.pocket == b else (a, b, -1)
        self.pick_up(carried)
        at = self.find(fixed)
        if at is None:
            raise SolverError(f"the {fixed.name} is nowhere")
        for dr, dc in offsets:
            cell = (at[0] + sign * dr, at[1] + sign * dc)
            if self.grid[cell][0] == _FLOOR:
                return self.put_down(cell)
        raise SolverError(f"no free cell next to the {fixed.name}")

    def rule(self, rule: Rule) -> None:
        if rule.kind == "hold":
            return self.pick_up(rule.inputs[0])
        if rule.kind == "near":
            return self.near(rule.inputs[0], rule.direction)
        return self.tile_near(*rule.inputs, rule.direction)

    def goal(self, goal: Goal) -> None:
        if goal.kind == "hold":
            if self.pocket == goal.tiles[0]:  # the goal checks on a pick up: put it back first
                self.drop_safely()
            return self.pick_up(goal.tiles[0])
        if goal.kind == "near":
            return self.near(goal.tiles[0], goal.direction)
        if goal.kind == "tile_near":
            return self.tile_near(*goal.tiles, goal.direction)
        raise SolverError(f"goal kind {goal.kind} is not supported by the solver")


def solve(env: XLandEnv) -> list[int]:
    """Actions that solve the episode ``env`` is in (call ``env.reset`` first); the env is
    left at the end of them. Raises :class:`SolverError` when the script cannot proceed."""
    episode = _Episode(env)
    chain = production_chain(env.ruleset)
    made_from = {src: product for product, rule in chain for src in rule.inputs}
    for product, rule in chain:
        # Skip what is made already, or consumed by what it was made for.
        tile, made = product, False
        while tile is not None and not made:
            made, tile = episode.exists(tile), made_from.get(tile)
        if not episode.done and not made:
            episode.rule(rule)
    if not episode.done:
        episode.goal(env.ruleset.goal)
    if not episode.done:
        raise SolverError("the script ended without reaching the goal")
    return episode.actions
