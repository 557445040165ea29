"""The reference generator for XLand-MiniGrid: compile a ruleset into a LARM, its instructions
and its labeling functions. It is the ground truth for LARM correctness and a baseline row,
never a fallback for a model that failed.

The machine follows the production chain towards the goal. The chain's products are ordered so
that each comes after the tiles it is made from (post-order); state ``u{i}`` means "the first
``i`` products are made" and asks for the next one; the last non-final state asks for the goal.
Two things keep it faithful when the agent works out of order:

* ``made_X`` holds while X *or anything made from X* exists (in the room or in the pocket),
  since later rules consume X; every tile is used once per ruleset, so this is exact.
* Every non-final state lists the goal event first, so the machine is final exactly when the
  env's goal condition holds, even if it lags a sub-goal behind.

Rewards: the goal pays 1.0, each sub-goal ``0.5 / n_subgoals`` (rounded down), so no path of
sub-goals outweighs the goal (Proposition 1's terminal dominance) and there are no cycles.
Labeling functions take the xminigrid ``State`` (``state.grid`` [H, W, 2] of (tile, colour),
``state.agent.position`` (row, col), ``state.agent.pocket`` (tile, colour)) and use only
``jnp``, so they trace under ``jax.jit(jax.vmap(...))``. Tile codes sit inside ``jnp.array``
literals: the vector env traces functions that differ only there once.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import ROUND_DOWN, Decimal

from harness.envs.xland_rules import Goal, Ruleset, Tile, production_chain
from harness.larm.model import ELSE, LARM, RewardEntry, Transition

_PREP = {"up": "above", "down": "below", "left": "left_of", "right": "right_of"}
# "a is <dir> of the agent" -> where the agent stands relative to a
_STAND = {"up": "below", "down": "above", "left": "to the right of", "right": "to the left of"}
_PUT = {"up": "directly above", "down": "directly below", "left": "directly left of",
        "right": "directly right of"}
GOAL_REWARD = Decimal("1.0")


@dataclass(frozen=True)
class ReferenceLARM:
    larm: LARM
    labeling_source: str


def _instruction(kind: str, tiles: tuple[Tile, ...], direction: str | None,
                 position: tuple[int, int] | None = None) -> str:
    names = [t.name for t in tiles]
    if kind == "hold":
        return f"Pick up the {names[0]}"
    if kind == "near":
        if direction is None:
            return f"Go next to the {names[0]}"
        return f"Position yourself {_STAND[direction]} the {names[0]}"
    if kind == "tile_near":
        if direction is None:
            return f"Put the {names[0]} next to the {names[1]}"
        return f"Put the {names[1]} {_PUT[direction]} the {names[0]}"
    if kind == "on_tile":
        return f"Step onto the {names[0]}"
    if kind == "tile_on_position":
        return f"Put the {names[0]} at row {position[0]}, column {position[1]}"
    return f"Go to row {position[0]}, column {position[1]}"


def _tile_literal(tiles: list[Tile]) -> str:
    return "jnp.array([" + ", ".join(f"[{t.kind}, {t.color}]" for t in tiles) + "])"


def _exists_source(name: str, tiles: list[Tile]) -> str:
    return f'''def {name}(state):
    tiles = {_tile_literal(tiles)}
    on_grid = jnp.any(jnp.all(state.grid[:, :, None, :] == tiles[None, None, :, :], axis=-1))
    held = jnp.any(jnp.all(state.agent.pocket[None, :] == tiles, axis=-1))
    return on_grid | held
'''


def _goal_source(name: str, goal: Goal) -> str:
    head = f"def {name}(state):\n"
    t = goal.tiles
    if goal.kind == "hold":
        return head + f"    return jnp.all(state.agent.pocket == {_tile_literal(t[:1])}[0])\n"
    if goal.kind in ("near", "on_tile"):
        offsets = {"near": [(-1, 0), (0, 1), (1, 0), (0, -1)], "on_tile": [(0, 0)]}[goal.kind]
        if goal.direction is not None:
            offsets = [{"up": (-1, 0), "right": (0, 1), "down": (1, 0),
                        "left": (0, -1)}[goal.direction]]
        cells = " | ".join(f"jnp.all(g[y + {dy}, x + {dx}] == tile)" for dy, dx in offsets)
        return head + f'''    tile = {_tile_literal(t[:1])}[0]
    g = state.grid
    y = state.agent.position[0]
    x = state.agent.position[1]
    return {cells}
'''
    if goal.kind == "tile_near":
        # b relative to a: b above a means b at row - 1 of a.
        pairs = {"up": "a[1:, :] & b[:-1, :]", "down": "a[:-1, :] & b[1:, :]",
                 "left": "a[:, 1:] & b[:, :-1]", "right": "a[:, :-1] & b[:, 1:]"}
        chosen = [pairs[goal.direction]] if goal.direction else list(pairs.values())
        return head + f'''    a = jnp.all(state.grid == {_tile_literal(t[:1])}[0], axis=-1)
    b = jnp.all(state.grid == {_tile_literal(t[1:])}[0], axis=-1)
    return {" | ".join(f"jnp.any({p})" for p in chosen)}
'''
    if goal.kind == "tile_on_position":
        r, c = goal.position
        return head + f"    return jnp.all(state.grid[{r}, {c}] == {_tile_literal(t[:1])}[0])\n"
    r, c = goal.position
    return head + f"    return jnp.all(state.agent.position == jnp.array([{r}, {c}]))\n"


def goal_event(goal: Goal) -> str:
    t = [x.ident for x in goal.tiles]
    if goal.kind == "hold":
        return f"holding_{t[0]}"
    if goal.kind == "near":
        return f"near_{t[0]}" if goal.direction is None else \
            f"{t[0]}_{_PREP[goal.direction]}_agent"
    if goal.kind == "tile_near":
        return f"{t[0]}_next_to_{t[1]}" if goal.direction is None else \
            f"{t[1]}_{_PREP[goal.direction]}_{t[0]}"
    if goal.kind == "on_tile":
        return f"on_{t[0]}"
    r, c = goal.position
    return f"{t[0]}_at_{r}_{c}" if t else f"agent_at_{r}_{c}"


def compile_ruleset(ruleset: Ruleset) -> ReferenceLARM:
    chain = production_chain(ruleset)
    made_from = {src: product for product, rule in chain for src in rule.inputs}

    def downstream(tile: Tile) -> list[Tile]:
        out = [tile]
        while out[-1] in made_from:
            out.append(made_from[out[-1]])
        return out

    k = len(chain)
    states = [f"u{i}" for i in range(k + 2)]
    final = states[-1]
    goal = goal_event(ruleset.goal)
    step_reward = (Decimal("0.5") / k).quantize(Decimal("0.01"), ROUND_DOWN) if k else None
    transitions, rewards, instructions, sources = [], [], {}, []
    for i in range(k + 1):
        u = states[i]
        transitions.append(Transition(u, goal, final))
        rewards.append(RewardEntry(u, goal, final, GOAL_REWARD))
        if i < k:
            tile, rule = chain[i]
            event = f"made_{tile.ident}"
            transitions.append(Transition(u, event, states[i + 1]))
            rewards.append(RewardEntry(u, event, states[i + 1], step_reward))
            instructions[u] = _instruction(rule.kind, rule.inputs, rule.direction)
            sources.append(_exists_source(event, downstream(tile)))
        else:
            g = ruleset.goal
            instructions[u] = _instruction(g.kind, g.tiles, g.direction, g.position)
        transitions.append(Transition(u, ELSE, u))
    transitions.append(Transition(final, ELSE, final))
    instructions[final] = "Task complete"
    sources.append(_goal_source(goal, ruleset.goal))
    larm = LARM(states=tuple(states), initial_state="u0", transitions=tuple(transitions),
                rewards=tuple(rewards), final_states=(final,), instructions=instructions)
    return ReferenceLARM(larm, "\n\n".join(sources))
