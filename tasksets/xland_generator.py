"""Our XLand-MiniGrid ruleset generator, built on xminigrid's public goal/rule encodings.

The wheel ships no generator, so this one follows upstream's design: sample a goal, then grow a
production tree backwards from its tiles for ``chain_depth`` levels (each tile of the frontier
is made by a sampled rule from fresh tiles, unless pruned with ``prune_prob``); the leaves are
the initial objects; then distractor rules and distractor objects are added. Every tile is
used once in a ruleset, so "tile X exists" means "X was made or placed".

Differences from upstream, chosen so every generated task is solvable by construction:
distractor rules take only distractor tiles and fresh tiles as inputs (never a chain tile), and
every object is pickable (no goal tiles, which cannot be held). Goals never use AgentOnTile or
positions, as upstream.

Regenerate the shipped files (deterministic by seed)::

    python -m tasksets.xland_generator
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from harness.envs.xland_rules import (
    DIRECTIONS,
    Goal,
    Rule,
    Ruleset,
    Tile,
    write_benchmark,
)

#: Pickable object kinds (ball, square, pyramid, key, hex, star) and the door-free colours.
OBJECTS = (3, 4, 5, 7, 11, 12)
COLORS = (1, 2, 3, 4, 5, 6, 8, 9, 10, 11)


@dataclass(frozen=True)
class Settings:
    """One difficulty level of the generator."""

    chain_depth: int  # production levels grown backwards from the goal's tiles
    prune_prob: float  # chance a frontier tile is placed instead of produced
    max_distractor_rules: int  # uniformly 0..max rules that cannot help the goal
    distractor_objects: int  # extra objects that no useful rule needs


#: Upstream's benchmark levels (medium as docs/facts.md records; the others as upstream's README
#: lists them, to our reading).
SETTINGS = {
    "trivial": Settings(chain_depth=0, prune_prob=0.0, max_distractor_rules=0,
                        distractor_objects=3),
    "small": Settings(chain_depth=1, prune_prob=0.3, max_distractor_rules=2,
                      distractor_objects=2),
    "medium": Settings(chain_depth=2, prune_prob=0.1, max_distractor_rules=3,
                       distractor_objects=2),
    "high": Settings(chain_depth=3, prune_prob=0.1, max_distractor_rules=4,
                     distractor_objects=1),
}

_GOAL_KINDS = [("hold", None), ("near", None), ("tile_near", None),
               *[("tile_near", d) for d in DIRECTIONS], *[("near", d) for d in DIRECTIONS]]
_RULE_KINDS = [("hold", None), ("near", None), ("tile_near", None),
               *[("tile_near", d) for d in DIRECTIONS], *[("near", d) for d in DIRECTIONS]]


class _Tiles:
    """Draws tiles without replacement."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.free = [Tile(k, c) for k in OBJECTS for c in COLORS]

    def draw(self) -> Tile:
        if not self.free:
            raise ValueError("ran out of distinct tiles: lower the chain depth")
        return self.free.pop(int(self.rng.integers(len(self.free))))


def _rule(rng: np.random.Generator, tiles: _Tiles, product: Tile) -> Rule:
    kind, direction = _RULE_KINDS[int(rng.integers(len(_RULE_KINDS)))]
    inputs = (tiles.draw(), tiles.draw()) if kind == "tile_near" else (tiles.draw(),)
    return Rule(kind, inputs, product, direction)


def generate_ruleset(rng: np.random.Generator, settings: Settings,
                     tiles: _Tiles | None = None) -> Ruleset:
    """One ruleset; ``tiles`` (a shared pool) keeps several rulesets' tiles disjoint."""
    tiles = tiles or _Tiles(rng)
    kind, direction = _GOAL_KINDS[int(rng.integers(len(_GOAL_KINDS)))]
    goal = Goal(kind, (tiles.draw(), tiles.draw()) if kind == "tile_near" else (tiles.draw(),),
                direction)
    frontier, rules = list(goal.tiles), []
    for _ in range(settings.chain_depth):
        next_frontier = []
        for tile in frontier:
            if rng.random() < settings.prune_prob:
                next_frontier.append(tile)  # pruned: placed in the room as it is
                continue
            rule = _rule(rng, tiles, tile)
            rules.append(rule)
            next_frontier += rule.inputs
        frontier = next_frontier
    init = list(frontier)
    distractors = [tiles.draw() for _ in range(settings.distractor_objects)]
    n_dead = int(rng.integers(settings.max_distractor_rules + 1))
    for _ in range(n_dead):
        rule = _rule(rng, tiles, tiles.draw())
        # Inputs are distractors (reuse one when possible) so the chain is never consumed.
        if distractors and rng.random() < 0.5:
            rule = Rule(rule.kind, (distractors[int(rng.integers(len(distractors)))],
                                    *rule.inputs[1:]), rule.product, rule.direction)
        rules.append(rule)
        init += [t for t in rule.inputs if t not in init and t not in distractors]
    init += distractors
    order = rng.permutation(len(rules))
    return Ruleset(goal, tuple(rules[i] for i in order), tuple(init))


def generate_benchmark(level: str, n: int, seed: int) -> list[Ruleset]:
    """``n`` rulesets of ``level`` (trivial, small, medium, high); the same for the same seed."""
    if level not in SETTINGS:
        raise ValueError(f"unknown level {level!r}: choose one of {', '.join(SETTINGS)}")
    rng = np.random.default_rng(seed)
    return [generate_ruleset(rng, SETTINGS[level]) for _ in range(n)]


#: The zero-shot set's train skills: one production each and a goal that puts the product
#: next to a placed tile; held out, every pair of products put next to each other, in both
#: orders. The productions are ``hold`` rules (picking the tile up turns it into the product):
#: XLand checks a tile_near goal where a tile is put down, so a product that a ``near`` rule
#: makes in place beside its partner would satisfy the machine's relation but not the env's.
ZEROSHOT_TRAIN = 4


def generate_zeroshot(seed: int = 0, n_train: int = ZEROSHOT_TRAIN
                      ) -> tuple[list[Ruleset], list[str], list[tuple[int, ...]]]:
    """Train tasks T1..Tn, each a skill: make its product P_i (pick up its tile), then put P_i next
    to a placed tile X_i (``tile_near``, the one relation every task asks for). Held out, for
    every ordered pair (i, j) of train tasks, one task: make P_i and P_j from their rules and
    put them next to each other, ``tile_near(P_i, P_j)``. So a held-out task needs exactly two
    train skills' productions and the train goals' relation, in a pairing no train task has and,
    as (j, i), the other order of its instructions; the two X tiles stay in the room as
    distractors. Tiles are disjoint across the train tasks. Returns the rulesets, their splits
    and, per ruleset, the train tasks (indices) whose skills it composes."""
    rng = np.random.default_rng(seed)
    tiles = _Tiles(rng)
    skills = []  # (rule, partner X_i, distractor)
    for _ in range(n_train):
        rule = Rule("hold", (tiles.draw(),), tiles.draw())
        skills.append((rule, tiles.draw(), tiles.draw()))
    rulesets, splits, needs = [], [], []
    for i, (rule, partner, distractor) in enumerate(skills):
        rulesets.append(Ruleset(Goal("tile_near", (rule.product, partner)), (rule,),
                                (rule.inputs[0], partner, distractor)))
        splits.append("train")
        needs.append((i,))
    for i, (rule_i, partner_i, _) in enumerate(skills):
        for j, (rule_j, partner_j, _) in enumerate(skills):
            if i == j:
                continue
            rulesets.append(Ruleset(Goal("tile_near", (rule_i.product, rule_j.product)),
                                    (rule_i, rule_j),
                                    (rule_i.inputs[0], rule_j.inputs[0], partner_i, partner_j)))
            splits.append("held-out")
            needs.append((i, j))
    return rulesets, splits, needs


HERE = os.path.dirname(os.path.abspath(__file__))
#: The files shipped in tasksets/xland/: name -> (level, count, seed).
SHIPPED = {"medium-2k.npz": ("medium", 2048, 0), "trivial-256.npz": ("trivial", 256, 1),
           "small-256.npz": ("small", 256, 2), "high-256.npz": ("high", 256, 3)}


def shipped_path(name: str) -> str:
    return os.path.join(HERE, "xland", name)


ZEROSHOT = ("zeroshot.npz", 103)  # file name, seed


def main() -> None:
    for name, (level, n, seed) in SHIPPED.items():
        path = shipped_path(name)
        write_benchmark(generate_benchmark(level, n, seed), path)
        print(f"{path}: {n} {level} rulesets, seed {seed}, {os.path.getsize(path)} bytes")
    name, seed = ZEROSHOT
    rulesets, splits, _ = generate_zeroshot(seed)
    write_benchmark(rulesets, shipped_path(name))
    print(f"{shipped_path(name)}: zero-shot, {splits.count('train')} train skills + "
          f"{splits.count('held-out')} held-out pairings, seed {seed}")


if __name__ == "__main__":
    main()
