"""Drawings of a LARM: graphviz DOT always, PNG through a dot program.

States are boxes with their instruction, final states double circles (doubleoctagon when they
carry text), the initial state is marked by an arrow from nowhere, edges carry ``event / reward``
and those with a negative reward are red, like the paper's Meta-World figure. PNG uses Graphviz's
``dot`` when it is on PATH, otherwise ``graphviz-pure`` (a pip dependency of the harness), so a
drawing never needs a system package.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from decimal import Decimal
from pathlib import Path

import graphviz

from harness.errors import HarnessError

from .model import ELSE, LARM


def to_dot(larm: LARM, title: str | None = None) -> str:
    g = graphviz.Digraph("larm", graph_attr={"rankdir": "LR", "fontname": "Helvetica",
                                             **({"label": title, "labelloc": "t"} if title
                                                else {})},
                         node_attr={"fontname": "Helvetica", "fontsize": "11"},
                         edge_attr={"fontname": "Helvetica", "fontsize": "10"})
    finals = set(larm.final_states)
    for s in larm.referenced_states:
        text = larm.instructions.get(s)
        label = s if not text else f"{s}\n" + "\n".join(textwrap.wrap(text, 28))
        shape = ("doublecircle" if not text else "doubleoctagon") if s in finals else \
            ("circle" if not text else "box")
        extra = {"style": "dashed", "color": "gray40"} if s not in larm.states else {}
        g.node(s, label=label, shape=shape, **({"style": "rounded"} if shape == "box" else {}),
               **extra)
    if larm.initial_state is not None:
        g.node("__start", label="", shape="point")
        g.edge("__start", larm.initial_state)
    rewards = larm.reward_table()
    for s in larm.referenced_states:
        for t in larm.outgoing(s):
            r = rewards.get((s, t.event, t.target), Decimal(0))
            label = t.event if r == 0 else f"{t.event} / {r:+}"
            color = "red" if r < 0 else ("gray50" if t.event == ELSE else "black")
            g.edge(s, t.target, label=label, color=color, fontcolor=color)
    return g.source


class RenderError(HarnessError, RuntimeError):
    pass


def dot_program() -> str:
    for name in ("dot", "graphviz-pure"):
        found = shutil.which(name) or shutil.which(name, path=str(Path(sys.executable).parent))
        if found:
            return found
    raise RenderError("no dot program: install graphviz-pure (pip) or Graphviz")


def render_png(larm: LARM, path: str | Path, title: str | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([dot_program(), "-Tpng", "-o", str(path)],
                          input=to_dot(larm, title).encode(), capture_output=True, timeout=60)
    if proc.returncode != 0 or not path.exists():
        raise RenderError(f"dot failed: {proc.stderr.decode(errors='replace')[:300]}")
    return path
