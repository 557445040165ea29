"""YAML from untrusted files (task sets, ``--config``, ``--hp`` values), bounded by what it
*expands* to, not by how it is spelled.

PyYAML shares an alias's node, so a 541-byte "billion laughs" file of 9 levels and 81 aliases
loads instantly and then explodes when anything walks it. A bound on the alias count does not
stop that (81 is few); a bound on the expanded size does: the composed node graph is measured,
each alias counted as often as it is used, before a single Python object is built.
"""

from __future__ import annotations

from typing import Any

import yaml

#: Most nodes a document may expand to (a real task set of 1,000 tasks has about 10,000).
MAX_EXPANDED_NODES = 200_000
#: Deepest nesting of collections.
MAX_DEPTH = 64


class _SafeLoader(yaml.SafeLoader):
    """SafeLoader: plain data only, no Python objects."""


def load(text: str, max_nodes: int = MAX_EXPANDED_NODES, max_depth: int = MAX_DEPTH) -> Any:
    """``text`` as plain data. Raises ``yaml.YAMLError`` for invalid YAML and for a document
    that expands past ``max_nodes`` nodes or nests past ``max_depth`` (the message says which)."""
    loader = _SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _measure(node, max_nodes, max_depth)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _measure(root: yaml.Node, max_nodes: int, max_depth: int) -> None:
    """Expanded size of the node graph, shared nodes counted at every use, without expanding
    it: each node's size is computed once (memoised), children before parents."""
    size: dict[int, int] = {}
    stack: list[tuple[yaml.Node, int, bool]] = [(root, 1, False)]
    on_path: set[int] = set()
    while stack:
        node, depth, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            children = _children(node)
            total = 1 + sum(size[id(c)] for c in children)
            if total > max_nodes:
                raise yaml.YAMLError(f"the document expands to more than {max_nodes:,} values "
                                     "(aliases count at every use): an alias bomb, not data")
            size[key] = total
            continue
        if key in size:
            continue
        if depth > max_depth:
            raise yaml.YAMLError(f"the document nests deeper than {max_depth} levels")
        if key in on_path:  # a recursive alias: no data of ours is infinite
            raise yaml.YAMLError("the document refers to itself (a recursive alias)")
        on_path.add(key)
        stack.append((node, depth, True))
        for child in _children(node):
            if id(child) not in size:
                stack.append((child, depth + 1, False))


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []
