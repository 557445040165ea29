"""Every diagnostic code has a machine that triggers it; the paper's machines get exactly the
diagnostics they deserve; positive cycles match brute force on random machines."""

import itertools
from decimal import Decimal

import numpy as np
import pytest
from conftest import PAPER
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from harness.larm import load_larm, parse_larm
from harness.larm.diagnostics import CODES, has_errors
from harness.larm.synthetic import chain_larm, random_larm
from harness.larm.verifier import (
    best_non_terminal_return,
    labeling_coverage,
    positive_cycles,
    transition_graph,
    verify,
)

GOOD = """STATES: u0, u1, u2
INITIAL_STATE: u0
TRANSITION_FUNCTION:
(u0, has_key) -> u1
(u0, else) -> u0
(u1, at_goal) -> u2
(u1, lost_key) -> u0
(u1, else) -> u1
(u2, else) -> u2
REWARD_FUNCTION:
(u0, has_key, u1) -> 0.2
(u1, lost_key, u0) -> -0.2
(u1, at_goal, u2) -> 1
INSTRUCTIONS:
u0: Pick up the key
u1: Go to the goal
u2: Done
"""


def machine(*, replace=(), add_transitions="", add_rewards="", header=GOOD):
    text = header
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    text = text.replace("REWARD_FUNCTION:\n", add_transitions + "REWARD_FUNCTION:\n")
    text = text.replace("INSTRUCTIONS:\n", add_rewards + "INSTRUCTIONS:\n")
    return text


#: code -> (machine text, labeling function names or None, expected line or None)
TRIGGERS = {
    "undeclared-state": (machine(add_transitions="(u1, fell) -> u9\n"), None, 10),
    "duplicate-state": (machine(replace=[("STATES: u0, u1, u2", "STATES: u0, u1, u2, u1")]),
                        None, 1),
    "unused-state": (machine(replace=[("STATES: u0, u1, u2", "STATES: u0, u1, u2, u7")]),
                     None, 1),
    "initial-state-missing": (machine(replace=[("INITIAL_STATE: u0\n", "")]), None, None),
    "invalid-name": (machine(replace=[("at_goal", "class")]), None, 6),
    "duplicate-transition": (machine(add_transitions="(u0, has_key) -> u1\n"), None, 10),
    "conflicting-transition": (machine(add_transitions="(u0, has_key) -> u2\n"), None, 10),
    "missing-else": (machine(replace=[("(u0, else) -> u0\n", "")]), None, 4),
    "reward-without-transition": (machine(add_rewards="(u0, at_goal, u2) -> 0.5\n"), None, 14),
    "duplicate-reward": (machine(add_rewards="(u0, has_key, u1) -> 0.2\n"), None, 14),
    "conflicting-reward": (machine(add_rewards="(u0, has_key, u1) -> 0.3\n"), None, 14),
    "unreachable-state": (machine(replace=[("STATES: u0, u1, u2", "STATES: u0, u1, u2, u3")],
                                  add_transitions="(u3, has_key) -> u1\n(u3, else) -> u3\n"),
                          None, 10),
    "no-final-state": (machine(replace=[("(u2, else) -> u2", "(u2, else) -> u0")]), None, 3),
    "no-path-to-final": (machine(replace=[("(u0, has_key) -> u1", "(u0, has_key) -> u0"),
                                          ("INITIAL_STATE: u0", "INITIAL_STATE: u0\nFINAL_STATES: u2"),
                                          ("(u0, has_key, u1) -> 0.2", "(u0, has_key, u0) -> -1")]),
                         None, 2),
    "dead-end-state": (machine(replace=[("STATES: u0, u1, u2", "STATES: u0, u1, u2, u3")],
                               add_transitions="(u0, trapped) -> u3\n(u3, else) -> u3\n"),
                       None, 11),
    "final-state-not-absorbing": (machine(replace=[("INITIAL_STATE: u0",
                                                    "INITIAL_STATE: u0\nFINAL_STATES: u2")],
                                          add_transitions="(u2, restart) -> u0\n"), None, 10),
    "initial-state-final": (machine(replace=[("INITIAL_STATE: u0",
                                              "INITIAL_STATE: u0\nFINAL_STATES: u0, u2")]),
                            None, 2),
    "positive-reward-cycle": (machine(replace=[("(u1, lost_key, u0) -> -0.2",
                                                "(u1, lost_key, u0) -> -0.1")]), None, 4),
    "terminal-dominance": (machine(replace=[("(u1, at_goal, u2) -> 1", "(u1, at_goal, u2) -> 0.2")]),
                           None, 6),
    "missing-instruction": (machine(replace=[("u2: Done\n", "")]), None, 14),
    "event-without-labeling-function": (GOOD, ["has_key", "at_goal"], 7),
    "labeling-function-without-event": (GOOD, ["has_key", "at_goal", "lost_key", "helper"],
                                        None),
    "labeling-function-misnamed": (GOOD, ["has_key", "at_goal", "lose_key"], 7),
    "parse-error": None,  # a CLI finding: tests/test_cli.py
}


def test_the_good_machine_is_clean():
    diags = verify(parse_larm(GOOD), ["has_key", "at_goal", "lost_key"])
    assert diags == []


@pytest.mark.parametrize("code", [c for c, v in TRIGGERS.items() if v])
def test_each_code_is_triggered_by_its_machine(code):
    text, labels, line = TRIGGERS[code]
    diags = verify(parse_larm(text), labels)
    hits = [d for d in diags if d.code == code]
    assert hits, f"{code} not reported; got {[d.code for d in diags]}"
    assert hits[0].severity == CODES[code][0]
    assert hits[0].line == line
    assert has_errors(diags) == any(d.severity == "error" for d in diags)


def test_every_code_has_a_trigger_somewhere():
    import test_generation  # the FM answers' codes are triggered by the generation tests
    import test_hostile_answers
    import test_labeling  # the sandbox's codes are triggered by its corpus
    import test_sandbox  # and by the escape corpus

    covered = set(TRIGGERS) | test_labeling.CODES_EXERCISED | test_generation.CODES_EXERCISED \
        | test_sandbox.CODES_EXERCISED \
        | test_hostile_answers.CODES_EXERCISED \
        | {"discounted-positive-cycle"}  # needs a gamma: the discounted-cycle tests below
    assert covered == set(CODES), set(CODES) ^ covered


# ---- the paper's printed machines --------------------------------------------------------
def _errors(name):
    return {(d.code, d.line) for d in verify(load_larm(str(PAPER / f"{name}.rm")))
            if d.severity == "error"}


def test_paper_doorkey_and_blocked_unlock_pickup_are_sound():
    assert _errors("doorkey") == set()
    assert _errors("blocked_unlock_pickup") == set()


def test_paper_metaworld_machine_has_a_positive_three_cycle():
    diags = verify(load_larm(str(PAPER / "metaworld.rm")))
    (cycle,) = [d for d in diags if d.code == "positive-reward-cycle"]
    assert cycle.data["sum"] == Decimal("0.20")
    assert set(cycle.data["cycle"]) == {"u0", "u1", "u2"} and len(cycle.data["cycle"]) == 4
    assert set(cycle.data["events"]) == {"near_object", "grasp_success", "not_grasp_success"}


def test_paper_craftium_machine_is_malformed():
    assert _errors("craftium") == {("undeclared-state", 11), ("no-final-state", 4),
                                   ("reward-without-transition", 15),
                                   ("reward-without-transition", 16),
                                   ("reward-without-transition", 17)}


def test_paper_keycorridor_and_unlocktounlock_break_terminal_dominance():
    assert _errors("key_corridor") == {("terminal-dominance", 10), ("terminal-dominance", 12)}
    assert _errors("unlock_to_unlock") == {("terminal-dominance", 16)}


def test_paper_labeling_coverage():
    import ast

    tree = ast.parse((PAPER / "key_corridor_labels.py").read_text())
    names = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    cov = labeling_coverage(load_larm(str(PAPER / "key_corridor.rm")).events, names)
    assert cov.extra == ("reached_goal",) and cov.missing == () and cov.misnamed == ()


# ---- Proposition 1 as a graph problem -----------------------------------------------------
def _brute_force_positive(larm):
    """Exists a simple cycle with positive sum, choosing the best parallel edge."""
    g = transition_graph(larm)
    best = {}
    for u, v, data in g.edges(data=True):
        best[(u, v)] = max(best.get((u, v), Decimal("-inf")), data["reward"])
    nodes = list(g)
    for k in range(1, len(nodes) + 1):
        for combo in itertools.permutations(nodes, k):
            if combo[0] != min(combo):
                continue
            pairs = list(zip(combo, combo[1:] + combo[:1]))
            if all(p in best for p in pairs) and sum(best[p] for p in pairs) > 0:
                return True
    return False


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(1, 6), n_events=st.integers(1, 4))
def test_positive_cycle_detection_matches_brute_force(seed, n_states, n_events):
    larm = random_larm(np.random.default_rng(seed), n_states, n_events, edge_prob=0.5)
    found = positive_cycles(larm)
    assert bool(found) == _brute_force_positive(larm)
    for states, events, total in found:
        assert total > 0 and states[0] == states[-1] and len(events) == len(states) - 1


def test_long_positive_cycle_is_found_not_only_two_cycles():
    larm = parse_larm("""STATES: a, b, c, d, e
INITIAL_STATE: a
TRANSITION_FUNCTION:
(a, x) -> b
(b, x) -> c
(c, x) -> d
(d, x) -> a
(d, done) -> e
(e, else) -> e
REWARD_FUNCTION:
(a, x, b) -> 0.3
(b, x, c) -> 0.3
(c, x, d) -> 0.3
(d, x, a) -> -0.8
(d, done, e) -> 5
""")
    (d,) = [d for d in verify(larm) if d.code == "positive-reward-cycle"]
    assert d.data["sum"] == Decimal("0.1") and len(d.data["cycle"]) == 5


def test_zero_sum_cycles_are_allowed_exactly():
    # 0.1 + 0.2 - 0.3 is 5.5e-17 in floats; the verifier must see exactly zero.
    larm = parse_larm("""STATES: a, b, c, d
INITIAL_STATE: a
TRANSITION_FUNCTION:
(a, x) -> b
(b, x) -> c
(c, x) -> a
(c, done) -> d
REWARD_FUNCTION:
(a, x, b) -> 0.1
(b, x, c) -> 0.2
(c, x, a) -> -0.3
(c, done, d) -> 1
""")
    assert not [d for d in verify(larm) if d.code == "positive-reward-cycle"]


def test_chain_machines_of_any_size_verify_clean():
    for n in (2, 5, 10):
        assert [d.code for d in verify(chain_larm(n))] == []


def _brute_force_best_return(larm):
    g = transition_graph(larm)
    finals = set(larm.final_states)
    best_edge = {}
    for u, v, data in g.edges(data=True):
        if u not in finals and v not in finals:
            best_edge[(u, v)] = max(best_edge.get((u, v), Decimal("-inf")), data["reward"])
    best, stack = Decimal(0), [(larm.initial_state, Decimal(0), {larm.initial_state})]
    while stack:  # every simple path from u0 through non-final states
        node, total, seen = stack.pop()
        best = max(best, total)
        for (u, v), r in best_edge.items():
            if u == node and v not in seen:
                stack.append((v, total + r, seen | {v}))
    return best


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(2, 7), n_events=st.integers(1, 4))
def test_best_non_terminal_return_matches_brute_force(seed, n_states, n_events):
    larm = random_larm(np.random.default_rng(seed), n_states, n_events, edge_prob=0.5)
    assume(larm.initial_state not in larm.final_states)
    assume(not positive_cycles(larm))  # with one the return can be unbounded
    found = best_non_terminal_return(larm)
    assert found is not None and found[0] == _brute_force_best_return(larm)


def test_regression_cycle_that_networkx_detects_but_cannot_find():
    # networkx.find_negative_cycle raised "Negative cycle is detected but not found" here.
    larm = random_larm(np.random.default_rng(1275), 5, 4, edge_prob=0.5)
    ((states, events, total),) = positive_cycles(larm)
    # A real cycle of the machine (one per component; which one depends on the search order)
    rewards = larm.reward_table()
    assert states[0] == states[-1] == "u0" and len(set(states)) == len(states) - 1
    assert all(any(t.event == e and t.target == b for t in larm.outgoing(a))
               for a, e, b in zip(states, events, states[1:]))
    assert total == sum((rewards.get(k, Decimal(0)) for k in zip(states, events, states[1:])),
                        Decimal(0)) > 0
    assert _brute_force_positive(larm)


def _ring(rewards: list[str]) -> str:
    """A cycle a -> b -> ... -> a paying ``rewards`` in turn, with an exit to a final state."""
    names = [chr(ord("a") + i) for i in range(len(rewards))]
    lines = [f"STATES: {', '.join(names)}, z", f"INITIAL_STATE: {names[0]}",
             "TRANSITION_FUNCTION:"]
    lines += [f"({s}, x) -> {names[(i + 1) % len(names)]}" for i, s in enumerate(names)]
    lines += [f"({names[0]}, done) -> z", "(z, else) -> z", "REWARD_FUNCTION:"]
    lines += [f"({s}, x, {names[(i + 1) % len(names)]}) -> {r}"
              for i, (s, r) in enumerate(zip(names, rewards))]
    return "\n".join(lines + [f"({names[0]}, done, z) -> 5"]) + "\n"


def test_discounted_cycles_pay_exactly_their_best_lap():
    from harness.larm.verifier import discounted_positive_cycles

    (cycle,), stopped = discounted_positive_cycles(load_larm(PAPER / "doorkey.rm"), 0.99)
    states, events, total, lap = cycle
    assert (states, total, stopped) == (["u0", "u1", "u0"], 0, False)
    assert lap == Decimal("0.2") - Decimal("0.99") * Decimal("0.2")  # r (1 - gamma)
    # a zero-sum 3-cycle pays most from the state before its +0.3
    (cycle,), _ = discounted_positive_cycles(parse_larm(_ring(["-0.1", "-0.2", "0.3"])), 0.9)
    g = Decimal("0.9")
    assert cycle[0] == ["c", "a", "b", "c"]
    assert cycle[3] == Decimal("0.3") - g * Decimal("0.1") - g * g * Decimal("0.2")
    # a cycle that loses more than the discount forgives, and a positive one (an error of
    # its own), are not reported here
    assert discounted_positive_cycles(parse_larm(_ring(["0.2", "-0.3"])), 0.99)[0] == []
    assert discounted_positive_cycles(parse_larm(_ring(["0.2", "-0.1"])), 0.99)[0] == []
    with pytest.raises(ValueError, match="a discount is in"):
        discounted_positive_cycles(parse_larm(_ring(["0.2", "-0.2"])), 1.0)


def test_discounted_cycle_warnings_come_only_with_a_gamma():
    larm = parse_larm(_ring(["0.2", "-0.2"]))
    assert not [d for d in verify(larm) if d.code == "discounted-positive-cycle"]
    (d,) = [d for d in verify(larm, gamma=0.95) if d.code == "discounted-positive-cycle"]
    assert d.severity == "warning" and d.data["gamma"] == 0.95 and not has_errors([d])
    assert "pays 0.01 a lap at gamma 0.95" in d.message


def test_the_discounted_cycle_search_is_bounded():
    from harness.larm import verifier

    names = [f"s{i}" for i in range(8)]  # a complete graph: thousands of simple cycles
    text = [f"STATES: {', '.join(names)}, z", "INITIAL_STATE: s0", "TRANSITION_FUNCTION:"]
    text += [f"({a}, to_{b}) -> {b}" for a in names for b in names if a != b]
    text += ["(s0, done) -> z", "(z, else) -> z", "REWARD_FUNCTION:", "(s0, done, z) -> 1"]
    cycles, stopped = verifier.discounted_positive_cycles(parse_larm("\n".join(text)), 0.9,
                                                          limit=500)
    assert stopped and cycles == []
