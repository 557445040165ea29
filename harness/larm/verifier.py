"""Static checks of a LARM, as structured diagnostics.

Every check of docs/design.md is here, each with a stable code (:data:`diagnostics.CODES`). The
graph checks (reachability, a path to a final state, Proposition 1's positive-reward cycles and
terminal dominance) run over the whole machine, on the transitions that the step rule can
actually fire (:meth:`LARM.outgoing`); final states are absorbing, so their own transitions take
no part. Sums are exact (rewards are Decimals).
"""

from __future__ import annotations

import difflib
import keyword
from dataclasses import dataclass
from decimal import Decimal
from typing import Iterable

import networkx as nx

from .diagnostics import Diagnostic, diagnostic
from .model import ELSE, LARM, is_absorbing
from .text import SECTIONS


@dataclass(frozen=True)
class Coverage:
    """Labeling functions against the machine's events."""

    missing: tuple[str, ...]
    extra: tuple[str, ...]
    misnamed: tuple[tuple[str, str], ...]  # (function name, the event it was probably meant for)


def labeling_coverage(events: Iterable[str], functions: Iterable[str]) -> Coverage:
    events, functions = list(dict.fromkeys(events)), list(dict.fromkeys(functions))
    missing = [e for e in events if e not in functions]
    extra = [f for f in functions if f not in events]
    misnamed = []
    for fn in list(extra):
        close = difflib.get_close_matches(fn, missing, n=1, cutoff=0.75)
        if close:
            misnamed.append((fn, close[0]))
            extra.remove(fn)
            missing.remove(close[0])
    return Coverage(tuple(missing), tuple(extra), tuple(misnamed))


def verify(larm: LARM, labeling_functions: Iterable[str] | None = None,
           gamma: float | None = None) -> list[Diagnostic]:
    """All diagnostics of ``larm``, sorted by line. ``labeling_functions`` are the names of the
    functions that label it; when given, their coverage of the events is checked too. With
    ``gamma`` (the discount training uses), cycles that pay under it are reported too."""
    out: list[Diagnostic] = []
    out += _declarations(larm)
    out += _transitions(larm)
    out += _rewards(larm)
    out += _graph(larm)
    if gamma is not None:
        out += discounted_cycle_diagnostics(larm, gamma)
    out += _instructions(larm)
    if labeling_functions is not None:
        out += _coverage(larm, labeling_functions)
    return sorted(out, key=lambda d: (d.line or 0, d.code))


def _declarations(larm: LARM) -> list[Diagnostic]:
    out = []
    declared = set(larm.states)
    states_line = larm.lines.get("STATES")
    seen: set[str] = set()
    for s in larm.states:
        if s in seen:
            out.append(diagnostic("duplicate-state", f"state {s} is listed twice in STATES",
                                  states_line, state=s))
        seen.add(s)
    first_use: dict[str, int | None] = {}
    for t in larm.transitions:
        for s in (t.source, t.target):
            first_use.setdefault(s, t.line)
    for r in larm.rewards:
        for s in (r.source, r.target):
            first_use.setdefault(s, r.line)
    if larm.initial_state is not None:
        first_use.setdefault(larm.initial_state, larm.lines.get("INITIAL_STATE"))
    for s in larm.final_states:
        first_use.setdefault(s, larm.lines.get("FINAL_STATES"))
    for s in larm.instructions:
        first_use.setdefault(s, larm.lines.get("INSTRUCTIONS"))
    for s, line in first_use.items():
        if s not in declared:
            out.append(diagnostic("undeclared-state", f"state {s} is used but not declared in "
                                  "STATES", line, state=s))
    in_transitions = {s for t in larm.transitions for s in (t.source, t.target)}
    for s in dict.fromkeys(larm.states):
        if s not in in_transitions and s != larm.initial_state:
            out.append(diagnostic("unused-state", f"state {s} is declared but appears in no "
                                  "transition", states_line, state=s))
    if larm.initial_state is None:
        out.append(diagnostic("initial-state-missing", "the machine has no INITIAL_STATE line"))
    for s in larm.referenced_states:
        if _bad_name(s) or s == ELSE:
            out.append(diagnostic("invalid-name", f"{s!r} cannot be a state name",
                                  first_use.get(s, states_line), name=s))
    return out


def _bad_name(name: str) -> bool:
    # Section names are reserved: "STATES: ..." in an INSTRUCTIONS block reads as a header.
    return keyword.iskeyword(name) or name.startswith("__") or name in SECTIONS


def _transitions(larm: LARM) -> list[Diagnostic]:
    out = []
    first: dict[tuple[str, str], object] = {}
    for t in larm.transitions:
        if t.event != ELSE and _bad_name(t.event):
            out.append(diagnostic("invalid-name", f"event {t.event!r} is not a valid Python "
                                  "function name", t.line, name=t.event))
        earlier = first.get((t.source, t.event))
        if earlier is None:
            first[(t.source, t.event)] = t
        elif earlier.target == t.target:
            out.append(diagnostic("duplicate-transition", f"({t.source}, {t.event}) -> "
                                  f"{t.target} is listed again (first on line {earlier.line})",
                                  t.line))
        else:
            out.append(diagnostic("conflicting-transition", f"({t.source}, {t.event}) goes to "
                                  f"{earlier.target} on line {earlier.line} and to {t.target} "
                                  "here; this one can never fire", t.line))
    first_line = _first_lines(larm)
    with_else = {t.source for t in larm.transitions if t.is_else}
    for s in larm.referenced_states:
        if s in first_line and s not in with_else and s not in larm.final_states:
            out.append(diagnostic("missing-else", f"state {s} has no else transition; when "
                                  "none of its events holds it stays in place", first_line[s],
                                  state=s))
    return out


def _first_lines(larm: LARM) -> dict[str, int | None]:
    """Each source state's first transition line (one pass, not one per state)."""
    out: dict[str, int | None] = {}
    for t in larm.transitions:
        out.setdefault(t.source, t.line)
    return out


def _rewards(larm: LARM) -> list[Diagnostic]:
    out = []
    fireable = {(t.source, t.event, t.target) for s in larm.referenced_states
                for t in larm.outgoing(s)}
    listed = {(t.source, t.event, t.target) for t in larm.transitions}
    seen: dict[tuple[str, str, str], object] = {}
    for r in larm.rewards:
        text = f"({r.source}, {r.event}, {r.target})"
        if r.key not in listed:
            hint = ""
            actual = [t.target for t in larm.outgoing(r.source) if t.event == r.event]
            if actual:
                hint = f"; ({r.source}, {r.event}) goes to {actual[0]}"
            out.append(diagnostic("reward-without-transition", f"reward for {text}, which is "
                                  f"not a transition{hint}", r.line))
        elif r.key not in fireable:
            out.append(diagnostic("reward-without-transition", f"reward for {text}, which is "
                                  "shadowed by an earlier transition and never fires", r.line))
        earlier = seen.get(r.key)
        if earlier is None:
            seen[r.key] = r
        elif earlier.value == r.value:
            out.append(diagnostic("duplicate-reward", f"reward for {text} is listed again",
                                  r.line))
        else:
            out.append(diagnostic("conflicting-reward", f"{text} is given {earlier.value} on "
                                  f"line {earlier.line} and {r.value} here", r.line))
    return out


def transition_graph(larm: LARM) -> nx.MultiDiGraph:
    """The transitions the step rule can fire, as a multigraph; edge key = event, with
    ``reward`` (Decimal) and ``line``. Final states keep no outgoing edges (absorbing); a state
    without an else transition gets its implicit else self-loop."""
    graph = nx.MultiDiGraph()
    graph.add_nodes_from(larm.referenced_states)
    rewards = larm.reward_table()
    finals = set(larm.final_states)
    for s in larm.referenced_states:
        if s in finals:
            continue
        outgoing = larm.outgoing(s)
        for t in outgoing:
            graph.add_edge(s, t.target, key=t.event, line=t.line,
                           reward=rewards.get((s, t.event, t.target), Decimal(0)))
        if not any(t.is_else for t in outgoing):
            graph.add_edge(s, s, key=ELSE, line=None, reward=Decimal(0))
    return graph


def _best_edges(graph: nx.MultiDiGraph) -> nx.DiGraph:
    """Collapse parallel edges to the one with the largest reward; weight = -reward, so that
    shortest paths are the highest-paying walks and negative cycles are positive-reward ones."""
    best = nx.DiGraph()
    best.add_nodes_from(graph)
    for u, v, event, data in graph.edges(keys=True, data=True):
        if not best.has_edge(u, v) or data["reward"] > best[u][v]["reward"]:
            best.add_edge(u, v, event=event, reward=data["reward"], line=data["line"],
                          weight=-data["reward"])
    return best


def positive_cycles(larm: LARM, best: nx.DiGraph | None = None
                    ) -> list[tuple[list[str], list[str], Decimal]]:
    """One positive-reward cycle per strongly connected component that has one:
    ``(states u_i..u_i, events, sum)``. Bellman-Ford over the whole machine, any cycle length.
    ``best`` is ``_best_edges(transition_graph(larm))`` when the caller has it already."""
    best = best if best is not None else _best_edges(transition_graph(larm))
    order = {s: i for i, s in enumerate(larm.referenced_states)}
    found = []
    for u in best:
        if best.has_edge(u, u) and best[u][u]["reward"] > 0:
            found.append(_cycle(best, [u, u]))
    # A self-loop is a cycle of its own, and one that pays nothing cannot make a longer cycle
    # positive: the search below runs without them.
    loops = best.copy()
    loops.remove_edges_from([(u, u) for u in best if best.has_edge(u, u)])
    for component in nx.strongly_connected_components(loops):
        if len(component) < 2:
            continue
        sub = loops.subgraph(component)
        states = _negative_cycle(sub, sorted(component, key=order.get))
        cycle = _cycle(sub, _rotate(states, order)) if states else None
        if cycle is not None and cycle[2] <= 0:  # never trust a search unchecked
            raise AssertionError(f"Bellman-Ford returned a non-positive cycle {cycle}")
        if cycle:
            found.append(cycle)
    # Same machine, same report: start each cycle at its earliest-declared state.
    return sorted(found, key=lambda c: order[c[0][0]])


def _negative_cycle(graph: nx.DiGraph, nodes: list[str]) -> list[str] | None:
    """A cycle of negative total ``weight`` as ``[a, ..., a]``, or None. Bellman-Ford from a
    virtual source joined to every node. After each round the predecessor graph is searched
    for a cycle (O(nodes)): any cycle there has negative weight, and one usually shows within
    a few rounds, where waiting for round n took minutes on a 5,000-state machine. (networkx's
    find_negative_cycle raises "detected but not found" on some machines, so it is not used.)"""
    dist = {v: Decimal(0) for v in nodes}
    pred: dict[str, str] = {}
    edges = [(u, v, d["weight"]) for u, v, d in graph.edges(data=True)]
    for _ in range(len(nodes)):
        relaxed = False
        for u, v, w in edges:
            if dist[u] + w < dist[v]:
                dist[v], pred[v], relaxed = dist[u] + w, u, True
        if not relaxed:
            return None
        cycle = _predecessor_cycle(pred, nodes)
        if cycle is not None:
            return cycle
    raise AssertionError("Bellman-Ford relaxed in round n without a predecessor cycle")


def _predecessor_cycle(pred: dict[str, str], nodes: list[str]) -> list[str] | None:
    """A cycle of the predecessor graph as ``[a, ..., a]`` in edge order, or None."""
    walk_of: dict[str, str] = {}
    for start in nodes:
        node = start
        while node is not None and node not in walk_of:
            walk_of[node] = start
            node = pred.get(node)
        if node is not None and walk_of[node] == start:  # this walk closed on itself
            cycle, back = [node], pred[node]
            while back != node:
                cycle.append(back)
                back = pred[back]
            cycle.append(node)
            return cycle[::-1]
    return None


def _rotate(cycle: list[str], order: dict[str, int]) -> list[str]:
    ring = cycle[:-1]
    start = min(range(len(ring)), key=lambda i: order[ring[i]])
    ring = ring[start:] + ring[:start]
    return ring + ring[:1]


def _cycle(graph: nx.DiGraph, states: list[str]) -> tuple[list[str], list[str], Decimal]:
    pairs = list(zip(states, states[1:]))
    return (states, [graph[a][b]["event"] for a, b in pairs],
            sum((graph[a][b]["reward"] for a, b in pairs), Decimal(0)))


def _path(states: list[str], events: list[str]) -> str:
    """``u0 (e) -> u1 (f) -> u0``: a cycle as the diagnostics print it."""
    return " -> ".join(f"{a} ({e})" for a, e in zip(states, events)) + f" -> {states[-1]}"


def _graph(larm: LARM) -> list[Diagnostic]:
    out = []
    if larm.initial_state is None:
        return out
    graph = transition_graph(larm)
    u0 = larm.initial_state
    reachable = nx.descendants(graph, u0) | {u0}
    lines = _first_lines(larm)
    first_line = {s: lines.get(s) for s in graph}
    for s in larm.referenced_states:
        if s not in reachable:
            out.append(diagnostic("unreachable-state", f"state {s} cannot be reached from {u0}",
                                  first_line[s], state=s))
    finals = [f for f in larm.final_states if f in graph]
    if not finals:
        out.append(diagnostic("no-final-state", "the machine has no final state: no "
                              "FINAL_STATES line, and no absorbing state is entered with the "
                              "largest reward on its path (see the inference rule)",
                              larm.lines.get("TRANSITION_FUNCTION")))
    elif not reachable & set(finals):
        out.append(diagnostic("no-path-to-final", f"no final state ({', '.join(finals)}) can "
                              f"be reached from {u0}", larm.lines.get("INITIAL_STATE")))
    else:
        can_finish = set(finals).union(*(nx.ancestors(graph, f) for f in finals))
        for s in larm.referenced_states:
            if s in reachable and s not in can_finish:
                out.append(diagnostic("dead-end-state", f"from state {s} no final state can be "
                                      "reached", first_line[s], state=s))
    for f in larm.final_states:
        if f == u0:
            out.append(diagnostic("initial-state-final", f"the initial state {u0} is final",
                                  larm.lines.get("INITIAL_STATE")))
        if not is_absorbing(larm, f):
            out.append(diagnostic("final-state-not-absorbing", f"final state {f} lists "
                                  "transitions to other states; they are ignored",
                                  first_line.get(f), state=f))
    best = _best_edges(graph)
    cycles = positive_cycles(larm, best)
    for states, events, total in cycles:
        out.append(diagnostic("positive-reward-cycle",
                              f"cycle {_path(states, events)} sums to {total} > 0",
                              best[states[0]][states[1]]["line"], cycle=states, events=events,
                              sum=total))
    if not cycles and finals:
        out += _terminal_dominance(larm, best, reachable)
    return out


#: Simple cycles the discounted check looks at, at most (a hostile machine can have
#: exponentially many; the search then says it stopped).
CYCLE_LIMIT = 20_000


def discounted_positive_cycles(larm: LARM, gamma: float, limit: int = CYCLE_LIMIT,
                               best: nx.DiGraph | None = None
                               ) -> tuple[list[tuple[list[str], list[str], Decimal, Decimal]],
                                          bool]:
    """Cycles whose rewards sum to zero or less but pay under the discount ``gamma``: an agent
    that goes round them one transition per env step from their best state earns
    ``sum_i gamma^i r_i > 0`` a lap (DoorKey's pick up the key +r, drop it -r: r (1 - gamma)).
    Waiting before the paying-back transitions only earns more. Returns
    ([(states, events, sum, discounted lap value)], whether the search stopped at ``limit``).
    ``best`` is ``_best_edges(transition_graph(larm))`` when the caller has it already."""
    import itertools

    if not 0 < gamma < 1:
        raise ValueError(f"gamma = {gamma}: a discount is in (0, 1)")
    g = Decimal(str(gamma))
    best = best if best is not None else _best_edges(transition_graph(larm))
    order = {s: i for i, s in enumerate(larm.referenced_states)}
    found = []
    cycles = itertools.islice(nx.simple_cycles(best), limit + 1)
    n = 0
    for n, ring in enumerate(cycles, 1):
        if n > limit:
            break
        rewards = [best[a][b]["reward"] for a, b in zip(ring, ring[1:] + ring[:1])]
        if sum(rewards) > 0 or max(rewards) <= 0:  # Proposition 1's own error, or never pays
            continue
        lap = [sum(g ** i * r for i, r in enumerate(rewards[k:] + rewards[:k]))
               for k in range(len(ring))]
        k = max(range(len(ring)), key=lambda j: (lap[j], -order[ring[j]]))
        if lap[k] > 0:
            states = ring[k:] + ring[:k]
            cycle = _cycle(best, states + states[:1])
            found.append((cycle[0], cycle[1], cycle[2], lap[k]))
    return sorted(found, key=lambda c: (order[c[0][0]], len(c[0]))), n > limit


def discounted_cycle_diagnostics(larm: LARM, gamma: float) -> list[Diagnostic]:
    if larm.initial_state is None:
        return []
    best = _best_edges(transition_graph(larm))
    cycles, stopped = discounted_positive_cycles(larm, gamma, best=best)
    out = []
    for states, events, total, lap in cycles:
        out.append(diagnostic(
            "discounted-positive-cycle", f"cycle {_path(states, events)} sums to {total} but pays "
            f"{float(lap):.4g} a lap at gamma {gamma} (more if it waits before paying back): "
            "the agent can farm it",
            best[states[0]][states[1]]["line"], cycle=states, events=events, sum=total,
            gamma=gamma, lap=lap))
    if stopped:
        out.append(diagnostic("discounted-positive-cycle", f"the discounted cycle check "
                              f"stopped after {CYCLE_LIMIT:,} cycles; more may pay",
                              larm.lines.get("TRANSITION_FUNCTION"), gamma=gamma))
    return out


def best_non_terminal_return(larm: LARM, best: nx.DiGraph | None = None
                             ) -> tuple[Decimal, str] | None:
    """The highest return of a trajectory from the initial state that never enters a final
    state, and where it ends; None when it is unbounded (a positive cycle) or undefined.
    Without positive cycles this is a longest-path problem: Bellman-Ford on negated rewards."""
    finals = set(larm.final_states)
    if larm.initial_state is None or larm.initial_state in finals:
        return None
    best = best if best is not None else _best_edges(transition_graph(larm))
    inner = best.subgraph(n for n in best if n not in finals)
    try:
        distance = nx.single_source_bellman_ford_path_length(inner, larm.initial_state)
    except nx.NetworkXUnbounded:
        return None
    end = min(distance, key=lambda s: (distance[s], s != larm.initial_state))
    return -distance[end], end


def _terminal_dominance(larm: LARM, best: nx.DiGraph, reachable: set[str]) -> list[Diagnostic]:
    found = best_non_terminal_return(larm, best)
    if found is None:
        return []
    ceiling, end = found
    finals = set(larm.final_states)
    rewards = larm.reward_table()
    out = []
    for s in larm.referenced_states:
        if s in finals or s not in reachable:
            continue
        for t in larm.outgoing(s):
            if t.target in finals:
                r = rewards.get((s, t.event, t.target), Decimal(0))
                if not r > ceiling:
                    out.append(diagnostic(
                        "terminal-dominance", f"({s}, {t.event}) -> {t.target} pays {r}, but a "
                        f"non-terminal trajectory from {larm.initial_state} to {end} "
                        f"collects {ceiling}; the final reward must be larger",
                        t.line, reward=r, non_terminal_return=ceiling))
    return out


def _instructions(larm: LARM) -> list[Diagnostic]:
    missing = [s for s in dict.fromkeys(larm.states) if s not in larm.instructions]
    if not missing:
        return []
    return [diagnostic("missing-instruction", f"{'state' if len(missing) == 1 else 'states'} "
                       f"{', '.join(missing)} {'has' if len(missing) == 1 else 'have'} no "
                       "instruction (add an INSTRUCTIONS: block)", larm.lines.get("INSTRUCTIONS"),
                       states=missing)]


def _coverage(larm: LARM, functions: Iterable[str]) -> list[Diagnostic]:
    line_of = {t.event: t.line for t in reversed(larm.transitions)}
    return coverage_diagnostics(larm.events, functions, line_of)


def coverage_diagnostics(events: Iterable[str], functions: Iterable[str],
                         line_of: dict[str, int | None] | None = None) -> list[Diagnostic]:
    """Missing, extra and misnamed labeling functions as diagnostics; ``line_of`` gives each
    event's first line in the machine's text, when there is one."""
    cov = labeling_coverage(events, functions)
    line_of = line_of or {}
    out = [diagnostic("event-without-labeling-function", f"event {e} has no labeling function",
                      line_of.get(e), event=e) for e in cov.missing]
    out += [diagnostic("labeling-function-without-event", f"labeling function {f} matches no "
                       "event of the machine", None, function=f) for f in cov.extra]
    out += [diagnostic("labeling-function-misnamed", f"labeling function {f} matches no event; "
                       f"did you mean {e}?", line_of.get(e), function=f, event=e)
            for f, e in cov.misnamed]
    return out
