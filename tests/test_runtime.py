"""Table-driven stepping against the plain step rule (LARM.step) on random machines."""

import numpy as np
import pytest
from conftest import PAPER
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.larm import load_larm, parse_larm
from harness.larm.runtime import (
    LARMCompileError,
    batch_step,
    compile_larm,
    stack_tables,
)
from harness.larm.synthetic import random_larm


def test_step_rule_first_listed_event_wins_and_else_otherwise():
    larm = parse_larm("""STATES: a, b, c
INITIAL_STATE: a
TRANSITION_FUNCTION:
(a, x) -> b
(a, y) -> c
(a, else) -> a
(b, else) -> b
(c, else) -> c
REWARD_FUNCTION:
(a, x, b) -> 1
(a, y, c) -> 2
(a, else, a) -> -0.01
""")
    asked = []

    def holds(event):
        asked.append(event)
        return True

    assert larm.step("a", holds)[0] == "b" and asked == ["x"]  # y never asked: short-circuit
    assert larm.step("a", lambda e: e == "y")[:2] == ("c", 2)
    assert float(larm.step("a", lambda e: False)[1]) == -0.01
    assert larm.step("b", lambda e: True) == ("b", 0, "else")  # final: absorbing, no reward
    tables = compile_larm(larm)
    assert tables.step(0, lambda col: True) == (1, 1.0, 0)
    u, r, fired = batch_step(tables.next_state[None], tables.reward[None], tables.priority[None],
                             np.array([0]), np.array([[False, True]]))
    assert (u[0], r[0], fired[0]) == (2, 2.0, 1)


def _reference_batch(larms, us, holds):
    out = []
    for larm, u, h in zip(larms, us, holds):
        states, events = larm.referenced_states, larm.events
        target, reward, event = larm.step(states[u], lambda e: bool(h[events.index(e)]))
        fired = len(events) if event == "else" else events.index(event)
        out.append((states.index(target), float(reward), fired))
    return out


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.integers(1, 24), steps=st.integers(1, 15))
def test_batched_stepping_matches_reference_loop(seed, batch, steps):
    rng = np.random.default_rng(seed)
    larms = [random_larm(rng, int(rng.integers(1, 8)), int(rng.integers(0, 6)), edge_prob=0.5)
             for _ in range(batch)]
    tables = [compile_larm(m) for m in larms]
    bt = stack_tables(tables)
    u = bt.initial.copy()
    e_max = bt.priority.shape[2]
    for _ in range(steps):
        holds = rng.random((batch, e_max)) < 0.3
        for b, t in enumerate(tables):
            holds[b, len(t.events):] = False  # padding: a machine only has its own events
        expected = _reference_batch(larms, u, holds)
        u_next, r, fired = batch_step(bt.next_state, bt.reward, bt.priority, u, holds)
        # the padded else column is E_max; map each machine's own else column onto it
        fired_own = [len(t.events) if f == e_max else int(f) for f, t in zip(fired, tables)]
        assert list(zip(u_next.tolist(), np.round(r.astype(np.float64), 6).tolist(), fired_own)) == \
            [(a, round(b, 6), c) for a, b, c in expected]
        # and the lazy single-machine path agrees with both
        for b, t in enumerate(tables):
            assert t.step(int(u[b]), lambda col: bool(holds[b, col]))[0] == u_next[b]
        u = u_next


def test_batch_step_runs_under_jax_jit():
    import jax
    import jax.numpy as jnp

    larm = load_larm(str(PAPER / "doorkey.rm"))
    bt = stack_tables([compile_larm(larm)] * 3)
    step = jax.jit(lambda u, h: batch_step(bt.next_state, bt.reward, bt.priority, u, h, xp=jnp))
    holds = np.array([[True, False, False, False], [False, False, False, False],
                      [True, True, True, True]])
    u, r, fired = step(jnp.array([0, 0, 1]), jnp.array(holds))
    np_u, np_r, np_f = batch_step(bt.next_state, bt.reward, bt.priority, np.array([0, 0, 1]),
                                  holds)
    assert u.tolist() == np_u.tolist() == [1, 0, 2]
    assert np.allclose(r, np_r) and fired.tolist() == np_f.tolist()


def test_final_states_are_absorbing_in_tables():
    tables = compile_larm(load_larm(str(PAPER / "doorkey.rm")))
    final = tables.states.index("u3")
    assert tables.final[final]
    assert tables.step(final, lambda col: True) == (final, 0.0, tables.else_column)


def test_a_machine_without_initial_state_does_not_compile():
    larm = parse_larm("STATES: a\nTRANSITION_FUNCTION:\n(a, else) -> a\n")
    with pytest.raises(LARMCompileError, match="no initial state"):
        compile_larm(larm)
