"""A planner for MiniGrid / BabyAI episodes: breadth-first search over macro actions.

A macro is a short primitive-action sequence: navigate to face a cell then ``pickup`` or
``toggle`` it, navigate onto a goal cell or a floor tile, or turn in place to face a free cell
and ``drop`` what the agent carries. Navigation is itself a breadth-first search over (position,
direction) with left / right / forward. Each macro runs on a ``copy.deepcopy`` of the unwrapped
env, so the result is exactly what the env does; search states are deduplicated by (grid
encoding, agent position, agent direction, carried object, and the ``progress`` of an env that
keeps task state out of its grid, as TileSequence does). The search finds a plan with the fewest
macros (not the fewest primitive actions) that ends with the env's own success: terminated with
a positive reward.
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any

import gymnasium as gym

LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE = 0, 1, 2, 3, 4, 5
_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # agent_dir 0 right, 1 down, 2 left, 3 up


class NoSolutionError(RuntimeError):
    """No macro plan of at most ``max_depth`` macros solves the episode."""


def _key(env: Any) -> tuple:
    carrying = env.carrying.encode() if env.carrying is not None else None
    # progress: the task state an env keeps out of its grid (TileSequence's tiles walked)
    return (env.grid.encode().tobytes(), tuple(int(v) for v in env.agent_pos),
            int(env.agent_dir), carrying, getattr(env, "progress", None))


def _passable(env: Any, x: int, y: int) -> bool:
    """A cell navigation may walk through: empty, an open door or floor (not goals, which end
    DoorKey episodes, and not lava)."""
    if not (0 <= x < env.width and 0 <= y < env.height):
        return False
    obj = env.grid.get(x, y)
    return obj is None or (obj.type in ("door", "floor") and obj.can_overlap())


def _navigation(env: Any) -> dict[tuple, tuple]:
    """BFS tree over (x, y, dir) from the agent: node -> (parent, action); the root maps to
    None. Dict order is BFS order, so the first node meeting a condition is a nearest one."""
    x, y = (int(v) for v in env.agent_pos)
    root = (x, y, int(env.agent_dir))
    tree: dict[tuple, Any] = {root: None}
    queue = deque([root])
    while queue:
        node = queue.popleft()
        x, y, d = node
        dx, dy = _DIRS[d]
        moves = [((x, y, (d - 1) % 4), LEFT), ((x, y, (d + 1) % 4), RIGHT)]
        if _passable(env, x + dx, y + dy):
            moves.append(((x + dx, y + dy, d), FORWARD))
        for nxt, action in moves:
            if nxt not in tree:
                tree[nxt] = (node, action)
                queue.append(nxt)
    return tree


def _path(tree: dict[tuple, Any], node: tuple) -> list[int]:
    actions = []
    while tree[node] is not None:
        node, action = tree[node]
        actions.append(action)
    return actions[::-1]


def _macros(env: Any) -> list[list[int]]:
    """The primitive sequences of every macro applicable in ``env``."""
    tree = _navigation(env)
    facing: dict[tuple[int, int], tuple] = {}
    standing: dict[tuple[int, int], tuple] = {}
    for node in tree:  # BFS order: keep the nearest node per cell
        x, y, d = node
        standing.setdefault((x, y), node)
        dx, dy = _DIRS[d]
        facing.setdefault((x + dx, y + dy), node)
    out: list[list[int]] = []
    for j in range(env.height):
        for i in range(env.width):
            obj = env.grid.get(i, j)
            if obj is None:
                continue
            if obj.can_pickup() and env.carrying is None and (i, j) in facing:
                out.append(_path(tree, facing[(i, j)]) + [PICKUP])
            elif obj.type == "door" and not obj.is_open and (i, j) in facing:
                if not obj.is_locked or (env.carrying is not None and env.carrying.type == "key"
                                         and env.carrying.color == obj.color):
                    out.append(_path(tree, facing[(i, j)]) + [TOGGLE])
            elif obj.type in ("goal", "floor"):
                for d, (dx, dy) in enumerate(_DIRS):  # step onto it from a passable neighbour
                    node = standing.get((i - dx, j - dy))
                    if node is not None:
                        turns = _turns(node[2], d)
                        out.append(_path(tree, node) + turns + [FORWARD])
    if env.carrying is not None:
        x, y = (int(v) for v in env.agent_pos)
        for d, (dx, dy) in enumerate(_DIRS):
            fx, fy = x + dx, y + dy
            if 0 <= fx < env.width and 0 <= fy < env.height and env.grid.get(fx, fy) is None:
                out.append(_turns(int(env.agent_dir), d) + [DROP])
    return out


def _turns(start: int, end: int) -> list[int]:
    """The fewest turns from direction ``start`` to ``end``."""
    right = (end - start) % 4
    return [RIGHT] * right if right <= 2 else [LEFT]


def solve(env: gym.Env, max_depth: int = 12) -> list[int]:
    """Primitive actions that solve the current episode of ``env`` (freshly reset, wrapped or
    not) from its current state: after them the env terminates with a positive reward.

    ``env`` itself is not changed. Raises :class:`NoSolutionError` when no plan of at most
    ``max_depth`` macros exists (or every one runs past the env's step limit).

    Example:
        >>> import gymnasium as gym, minigrid
        >>> env = gym.make("MiniGrid-DoorKey-5x5-v0", disable_env_checker=True)
        >>> _ = env.reset(seed=0)
        >>> actions = solve(env)
        >>> for a in actions:
        ...     _, reward, terminated, truncated, _ = env.step(a)
        >>> terminated and reward > 0
        True
    """
    root = copy.deepcopy(env.unwrapped)
    seen = {_key(root)}
    frontier: list[tuple[Any, list[int]]] = [(root, [])]
    for _ in range(max_depth):
        nxt: list[tuple[Any, list[int]]] = []
        for state, plan in frontier:
            for macro in _macros(state):
                child = copy.deepcopy(state)
                done = False
                for i, action in enumerate(macro):
                    _, reward, terminated, truncated, _ = child.step(action)
                    if terminated and reward > 0:
                        return plan + macro[:i + 1]
                    if terminated or truncated:
                        done = True
                        break
                if done:
                    continue
                key = _key(child)
                if key not in seen:
                    seen.add(key)
                    nxt.append((child, plan + macro))
        if not nxt:
            break
        frontier = nxt
    raise NoSolutionError(f"no plan of at most {max_depth} macros (pickup, toggle, go to goal, "
                          f"drop) solves this episode of {env.unwrapped.__class__.__name__} "
                          f"(mission: {getattr(env.unwrapped, 'mission', '?')!r})")


__all__ = ["NoSolutionError", "solve"]
