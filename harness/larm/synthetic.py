"""Random machines, for property tests and benchmarks (not for training: tasks come from the
task sets). They may break any rule the verifier checks; that is their purpose."""

from __future__ import annotations

from decimal import Decimal

import numpy as np

from .model import ELSE, LARM, RewardEntry, Transition, infer_final_states


def random_larm(rng: np.random.Generator, n_states: int = 5, n_events: int = 4,
                edge_prob: float = 0.4, reward_prob: float = 0.5) -> LARM:
    """A machine over ``u0..u{n-1}`` and ``e0..e{m-1}``: each state lists each event with
    ``edge_prob`` (random target), usually an ``else`` (mostly a self-loop), and rewards in
    hundredths on a share of its transitions; duplicates and conflicts occur by chance."""
    states = tuple(f"u{i}" for i in range(n_states))
    events = [f"e{j}" for j in range(n_events)]
    transitions, rewards = [], []
    for s in states:
        for e in rng.permutation(events):
            if rng.random() < edge_prob:
                transitions.append(Transition(s, str(e), states[rng.integers(n_states)]))
        if rng.random() < 0.9:
            target = s if rng.random() < 0.8 else states[rng.integers(n_states)]
            transitions.append(Transition(s, ELSE, target))
    for t in transitions:
        if rng.random() < reward_prob:
            value = Decimal(int(rng.integers(-100, 101))) / 100
            rewards.append(RewardEntry(t.source, t.event, t.target, value))
    larm = LARM(states, "u0", tuple(transitions), tuple(rewards))
    return larm.with_final_states(infer_final_states(larm))


def chain_larm(n_states: int, reward: str = "0.1", final_reward: str = "1") -> LARM:
    """``u0 -e0-> u1 -e1-> ... -> u{n-1}`` with a loss event back one state that cancels the
    progress reward: a well-formed machine of any size."""
    states = tuple(f"u{i}" for i in range(n_states))
    transitions, rewards = [], []
    for i in range(n_states - 1):
        transitions.append(Transition(states[i], f"reach_{i + 1}", states[i + 1]))
        last = i == n_states - 2
        rewards.append(RewardEntry(states[i], f"reach_{i + 1}", states[i + 1],
                                   Decimal(final_reward if last else reward)))
        if i > 0:
            transitions.append(Transition(states[i], f"lose_{i}", states[i - 1]))
            rewards.append(RewardEntry(states[i], f"lose_{i}", states[i - 1], -Decimal(reward)))
        transitions.append(Transition(states[i], ELSE, states[i]))
    transitions.append(Transition(states[-1], ELSE, states[-1]))
    larm = LARM(states, "u0", tuple(transitions), tuple(rewards),
                instructions={s: f"Complete stage {i} of {n_states - 1}"
                              for i, s in enumerate(states)})
    return larm.with_final_states(infer_final_states(larm))
