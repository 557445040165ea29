"""XLand-MiniGrid rulesets as small frozen values: decode/encode xminigrid's integer encodings,
describe them in plain English, and read/write benchmark files.

A ruleset is a goal, production rules and the initial objects. The classes mirror
``xminigrid.core.goals`` / ``core.rules`` (ids and encodings are theirs), but stay plain Python
so that generators, descriptions and the reference compiler need no tracing.

Directions are absolute: *up* is towards row 0 (``row - 1``), *right* towards the last column.
Note the paper's goal table swaps the ids of AgentOnPosition (6 in code) and TileOnPosition (5).
"""

from __future__ import annotations

import bz2
import io
import os
import pickle
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from harness.errors import HarnessError

TILE_NAMES = {0: "empty", 1: "floor", 2: "wall", 3: "ball", 4: "square", 5: "pyramid",
              6: "goal", 7: "key", 8: "locked door", 9: "closed door", 10: "open door",
              11: "hex", 12: "star"}
COLOR_NAMES = {0: "empty", 1: "red", 2: "green", 3: "blue", 4: "purple", 5: "yellow",
               6: "grey", 7: "black", 8: "orange", 9: "white", 10: "brown", 11: "pink"}
DIRECTIONS = ("up", "right", "down", "left")
#: (row, column) offset of each direction.
OFFSETS = {"up": (-1, 0), "right": (0, 1), "down": (1, 0), "left": (0, -1)}

GOAL_LEN, RULE_LEN = 5, 7
# xminigrid ids -> (kind, direction)
GOAL_IDS = {0: ("empty", None), 1: ("hold", None), 2: ("on_tile", None), 3: ("near", None),
            4: ("tile_near", None), 5: ("tile_on_position", None),
            6: ("agent_on_position", None),
            **{7 + i: ("tile_near", d) for i, d in enumerate(DIRECTIONS)},
            **{11 + i: ("near", d) for i, d in enumerate(DIRECTIONS)}}
RULE_IDS = {0: ("empty", None), 1: ("hold", None), 2: ("near", None), 3: ("tile_near", None),
            **{4 + i: ("tile_near", d) for i, d in enumerate(DIRECTIONS)},
            **{8 + i: ("near", d) for i, d in enumerate(DIRECTIONS)}}
_GOAL_CODES = {v: k for k, v in GOAL_IDS.items()}
_RULE_CODES = {v: k for k, v in RULE_IDS.items()}


#: The grid a task runs on unless its task set names another.
DEFAULT_ENV = "XLand-MiniGrid-R1-9x9"


class RulesetError(HarnessError, ValueError):
    """A ruleset or benchmark file that cannot be read; the message names where."""


@dataclass(frozen=True, order=True)
class Tile:
    kind: int
    color: int

    def __post_init__(self) -> None:
        # xminigrid stores both as uint8: a code past that range is refused here, by name,
        # not as an OverflowError where it is encoded.
        for what, value in (("tile kind", self.kind), ("colour", self.color)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
                    not 0 <= int(value) <= 255:
                raise RulesetError(f"{what} {value!r} is not a tile code (a whole number "
                                   "from 0 to 255)")

    @property
    def name(self) -> str:
        return f"{COLOR_NAMES.get(self.color, f'color{self.color}')} " \
               f"{TILE_NAMES.get(self.kind, f'tile{self.kind}')}"

    @property
    def ident(self) -> str:
        """A Python identifier: ``red_ball``."""
        return self.name.replace(" ", "_")

    def encode(self) -> tuple[int, int]:
        return (self.kind, self.color)


@dataclass(frozen=True)
class Goal:
    """``kind`` in hold, near, tile_near, on_tile, tile_on_position, agent_on_position.
    ``direction`` (tile_near, near only): tile_near(a, b, "up") means b is one tile above a;
    near(a, "up") means a is one tile above the agent."""

    kind: str
    tiles: tuple[Tile, ...] = ()
    direction: str | None = None
    position: tuple[int, int] | None = None  # (row, column)

    def __post_init__(self) -> None:
        if self.position is not None and not all(
                isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                and 0 <= int(v) <= 255 for v in self.position):
            raise RulesetError(f"goal position {self.position!r} is not a grid cell (two whole "
                               "numbers from 0 to 255)")

    def encode(self) -> np.ndarray:
        body: list[int] = [v for t in self.tiles for v in t.encode()]
        if self.position is not None:
            body += list(self.position)
        return _pad([_GOAL_CODES[(self.kind, self.direction)], *body], GOAL_LEN)


@dataclass(frozen=True)
class Rule:
    """``inputs`` -> ``product``. hold(a): picking up a turns it into the product in the
    pocket; near(a[, dir]): after a move, a next to the agent turns into the product;
    tile_near(a, b[, dir]): a and b put next to each other merge into the product."""

    kind: str
    inputs: tuple[Tile, ...]
    product: Tile
    direction: str | None = None

    def encode(self) -> np.ndarray:
        body = [v for t in (*self.inputs, self.product) for v in t.encode()]
        return _pad([_RULE_CODES[(self.kind, self.direction)], *body], RULE_LEN)


@dataclass(frozen=True)
class Ruleset:
    goal: Goal
    rules: tuple[Rule, ...]
    init_tiles: tuple[Tile, ...]

    def encode(self, n_rules: int | None = None, n_tiles: int | None = None
               ) -> dict[str, np.ndarray]:
        """xminigrid's arrays, rules and tiles padded with empties to the given counts."""
        n_rules = max(1, len(self.rules) if n_rules is None else n_rules)
        n_tiles = max(1, len(self.init_tiles) if n_tiles is None else n_tiles)
        rules = np.zeros((n_rules, RULE_LEN), np.uint8)
        for i, r in enumerate(self.rules):
            rules[i] = r.encode()
        tiles = np.zeros((n_tiles, 2), np.uint8)
        for i, t in enumerate(self.init_tiles):
            tiles[i] = t.encode()
        return {"goal": self.goal.encode(), "rules": rules, "init_tiles": tiles,
                "num_rules": np.int64(len(self.rules))}

    @classmethod
    def decode(cls, goal: Sequence[int], rules: Sequence[Sequence[int]],
               init_tiles: Sequence[Sequence[int]], where: str = "ruleset") -> Ruleset:
        return cls(decode_goal(goal, where), tuple(
            r for i, enc in enumerate(rules)
            if (r := decode_rule(enc, f"{where}, rule {i}")) is not None),
            tuple(Tile(int(k), int(c)) for k, c in np.asarray(init_tiles).reshape(-1, 2)
                  if int(k) != 0))

    @property
    def objects(self) -> tuple[Tile, ...]:
        return self.init_tiles


def _pad(values: list[int], n: int) -> np.ndarray:
    return np.array(values + [0] * (n - len(values)), np.uint8)


def _tile(enc, i: int) -> Tile:
    return Tile(int(enc[i]), int(enc[i + 1]))


def decode_goal(enc: Sequence[int], where: str = "goal") -> Goal:
    enc = [int(v) for v in np.asarray(enc).reshape(-1)]
    if len(enc) != GOAL_LEN or enc[0] not in GOAL_IDS:
        raise RulesetError(f"{where}: not an xminigrid goal encoding: {enc}")
    kind, direction = GOAL_IDS[enc[0]]
    if kind == "empty":
        raise RulesetError(f"{where}: the goal is empty (EmptyGoal never succeeds)")
    if kind in ("hold", "near", "on_tile"):
        return Goal(kind, (_tile(enc, 1),), direction)
    if kind == "tile_near":
        return Goal(kind, (_tile(enc, 1), _tile(enc, 3)), direction)
    if kind == "tile_on_position":
        return Goal(kind, (_tile(enc, 1),), position=(enc[3], enc[4]))
    return Goal(kind, (), position=(enc[1], enc[2]))


def decode_rule(enc: Sequence[int], where: str = "rule") -> Rule | None:
    enc = [int(v) for v in np.asarray(enc).reshape(-1)]
    if len(enc) != RULE_LEN or enc[0] not in RULE_IDS:
        raise RulesetError(f"{where}: not an xminigrid rule encoding: {enc}")
    kind, direction = RULE_IDS[enc[0]]
    if kind == "empty":
        return None
    if kind == "tile_near":
        return Rule(kind, (_tile(enc, 1), _tile(enc, 3)), _tile(enc, 5), direction)
    return Rule(kind, (_tile(enc, 1),), _tile(enc, 3), direction)


# ---------------------------------------------------------------- plain English

def production_chain(ruleset: Ruleset) -> list[tuple[Tile, Rule]]:
    """The products the goal needs, each after the tiles it is made from."""
    producer: dict[Tile, Rule] = {}
    for rule in ruleset.rules:
        producer.setdefault(rule.product, rule)
    chain: list[tuple[Tile, Rule]] = []
    seen: set[Tile] = set()

    def visit(tile: Tile) -> None:
        if tile in seen:
            return  # a cycle or a shared tile in a foreign file: each product once
        seen.add(tile)
        rule = producer.get(tile)
        if rule is None:
            return
        for source in rule.inputs:
            visit(source)
        chain.append((tile, rule))

    for tile in ruleset.goal.tiles:
        visit(tile)
    return chain


def _relation(a: str, b: str, direction: str | None) -> str:
    """'b is directly above a' style, for tile_near(a, b, direction)."""
    if direction is None:
        return f"the {a} and the {b} are on neighbouring tiles"
    where = {"up": "directly above (one row up from)", "down": "directly below (one row down "
             "from)", "left": "directly left of (one column left of)",
             "right": "directly right of (one column right of)"}[direction]
    return f"the {b} is {where} the {a}"


def _agent_relation(a: str, direction: str | None) -> str:
    if direction is None:
        return f"you stand on a tile next to the {a} (up, down, left or right of it)"
    where = {"up": "directly above you (one row up)", "down": "directly below you (one row "
             "down)", "left": "directly left of you (one column left)",
             "right": "directly right of you (one column right)"}[direction]
    return f"the {a} is {where}"


def describe_goal(goal: Goal) -> str:
    names = [t.name for t in goal.tiles]
    if goal.kind == "hold":
        return f"pick up the {names[0]} and hold it"
    if goal.kind == "near":
        return f"move so that {_agent_relation(names[0], goal.direction)}"
    if goal.kind == "tile_near":
        return f"put objects down so that {_relation(names[0], names[1], goal.direction)}"
    if goal.kind == "on_tile":
        return f"step onto the {names[0]}"
    if goal.kind == "tile_on_position":
        return f"put the {names[0]} at row {goal.position[0]}, column {goal.position[1]}"
    return f"go to row {goal.position[0]}, column {goal.position[1]}"


def describe_rule(rule: Rule) -> str:
    a, p = rule.inputs[0].name, rule.product.name
    if rule.kind == "hold":
        return f"if you pick up the {a}, it turns into {_a(p)} in your hands"
    if rule.kind == "near":
        return f"if you move so that {_agent_relation(a, rule.direction)}, the {a} turns " \
               f"into {_a(p)}"
    b = rule.inputs[1].name
    return f"if you put an object down so that {_relation(a, b, rule.direction)}, the two " \
           f"merge into {_a(p)} (one of them disappears, the {p} takes the other's place)"


def describe_ruleset(ruleset: Ruleset) -> str:
    """Goal, rules (all of them: the agent cannot know which help) and objects."""
    lines = [f"Goal: {describe_goal(ruleset.goal)}."]
    if ruleset.rules:
        lines.append("Rules (some may not help with the goal):")
        lines += [f"{i + 1}. {describe_rule(r).capitalize()}." for i, r in
                  enumerate(ruleset.rules)]
    else:
        lines.append("Rules: none.")
    lines.append("Objects in the room: " + ", ".join(t.name for t in ruleset.init_tiles) + ".")
    lines.append("Directions are absolute: up is towards the top row of the grid, right is "
                 "towards the last column. Rules and the goal are checked after each action "
                 "(pick up, put down, move forward).")
    return "\n".join(lines)


# ---------------------------------------------------------------- benchmark files

#: The arrays a benchmark file holds (xminigrid's names).
BENCHMARK_KEYS = ("goals", "rules", "init_tiles", "num_rules")
#: The most a pickled benchmark may decompress to (upstream's medium-3m is about 260 MB).
MAX_PICKLE_BYTES = 1 << 30


def write_benchmark(rulesets: Sequence[Ruleset], path: str) -> None:
    """A ``.npz`` of xminigrid's four arrays: a format that cannot run code when read."""
    if not rulesets:
        raise RulesetError(f"{path}: no rulesets to write")
    if not path.endswith(".npz"):
        raise RulesetError(f"{path}: benchmark files are written as .npz")
    n_rules = max(1, max(len(r.rules) for r in rulesets))
    n_tiles = max(len(r.init_tiles) for r in rulesets)
    enc = [r.encode(n_rules, n_tiles) for r in rulesets]
    data = {"goals": np.stack([e["goal"] for e in enc]),
            "rules": np.stack([e["rules"] for e in enc]),
            "init_tiles": np.stack([e["init_tiles"] for e in enc]),
            "num_rules": np.array([e["num_rules"] for e in enc], np.int64)}
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    np.savez_compressed(path, **data)


class _ArraysOnly(pickle.Unpickler):
    """An unpickler that builds numpy arrays and nothing else: upstream's benchmark files are
    bz2 pickles of a dict of arrays, and a pickle that names any other callable (os.system,
    ...) is refused before anything runs."""

    ALLOWED = {("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray",
                                                          "_reconstruct"),
               ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.numeric", "_frombuffer"),
               ("numpy._core.numeric", "_frombuffer"),
               ("_codecs", "encode")}  # protocol 2's bytes (latin-1 text back to bytes)

    def find_class(self, module: str, name: str):
        if (module, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(f"it names {module}.{name}, and a benchmark pickle "
                                         "may only build numpy arrays (a pickle can run code)")
        found = super().find_class(module, name)
        if name == "ndarray":  # ndarray(shape, dtype) allocates: bounded first
            return _BoundedArray
        if name == "_reconstruct":  # _reconstruct(subtype, shape, dtype) allocates too
            return _bounded(found, 1)
        return found


def _check_npz(path: str) -> None:
    """Bound an ``.npz`` by what its members declare (shape times dtype, read from each
    ``.npy`` header) before any member is decompressed: a few MB of zeros can claim GBs."""
    import zipfile

    total = 0
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(f)
            if dtype.hasobject:
                raise ValueError(f"member {info.filename} holds Python objects")
            total += int(np.prod(shape, dtype=object)) * dtype.itemsize
            if total > MAX_PICKLE_BYTES:
                raise ValueError(f"its arrays declare more than {MAX_PICKLE_BYTES:,} bytes")


def _check_shape(args: tuple, kwargs: dict, shape_at: int) -> None:
    """Refuse an array constructor's shape (at ``args[shape_at]``, dtype after it) whose
    bytes pass the bound, before it allocates."""
    shape = args[shape_at] if len(args) > shape_at else kwargs.get("shape", ())
    dtype = np.dtype(args[shape_at + 1] if len(args) > shape_at + 1
                     else kwargs.get("dtype", float))
    dims = (shape,) if isinstance(shape, int) else tuple(shape)
    if not all(isinstance(d, int) and d >= 0 for d in dims) or \
            int(np.prod(dims, dtype=object)) * dtype.itemsize > MAX_PICKLE_BYTES:
        raise pickle.UnpicklingError(f"an array of shape {dims} is past the "
                                     f"{MAX_PICKLE_BYTES:,}-byte bound")


def _bounded(make, shape_at: int):
    def checked(*args, **kwargs):
        _check_shape(args, kwargs, shape_at)
        return make(*args, **kwargs)
    return checked


class _BoundedArray(np.ndarray):
    """``numpy.ndarray`` as a benchmark pickle may call it: bounded first."""

    def __new__(cls, *args, **kwargs):
        _check_shape(args, kwargs, 0)
        return np.ndarray.__new__(cls, *args, **kwargs)


def benchmark_arrays(path: str) -> dict[str, np.ndarray]:
    """xminigrid's four arrays from a benchmark file: ``.npz`` (read with allow_pickle=False)
    or an upstream bz2 pickle (through :class:`_ArraysOnly`, at most ``MAX_PICKLE_BYTES``)."""
    if not os.path.isfile(path):
        raise RulesetError(f"{path}: no such benchmark file")
    try:
        if path.endswith(".npz"):
            _check_npz(path)
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        else:
            with bz2.open(path, "rb") as f:
                raw = f.read(MAX_PICKLE_BYTES + 1)
            if len(raw) > MAX_PICKLE_BYTES:
                raise ValueError(f"it decompresses to more than {MAX_PICKLE_BYTES:,} bytes")
            data = _ArraysOnly(io.BytesIO(raw)).load()
        if not isinstance(data, dict) or not set(BENCHMARK_KEYS) <= set(data):
            raise ValueError(f"expected the arrays {', '.join(BENCHMARK_KEYS)}")
        arrays = {k: np.asarray(data[k]) for k in BENCHMARK_KEYS}
        if any(a.dtype.kind not in "iubf" for a in arrays.values()):
            raise ValueError("expected numeric arrays")
    except Exception as e:  # noqa: BLE001 - any corruption: zip, bz2, pickle, keys, dtypes
        raise RulesetError(f"{path}: not an xminigrid benchmark file ({type(e).__name__}: "
                           f"{e})") from None
    return arrays


def read_benchmark(path: str, indices: Iterable[int] | None = None) -> list[Ruleset]:
    """Rulesets of a benchmark file (ours or upstream's); see :func:`benchmark_arrays`."""
    arrays = benchmark_arrays(path)
    goals, rules, tiles = arrays["goals"], arrays["rules"], arrays["init_tiles"]
    if goals.ndim != 2 or rules.ndim != 3 or tiles.ndim != 3 or \
            not len(goals) == len(rules) == len(tiles):
        raise RulesetError(f"{path}: benchmark arrays have shapes goals {goals.shape}, rules "
                           f"{rules.shape}, init_tiles {tiles.shape}")
    chosen = range(len(goals)) if indices is None else list(indices)
    out = []
    for i in chosen:
        if not 0 <= i < len(goals):
            raise RulesetError(f"{path}: ruleset {i} out of range (the file has {len(goals)})")
        out.append(Ruleset.decode(goals[i], rules[i], tiles[i], f"{path}, ruleset {i}"))
    return out


def _a(name: str) -> str:
    return ("an " if name[0] in "aeiou" else "a ") + name
