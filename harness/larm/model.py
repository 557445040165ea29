"""The Language-Aligned Reward Machine as an immutable value.

A :class:`LARM` records a machine exactly as it was written, including its mistakes (undeclared
states, rewards on transitions that do not exist, duplicate transitions): the verifier reports
them, nothing here repairs them. Rewards are :class:`~decimal.Decimal` so that the literal a
model wrote survives a round trip (``0.20`` stays ``0.20``) and so that cycle sums are exact
(``0.1 + 0.2 - 0.3`` is zero, not ``5.5e-17``; Proposition 1 is decided on exact sums).

The step rule (docs/design.md), implemented plainly in :meth:`LARM.step` and as tables in
:mod:`harness.larm.runtime`: in state ``u``, the events of ``u``'s outgoing transitions are
evaluated in the order they are listed and the first that holds fires; if none holds, the
``else`` transition fires (an implicit self-loop when ``u`` has none). The reward is
``R(u, e, u')``, zero when not listed. Final states are absorbing and give no reward.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from decimal import Decimal
from functools import cached_property
from typing import Callable, Iterable, Mapping

ELSE = "else"


@dataclass(frozen=True)
class Transition:
    """``(source, event) -> target``; ``event`` is :data:`ELSE` for the default transition."""

    source: str
    event: str
    target: str
    line: int | None = field(default=None, compare=False)

    @property
    def is_else(self) -> bool:
        return self.event == ELSE


@dataclass(frozen=True)
class RewardEntry:
    """``(source, event, target) -> value`` from the REWARD_FUNCTION section."""

    source: str
    event: str
    target: str
    value: Decimal
    line: int | None = field(default=None, compare=False)

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.source, self.event, self.target)


@dataclass(frozen=True)
class LARM:
    """A reward machine with one natural-language instruction per state.

    Example:
        >>> from harness.larm import parse_larm
        >>> m = parse_larm('''
        ... STATES: u0, u1
        ... INITIAL_STATE: u0
        ... TRANSITION_FUNCTION:
        ... (u0, has_key) -> u1
        ... (u0, else) -> u0
        ... (u1, else) -> u1
        ... REWARD_FUNCTION:
        ... (u0, has_key, u1) -> 1.0
        ... ''')
        >>> m.final_states
        ('u1',)
        >>> m.step("u0", lambda event: event == "has_key")
        ('u1', Decimal('1.0'), 'has_key')

    Warning:
        ``final_states`` is always resolved: when the text has no ``FINAL_STATES:`` line it holds
        the inferred ones (:func:`infer_final_states`), so two machines compare equal whether
        their final states were written or inferred.
    """

    states: tuple[str, ...]
    initial_state: str | None
    transitions: tuple[Transition, ...]
    rewards: tuple[RewardEntry, ...] = ()
    final_states: tuple[str, ...] = ()
    instructions: Mapping[str, str] = field(default_factory=dict)
    # Source line of each section header / declaration, for diagnostics; not part of equality.
    lines: Mapping[str, int] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        # Freeze the mappings so that the value really is immutable. Instructions are one
        # trimmed, non-empty text each: what the text format can hold and the embedder sees.
        instructions = {}
        for state, text in dict(self.instructions).items():
            if not isinstance(text, str) or not text.strip():
                raise ValueError(f"the instruction of {state} must be non-empty text")
            instructions[state] = text.strip()
        object.__setattr__(self, "instructions", _FrozenDict(instructions))
        object.__setattr__(self, "lines", _FrozenDict(self.lines))

    def __hash__(self) -> int:
        return hash((self.states, self.initial_state, self.transitions, self.rewards,
                     self.final_states, tuple(sorted(self.instructions.items()))))

    # ---- derived views -------------------------------------------------------------------
    # Derived views are cached on the instance (the value is immutable, so they never go stale).
    @cached_property
    def events(self) -> tuple[str, ...]:
        """Event names in order of first appearance in TRANSITION_FUNCTION (``else`` excluded)."""
        seen: dict[str, None] = {}
        for t in self.transitions:
            if not t.is_else:
                seen.setdefault(t.event, None)
        return tuple(seen)

    @cached_property
    def referenced_states(self) -> tuple[str, ...]:
        """Declared states first, then any state used without being declared, in order of use."""
        seen: dict[str, None] = dict.fromkeys(self.states)
        if self.initial_state is not None:
            seen.setdefault(self.initial_state, None)
        for t in self.transitions:
            seen.setdefault(t.source, None)
            seen.setdefault(t.target, None)
        for r in self.rewards:
            seen.setdefault(r.source, None)
            seen.setdefault(r.target, None)
        for s in (*self.final_states, *self.instructions):
            seen.setdefault(s, None)
        return tuple(seen)

    def outgoing(self, state: str) -> tuple[Transition, ...]:
        """The transitions leaving ``state`` that the step rule can fire, in listed order.

        A repeated ``(state, event)`` keeps its first listing (the later one can never fire);
        the first ``else`` is the default and is returned last.
        """
        return self._outgoing.get(state, ())

    @cached_property
    def _outgoing(self) -> dict[str, tuple[Transition, ...]]:
        listed: dict[str, dict[str, Transition]] = {}
        for t in self.transitions:
            listed.setdefault(t.source, {}).setdefault(t.event, t)
        table = {}
        for state, by_event in listed.items():
            default = by_event.pop(ELSE, None)
            table[state] = tuple(by_event.values()) + ((default,) if default else ())
        return table

    def reward(self, source: str, event: str, target: str) -> Decimal:
        """R(u, e, u'): the first listed value for that triple, zero if none is listed."""
        for r in self.rewards:
            if r.key == (source, event, target):
                return r.value
        return Decimal(0)

    def reward_table(self) -> dict[tuple[str, str, str], Decimal]:
        table: dict[tuple[str, str, str], Decimal] = {}
        for r in self.rewards:
            table.setdefault(r.key, r.value)
        return table

    def step(self, state: str, holds: Callable[[str], bool]) -> tuple[str, Decimal, str]:
        """One step of the step rule: returns ``(next_state, reward, fired_event)``.

        ``holds(event)`` is asked only for the events of ``state``'s transitions, in listed
        order, and not past the first that holds. This is the plain reference implementation;
        :mod:`harness.larm.runtime` is the fast one and is tested against it.
        """
        if state in self.final_states:
            return state, Decimal(0), ELSE
        default: Transition | None = None
        for t in self.outgoing(state):
            if t.is_else:
                default = t
            elif holds(t.event):
                return t.target, self.reward(state, t.event, t.target), t.event
        target = default.target if default else state
        return target, self.reward(state, ELSE, target), ELSE

    def with_instructions(self, instructions: Mapping[str, str]) -> LARM:
        return LARM(self.states, self.initial_state, self.transitions, self.rewards,
                    self.final_states, dict(instructions), self.lines)

    def with_final_states(self, final_states: Iterable[str]) -> LARM:
        return LARM(self.states, self.initial_state, self.transitions, self.rewards,
                    tuple(final_states), self.instructions, self.lines)


class _FrozenDict(dict):
    """A dict that refuses mutation, so that a LARM stays a value."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a LARM is immutable; build a new one (LARM.with_instructions, ...)")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _refuse
    __ior__ = _refuse

    def __reduce__(self):
        # pickle (Ray, multiprocessing) would rebuild a dict subclass through __setitem__.
        return (_FrozenDict, (dict(self),))

    def __hash__(self) -> int:  # pragma: no cover - LARM.__hash__ does not use it
        return hash(tuple(sorted(self.items())))


def is_absorbing(larm: LARM, state: str) -> bool:
    """True when every transition leaving ``state`` loops back to it (or none is listed)."""
    return all(t.target == state for t in _listed_from(larm).get(state, ()))


def _listed_from(larm: LARM) -> dict[str, list[Transition]]:
    """Every listed transition by source (shadowed ones too, unlike LARM.outgoing)."""
    out: dict[str, list[Transition]] = {}
    for t in larm.transitions:
        out.setdefault(t.source, []).append(t)
    return out


def infer_final_states(larm: LARM) -> tuple[str, ...]:
    """The final states of a machine whose text has no ``FINAL_STATES:`` line.

    The rule (documented in docs/larm-format.md): a state ``f`` other than the initial state
    is final when
    (1) it is absorbing: every transition it lists is a self-loop (``(f, else) -> f``) or it lists
    none, and (2) it is entered by a transition ``(u, e, f)``, ``u != f``, whose reward ``r`` is
    positive and is the largest on some path to it: ``u`` is reachable from the initial state
    through transitions whose rewards are all ``<= r``. Absorbing states entered without such a
    reward (failure sinks, zero-reward dead ends) are not final.
    """
    if larm.initial_state is None:
        return ()
    rewards = larm.reward_table()
    listed = _listed_from(larm)
    out_edges = {s: [(t.target, rewards.get((s, t.event, t.target), Decimal(0))) for t in ts]
                 for s, ts in listed.items()}
    entering: dict[str, list[tuple[str, Decimal]]] = {}
    for source, edges in out_edges.items():
        for target, r in edges:
            if target != source and r > 0:
                entering.setdefault(target, []).append((source, r))
    reached: dict[Decimal, set[str]] = {}  # bound -> states reachable under it (memo)
    final: list[str] = []
    for state in larm.referenced_states:
        if state == larm.initial_state or not all(
                t.target == state for t in listed.get(state, ())):
            continue
        for source, r in entering.get(state, ()):
            if r not in reached:
                reached[r] = _reachable_under(out_edges, larm.initial_state, r)
            if source in reached[r]:
                final.append(state)
                break
    return tuple(final)


def _reachable_under(out_edges: dict[str, list[tuple[str, Decimal]]], start: str,
                     bound: Decimal) -> set[str]:
    """The states reachable from ``start`` through transitions paying at most ``bound``."""
    frontier, seen = [start], {start}
    while frontier:
        node = frontier.pop()
        for target, r in out_edges.get(node, ()):
            if r <= bound and target not in seen:
                seen.add(target)
                frontier.append(target)
    return seen
