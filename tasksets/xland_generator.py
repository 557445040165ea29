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


def _subtree(ruleset: Ruleset, product: Tile) -> tuple[list[Rule], list[Tile]]:
    """The rules that make ``product`` from placed tiles, and those placed tiles."""
    producer = {r.product: r for r in ruleset.rules}
    rules: list[Rule] = []
    leaves: list[Tile] = []

    def visit(tile: Tile) -> None:
        if tile in producer:
            for src in producer[tile].inputs:
                visit(src)
            rules.append(producer[tile])
        else:
            leaves.append(tile)

    visit(product)
    return rules, leaves


def generate_zeroshot(seed: int = 0, n_heldout: int = 24) -> tuple[list[Ruleset], list[str]]:
    """Train tasks A and B (medium chains, disjoint tiles) and ``n_heldout`` held-out tasks
    composed from them; the first held-out one is task C. Returns rulesets and splits.

    A held-out task's production steps all occur in A or B (the sub-trees that make its goal
    tiles, copied); its goal is a goal kind of the training distribution applied to products
    of A and B, never one of A's or B's goals. Task C's goal relates a product of A to a
    product of B, so it needs skills from both.
    """
    from harness.envs.xland_rules import production_chain

    rng = np.random.default_rng(seed)
    tiles = _Tiles(rng)
    chain_only = Settings(chain_depth=2, prune_prob=0.0, max_distractor_rules=1,
                          distractor_objects=1)
    a, b = (generate_ruleset(rng, chain_only, tiles) for _ in range(2))
    made = {name: [p for p, _ in production_chain(t)] for name, t in (("A", a), ("B", b))}
    extras = [t for r in (a, b) for t in r.init_tiles
              if not any(t in x.inputs for x in (*a.rules, *b.rules))]
    source = {p: t for t in (a, b) for p, _ in production_chain(t)}
    candidates = []
    for kind, direction in _GOAL_KINDS:
        if kind == "tile_near":
            pairs = [(p, q) for p in made["A"] for q in made["B"]] + \
                    [(q, p) for p in made["A"] for q in made["B"]]
            candidates += [Goal(kind, pair, direction) for pair in pairs]
        else:
            candidates += [Goal(kind, (p,), direction) for p in made["A"] + made["B"]]
    candidates = [g for g in candidates if g not in (a.goal, b.goal)]
    order = rng.permutation(len(candidates))
    c_first = sorted(order, key=lambda i: candidates[i].kind != "tile_near")  # C: A with B
    held = []
    for i in c_first[:1] + [i for i in order if i != c_first[0]][:n_heldout - 1]:
        goal = candidates[i]
        rules, leaves = [], []
        for t in goal.tiles:
            r, lv = _subtree(source[t], t)
            rules += r
            leaves += lv
        held.append(Ruleset(goal, tuple(rules), tuple(leaves + extras)))
    return [a, b, *held], ["train", "train"] + ["held-out"] * len(held)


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
    rulesets, splits = generate_zeroshot(seed)
    write_benchmark(rulesets, shipped_path(name))
    print(f"{shipped_path(name)}: zero-shot A, B + {len(rulesets) - 2} held-out, seed {seed}")


if __name__ == "__main__":
    main()
