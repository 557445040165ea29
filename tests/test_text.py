"""The plaintext and JSON formats: exact round trips, the paper's machines, clear parse errors."""

from decimal import Decimal

import numpy as np
import pytest
from conftest import PAPER, PAPER_MACHINES
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.larm import (
    LARM,
    LARMParseError,
    load_larm,
    parse_larm,
    parse_larm_json,
    write_larm,
    write_larm_json,
)
from harness.larm.synthetic import chain_larm, random_larm


@pytest.mark.parametrize("name", PAPER_MACHINES)
def test_every_paper_machine_parses_and_writing_reproduces_its_lines(name):
    text = (PAPER / f"{name}.rm").read_text()
    larm = parse_larm(text)
    assert write_larm(larm).splitlines() == [line for line in text.splitlines() if line.strip()]
    assert parse_larm(write_larm(larm)) == larm
    assert parse_larm_json(write_larm_json(larm)) == larm


def test_paper_reward_literals_survive_the_round_trip():
    larm = load_larm(str(PAPER / "metaworld.rm"))
    assert larm.reward("u2", "success", "u4") == Decimal("1.50")
    assert "(u2, success, u4) -> 1.50" in write_larm(larm)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(1, 9), n_events=st.integers(0, 6))
def test_round_trip_of_random_machines(seed, n_states, n_events):
    larm = random_larm(np.random.default_rng(seed), n_states, n_events)
    instructions = {s: f"Do step {i} now" for i, s in enumerate(larm.states) if i % 2 == 0}
    larm = larm.with_instructions(instructions)
    assert parse_larm(write_larm(larm)) == larm
    assert parse_larm_json(write_larm_json(larm)) == larm


def test_extension_lines_are_written_only_when_needed():
    larm = chain_larm(3)
    text = write_larm(larm)
    assert "FINAL_STATES" not in text  # u2 is inferred final
    assert "INSTRUCTIONS:\nu0: Complete stage 0 of 2" in text
    explicit = larm.with_final_states(["u1", "u2"])
    text = write_larm(explicit)
    assert "FINAL_STATES: u1, u2" in text
    assert parse_larm(text).final_states == ("u1", "u2")


def test_instructions_and_final_states_parse():
    larm = parse_larm("""STATES: a, b
INITIAL_STATE: a
FINAL_STATES: b
TRANSITION_FUNCTION:
(a, go) -> b
REWARD_FUNCTION:
INSTRUCTIONS:
a: Walk to the green square: carefully
b: Done
""")
    assert larm.final_states == ("b",)
    assert larm.instructions["a"] == "Walk to the green square: carefully"
    assert larm.rewards == ()


def test_larm_is_immutable_and_picklable():
    import pickle

    larm = chain_larm(3)
    with pytest.raises(TypeError):
        larm.instructions["u0"] = "changed"
    with pytest.raises(AttributeError):
        larm.states = ()
    assert pickle.loads(pickle.dumps(larm)) == larm
    assert hash(pickle.loads(pickle.dumps(larm))) == hash(larm)


@pytest.mark.parametrize("text, line, column, expected", [
    ("STATES: u0,\nTRANSITION_FUNCTION:\n", 1, 12, "a state name after ','"),
    ("STATES: u0\nTRANSITION_FUNCTION:\n(u0 has_key) -> u1\n", 3, 5, "',' after the state"),
    ("STATES: u0\nTRANSITION_FUNCTION:\n(u0, has_key) u1\n", 3, 15, "'->' after ')'"),
    ("STATES: u0\nTRANSITION_FUNCTION:\n(u0, has-key) -> u1\n", 3, 9, "')' after the event"),
    ("STATES: u0\nTRANSITION_FUNCTION:\n(u0, e) -> u1 extra\n", 3, 15, "the end of the line"),
    ("STATES: u0\nTRANSITION_FUNCTION:\nREWARD_FUNCTION:\n(u0, e, u1) -> lots\n", 4, 16,
     "a number"),
    ("STATES: u0\nTRANSITION_FUNCTION:\nREWARD_FUNCTION:\n(u0, e) -> 1\n", 4, 7,
     "',' and the target state"),
    ("Here is your machine:\nSTATES: u0\n", 1, 1, "a section header"),
    ("STATES: u0\nSTATES: u1\n", 2, 1, "appears twice (first on line 1)"),
    ("INITIAL_STATE: u0\n", 2, 1, "a 'STATES:' line"),
    ("STATES: u0\nINITIAL_STATE: u0\n", 3, 1, "'TRANSITION_FUNCTION:' section"),
    ("STATES: u0\nTRANSITION_FUNCTION: (u0, e) -> u0\n", 2, 21, "nothing after"),
    ("STATES: u0\nTRANSITION_FUNCTION:\nINSTRUCTIONS:\nu0 Pick up the key\n", 4, 4,
     "':' after the state name"),
])
def test_parse_errors_name_line_column_and_what_was_expected(text, line, column, expected):
    with pytest.raises(LARMParseError) as info:
        parse_larm(text, "m.rm")
    e = info.value
    assert (e.line, e.column) == (line, column), str(e)
    assert expected in e.message
    assert str(e).startswith(f"m.rm:{line}:{column}: ")


@pytest.mark.parametrize("data, path", [
    ("[1, 2]", "$"),
    ('{"states": "u0", "transitions": []}', "states"),
    ('{"states": ["u0"], "transitions": [{"source": "u0", "event": 3, "target": "u0"}]}',
     "transitions[0].event"),
    ('{"states": ["u0"], "transitions": [], "rewards": [{"source": "u0", "event": "e", '
     '"target": "u0", "value": "big"}]}', "rewards[0].value"),
    ('{"states": ["u0"], "transitions": [], "instructions": {"u0": ""}}', "instructions"),
    ('{"format": "other/9", "states": [], "transitions": []}', "format"),
])
def test_json_errors_name_the_path(data, path):
    with pytest.raises(LARMParseError) as info:
        parse_larm_json(data)
    assert info.value.message.startswith(f"{path}: expected")


def test_multiline_instruction_cannot_be_written_as_plaintext_but_can_as_json():
    larm = chain_larm(2).with_instructions({"u0": "line one\nline two", "u1": "done"})
    with pytest.raises(ValueError, match="JSON"):
        write_larm(larm)
    assert parse_larm_json(write_larm_json(larm)) == larm
    assert isinstance(larm, LARM)


_names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True).filter(
    lambda n: n not in ("else", "REWARD_MACHINE", "STATES", "INITIAL_STATE", "FINAL_STATES",
                        "TRANSITION_FUNCTION", "REWARD_FUNCTION", "INSTRUCTIONS"))
_texts = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\r\n"),
                 min_size=1, max_size=40).filter(lambda t: t.strip())


@settings(max_examples=150, deadline=None)
@given(states=st.lists(_names, min_size=1, max_size=6, unique=True),
       events=st.lists(_names, min_size=1, max_size=4, unique=True),
       data=st.data())
def test_round_trip_with_arbitrary_names_rewards_and_instructions(states, events, data):
    from harness.larm import RewardEntry, Transition

    transitions = data.draw(st.lists(st.builds(
        Transition, st.sampled_from(states), st.sampled_from(events + ["else"]),
        st.sampled_from(states)), max_size=12))
    rewards = data.draw(st.lists(st.builds(
        RewardEntry, st.sampled_from(states), st.sampled_from(events + ["else"]),
        st.sampled_from(states), st.decimals(allow_nan=False, allow_infinity=False,
                                             places=3, min_value=-100, max_value=100)),
        max_size=6))
    instructions = data.draw(st.dictionaries(st.sampled_from(states), _texts, max_size=6))
    larm = LARM(tuple(states), states[0], tuple(transitions), tuple(rewards), (),
                instructions)
    from harness.larm import infer_final_states

    larm = larm.with_final_states(infer_final_states(larm))
    assert parse_larm(write_larm(larm)) == larm
    assert parse_larm_json(write_larm_json(larm)) == larm


def test_line_numbers_count_newlines_only():
    with pytest.raises(LARMParseError) as info:
        parse_larm("STATES: u0\nINSTRUCTIONS:\nu0: a\x0cb\nTRANSITION_FUNCTION:\n(u0 else) -> u0\n")
    assert info.value.line == 5


def test_instructions_are_trimmed_text():
    larm = chain_larm(2).with_instructions({"u0": "  Pick up the key  ", "u1": "Done"})
    assert larm.instructions["u0"] == "Pick up the key"
    with pytest.raises(ValueError, match="u1"):
        chain_larm(2).with_instructions({"u0": "a", "u1": "   "})
