"""A scripted Craftax-Classic player that climbs the tech tree to a goal achievement.

It reads the whole state (map, mobs, inventory), so it is a planner, not a policy: every step
it picks the next thing to get (wood, a table, a pickaxe, stone, coal, iron, a furnace, a
diamond, or water and food when those run low), runs a breadth-first search over the map to
the nearest cell from which that block can be worked (mining through stone once it has a
pickaxe, never through lava), and takes the first action of the path. It exists so that the
labeling checks and the correctness verdicts see the late links of the chain on real
episodes; mobs and hunger still kill it on some worlds, so :func:`solve` tries seeds in turn.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from harness.envs import SolverError

# Craftax-Classic block codes and actions (craftax.craftax_classic.constants)
GRASS, WATER, STONE, TREE, PATH, COAL, IRON, DIAMOND, TABLE, FURNACE, SAND, LAVA = (
    2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14)
WALKABLE = (GRASS, SAND, PATH)
NOOP, LEFT, RIGHT, UP, DOWN, DO = 0, 1, 2, 3, 4, 5
PLACE_STONE, PLACE_TABLE, PLACE_FURNACE = 7, 8, 9
MAKE_WOOD_PICKAXE, MAKE_STONE_PICKAXE, MAKE_IRON_PICKAXE = 11, 12, 13
MOVES = {LEFT: (0, -1), RIGHT: (0, 1), UP: (-1, 0), DOWN: (1, 0)}
NEAR = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]


def _mob_cells(state) -> set[tuple[int, int]]:
    cells = set()
    for mobs in (state.zombies, state.cows, state.skeletons):
        for pos, alive in zip(np.asarray(mobs.position), np.asarray(mobs.mask)):
            if alive:
                cells.add((int(pos[0]), int(pos[1])))
    return cells


def _near(grid: np.ndarray, pos, block: int) -> bool:
    h, w = grid.shape
    return any(0 <= pos[0] + dr < h and 0 <= pos[1] + dc < w and
               grid[pos[0] + dr, pos[1] + dc] == block for dr, dc in NEAR)


def _path_action(state, targets: set[tuple[int, int]], mine_stone: bool) -> int | None:
    """The first action towards working one of ``targets`` (adjacent and facing it), or
    None when none is reachable."""
    grid = np.asarray(state.map)
    h, w = grid.shape
    start = (int(state.player_position[0]), int(state.player_position[1]))
    facing = int(state.player_direction)
    mobs = _mob_cells(state)
    first: dict[tuple[int, int], int | None] = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        for move, (dr, dc) in MOVES.items():
            nxt = (cell[0] + dr, cell[1] + dc)
            if not (0 <= nxt[0] < h and 0 <= nxt[1] < w) or nxt in first:
                continue
            if nxt in targets:  # work it from here
                if cell == start:
                    return DO if facing == move else move
                return first[cell]
            block = grid[nxt]
            passable = block in WALKABLE or (mine_stone and block == STONE)
            if not passable or nxt in mobs or block == LAVA:
                continue
            step = first[cell] if cell != start else move
            if cell == start and block == STONE:  # dig the first cell of the path
                step = DO if facing == move else move
            first[nxt] = step
            queue.append(nxt)
    return None


def _place(state, action: int, keep: tuple[int, ...] = ()) -> int:
    """``action`` (a placement) when the facing cell is free, else a step towards a free
    cell, preferring steps after which the blocks in ``keep`` are still near."""
    grid = np.asarray(state.map)
    pos = (int(state.player_position[0]), int(state.player_position[1]))
    mobs = _mob_cells(state)
    dr, dc = MOVES.get(int(state.player_direction), (0, 0))
    ahead = (pos[0] + dr, pos[1] + dc)
    if grid[ahead] in WALKABLE and ahead not in mobs:
        return action
    free = [m for m, (dr, dc) in MOVES.items() if grid[pos[0] + dr, pos[1] + dc] in WALKABLE
            and (pos[0] + dr, pos[1] + dc) not in mobs]
    kept = [m for m in free if all(_near(grid, (pos[0] + MOVES[m][0], pos[1] + MOVES[m][1]), b)
                                   for b in keep)]
    if kept or free:
        return (kept or free)[0]
    return DO  # walled in: dig


def _cells(state, block: int) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(np.asarray(state.map) == block))}


#: Wood to gather before the first craft: a table (2) and a pickaxe (1) per pickaxe the goal
#: needs, each table placed where the craft happens.
_WOOD = {"place_table": 2, "make_wood_pickaxe": 3, "collect_stone": 3,
         "make_stone_pickaxe": 6}
_IRON_GOALS = ("collect_coal", "collect_iron", "place_furnace", "make_iron_pickaxe",
               "collect_diamond")


def next_action(state, goal: str) -> int:
    """The scripted player's action in ``state`` on the way to ``goal``."""
    inv = state.inventory
    grid = np.asarray(state.map)
    pos = (int(state.player_position[0]), int(state.player_position[1]))
    wood, stone = int(inv.wood), int(inv.stone)
    has_wp, has_sp, has_ip = (int(inv.wood_pickaxe) > 0, int(inv.stone_pickaxe) > 0,
                              int(inv.iron_pickaxe) > 0)
    for z, alive in zip(np.asarray(state.zombies.position), np.asarray(state.zombies.mask)):
        offset = (int(z[0]) - pos[0], int(z[1]) - pos[1])
        if alive and offset in MOVES.values():  # a zombie next to the player: fight it
            move = next(m for m, d in MOVES.items() if d == offset)
            return DO if int(state.player_direction) == move else move
    if int(state.player_drink) <= 4:
        act = _path_action(state, _cells(state, WATER), has_wp)
        if act is not None:
            return act
    if int(state.player_food) <= 4:
        cows = {(int(c[0]), int(c[1])) for c, alive in
                zip(np.asarray(state.cows.position), np.asarray(state.cows.mask)) if alive}
        act = _path_action(state, cows, has_wp)
        if act is not None:
            return act
    if goal == "collect_wood":
        return _toward(state, TREE)
    table_near = _near(grid, pos, TABLE)
    if not has_wp:
        if wood < _WOOD.get(goal, 9) and not (table_near and wood >= 1):
            return _toward(state, TREE)
        if not table_near:
            return _place(state, PLACE_TABLE)
        return MAKE_WOOD_PICKAXE
    if stone < (3 if goal in _IRON_GOALS else 1) and not has_ip:
        return _toward(state, STONE)
    if not has_sp:
        return _craft(state, MAKE_STONE_PICKAXE, table_near)
    if goal in _IRON_GOALS and int(inv.coal) < 1 and not has_ip:
        return _toward(state, COAL)
    if int(inv.iron) < 1 and not has_ip:
        return _toward(state, IRON)
    if not has_ip:
        if not table_near:
            return _craft(state, NOOP, table_near)
        if not _near(grid, pos, FURNACE):
            return _place(state, PLACE_FURNACE, keep=(TABLE,)) if stone >= 2 else \
                _toward(state, STONE)
        return _craft(state, MAKE_IRON_PICKAXE, table_near)
    return _toward(state, DIAMOND)


def _toward(state, block: int) -> int:
    act = _path_action(state, _cells(state, block), int(state.inventory.wood_pickaxe) > 0)
    return NOOP if act is None else act


def _craft(state, action: int, table_near: bool) -> int:
    """``action`` at a table: place one first where none is near (wood for it and the
    item), gathering wood when short."""
    if table_near and int(state.inventory.wood) >= 1:
        return action
    if int(state.inventory.wood) < 3:
        return _toward(state, TREE)
    return _place(state, PLACE_TABLE)


def solve(env, goal: str, seed: int = 0, tries: int = 8, max_steps: int = 3000
          ) -> tuple[int, list[int], list]:
    """(seed, actions, states after each action) of the first of ``tries`` worlds from
    ``seed`` on which the scripted player reaches ``goal`` in ``env`` (a
    :class:`harness.envs.craftax.CraftaxEnv`); :class:`SolverError` when it dies on all."""
    from harness.envs.craftax import ACHIEVEMENTS

    index = ACHIEVEMENTS.index(goal)
    for attempt in range(seed, seed + tries):
        env.reset(seed=attempt)
        actions, states = [], []
        for _ in range(max_steps):
            actions.append(next_action(env.state, goal))
            _, _, terminated, truncated, info = env.step(actions[-1])
            states.append(env.state)
            if info["achievements"][index]:
                return attempt, actions, states
            if terminated or truncated:
                break
    raise SolverError(f"the scripted player reached {goal} on none of {tries} worlds from "
                      f"seed {seed}")
