"""The package's layers run one way, and no module imports itself round a cycle.

Read from the source with ``ast`` (nothing is imported): every ``import`` and ``from ...
import`` of the harness's own packages, at module level or inside a function (a lazy import is
still a dependency), except those under ``if TYPE_CHECKING:``. A planted cycle and a planted
upward import show that the checks can fail.
"""

from __future__ import annotations

import ast
import os
import re
import textwrap

import networkx as nx

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("harness", "llm_serving", "tasksets", "leaderboards")

#: Lowest first. A module may import from its own layer or a lower one; within a layer, the
#: groups may import each other as long as no cycle forms.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("harness", "harness.errors", "harness.provenance", "harness.progress", "harness.quiet",
     "harness.cluster", "harness.safe_yaml", "harness.runs"),
    ("harness.larm",),
    ("harness.envs", "harness.families"),
    ("llm_serving",),
    ("harness.generation",),
    ("tasksets",),
    ("harness.rl",),
    ("harness.eval",),
    ("leaderboards",),
    ("harness.stages",),
    ("harness.pipeline",),
    ("harness.sweep",),
    ("harness.cli",),
)


def _modules(root: str, packages=PACKAGES) -> dict[str, str]:
    """module name -> file, for every .py file of ``packages`` under ``root``."""
    out = {}
    for package in packages:
        for folder, _, files in os.walk(os.path.join(root, package)):
            for name in files:
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    mod = os.path.relpath(path, root)[:-3].replace(os.sep, ".")
                    out[mod.removesuffix(".__init__")] = path
    return out


def _type_checking_only(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return ids


def import_graph(root: str = ROOT, packages=PACKAGES) -> nx.DiGraph:
    """Edges module -> imported module (own packages only), each with the line it is on."""
    modules = _modules(root, packages)
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for mod, path in modules.items():
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read(), path)
        skip = _type_checking_only(tree)
        package = mod if path.endswith("__init__.py") else mod.rpartition(".")[0]
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")
                    parts = parts[:len(parts) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                # "from harness import families" imports the module harness.families
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != mod:
                    graph.add_edge(mod, target, where=f"{os.path.relpath(path, root)}:"
                                                      f"{node.lineno}")
    return graph


def layer_of(mod: str, layers=LAYERS) -> tuple[int, str]:
    best = (-1, "")
    for i, groups in enumerate(layers):
        for group in groups:
            if (mod == group or mod.startswith(group + ".")) and len(group) > len(best[1]):
                best = (i, group)
    return best


def cycles(graph: nx.DiGraph) -> list[list[str]]:
    return [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]


def upward_imports(graph: nx.DiGraph, layers=LAYERS) -> list[str]:
    out = []
    for a, b, data in graph.edges(data=True):
        (la, ga), (lb, gb) = layer_of(a, layers), layer_of(b, layers)
        if lb > la:
            out.append(f"{data['where']}: {a} ({ga}, layer {la}) imports {b} ({gb}, layer {lb})")
    return sorted(out)


def test_every_module_has_a_layer():
    assert [m for m in _modules(ROOT) if layer_of(m)[0] < 0] == []


def test_no_import_cycle():
    graph = import_graph()
    found = cycles(graph)
    assert found == [], "\n".join(
        " <-> ".join(c) + ": " + "; ".join(graph.edges[a, b]["where"] for a in c for b in c
                                          if graph.has_edge(a, b)) for c in found)


def test_layers_run_one_way():
    assert upward_imports(import_graph()) == []


def test_the_checks_find_a_planted_cycle_and_an_upward_import(tmp_path):
    files = {
        "harness/__init__.py": "",
        "harness/larm/__init__.py": "",
        "harness/larm/a.py": "from harness.larm import b\n",
        "harness/larm/b.py": "def f():\n    from .a import g  # lazy, still a cycle\n",
        "harness/envs/__init__.py": "",
        "harness/envs/c.py": "from harness.larm.a import x\n",
        "harness/larm/d.py": textwrap.dedent("""\
            from typing import TYPE_CHECKING
            if TYPE_CHECKING:
                from harness.envs.c import y  # for a type hint only: no edge
            from harness.rl.e import z  # rl is above larm
            """),
        "harness/rl/__init__.py": "",
        "harness/rl/e.py": "",
    }
    for rel, text in files.items():
        os.makedirs(tmp_path / os.path.dirname(rel), exist_ok=True)
        (tmp_path / rel).write_text(text)
    graph = import_graph(str(tmp_path), ("harness",))
    assert cycles(graph) == [["harness.larm.a", "harness.larm.b"]]
    assert not graph.has_edge("harness.larm.d", "harness.envs.c")
    up = upward_imports(graph)
    assert len(up) == 1 and up[0].startswith("harness/larm/d.py:4: harness.larm.d"), up


def test_no_family_switch_outside_families():
    """What a family is lives in harness/families/: no other module compares a family's name
    (task sets name families as data; families.get(name) turns the name into the object)."""
    import re

    switch = re.compile(r"""family\s*(==|!=|in\s*\()|\.family\s*(==|!=)|"""
                        r"""\{\s*"(minigrid|xland|metaworld)"\s*:""")
    found = []
    for mod, path in _modules(ROOT).items():
        if mod.startswith("harness.families"):
            continue
        with open(path, encoding="utf-8") as f:
            for i, line in enumerate(f, 1):
                if switch.search(line):
                    found.append(f"{os.path.relpath(path, ROOT)}:{i}: {line.strip()}")
    assert found == []


#: An algorithm's name compared, tested for membership, or switched on in a dict: what only
#: harness/rl/algos/ may do (everything else asks the Algorithm object).
ALGO_SWITCH = re.compile(
    r"""\balgo\w*\s*(==|!=)\s*["']"""                              # algo == "ppo"
    r"""|\balgo\w*\s+(not\s+)?in\s*[(\[{]\s*["']"""                 # algo in ("dqn", ...)
    r"""|["'](dqn|rainbow|ppo|sac)["']\s*(==|!=|(not\s+)?in\b)"""   # "ppo" == algo
    r"""|\{\s*["'](dqn|rainbow|ppo|sac)["']\s*:""")                  # {"ppo": ..., ...}
#: A family declares the algorithms it trains with and its own preset for one: data, not a
#: switch (``presets = {"ppo": "ppo-xland"}``).
FAMILY_DECLARATION = re.compile(r"^\s*(algos|presets|budget_algo|train_rates)\s*=")


def algorithm_switches(root: str) -> list[str]:
    found = []
    for mod, path in _modules(root).items():
        if mod.startswith("harness.rl.algos"):
            continue
        with open(path, encoding="utf-8") as f:
            for i, line in enumerate(f, 1):
                if mod.startswith("harness.families") and FAMILY_DECLARATION.search(line):
                    continue
                if ALGO_SWITCH.search(line.split("#")[0]):
                    found.append(f"{os.path.relpath(path, root)}:{i}: {line.strip()}")
    return found


def test_no_algorithm_switch_outside_algos():
    """What an algorithm is lives in harness/rl/algos/: no other module compares its name."""
    assert algorithm_switches(ROOT) == []


def test_the_algorithm_check_finds_a_planted_switch(tmp_path):
    planted = {
        "harness/__init__.py": "",
        "harness/rl/__init__.py": "",
        "harness/rl/train.py": 'def f(cfg):\n    return cfg.algo == "ppo"\n',
        "harness/eval/__init__.py": "",
        "harness/eval/x.py": 'EPS = {"dqn": 0.05}\nok = algo in ("dqn", "rainbow")  # two\n',
        "harness/rl/algos/__init__.py": "",
        "harness/rl/algos/ppo.py": 'def mine(algo):\n    return algo == "ppo"\n',
        "harness/families/__init__.py": "",
        "harness/families/xland.py": 'class X:\n    presets = {"ppo": "ppo-xland"}\n',
    }
    for rel, text in planted.items():
        os.makedirs(tmp_path / os.path.dirname(rel), exist_ok=True)
        (tmp_path / rel).write_text(text)
    found = sorted(algorithm_switches(str(tmp_path)))
    assert [f.split(": ", 1)[0] for f in found] == [
        "harness/eval/x.py:1", "harness/eval/x.py:2", "harness/rl/train.py:2"], found
