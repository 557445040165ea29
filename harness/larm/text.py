"""The LARM text formats: the paper's plaintext format (with the extensions of docs/design.md)
and JSON.

Plaintext, as printed in the paper's appendix::

    REWARD_MACHINE:
    STATES: u0, u1, ...
    INITIAL_STATE: u0
    TRANSITION_FUNCTION:
    (u0, <event>) -> u1
    (u0, else) -> u0
    REWARD_FUNCTION:
    (u0, <event>, u1) -> X

plus two optional extension lines that the writer emits only when needed: ``FINAL_STATES: u3``
(when the final states differ from the inferred ones) and an ``INSTRUCTIONS:`` block of
``u0: Pick up the key`` lines. Blank lines are ignored; anything else that does not fit is a
:class:`LARMParseError` naming the line, the column and what was expected. The parser accepts
malformed *machines* (undeclared states, rewards for missing transitions, ...): those are the
verifier's to report.
"""

from __future__ import annotations

import json
import re
from decimal import Decimal
from typing import Any

from harness.errors import HarnessError

from .model import ELSE, LARM, RewardEntry, Transition, infer_final_states

SECTIONS = ("REWARD_MACHINE", "STATES", "INITIAL_STATE", "FINAL_STATES", "TRANSITION_FUNCTION",
            "REWARD_FUNCTION", "INSTRUCTIONS")
JSON_FORMAT = "larm/1"

_HEADER = re.compile(r"\s*([A-Z_]+)\s*:(.*)$")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NUMBER = re.compile(r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?")
#: The largest reward magnitude read. Rewards are exact Decimals; a value like 1e999999999
#: parses, but the verifier's sums overflow Decimal's context and float() makes it inf.
MAX_REWARD = Decimal("1e9")
#: The longest LARM text read (about 60,000 lines): the verifier is linear-ish, its report is
#: not, and no task needs more. Callers reading files check the size before reading.
MAX_LARM_CHARS = 2_000_000


class LARMParseError(HarnessError, ValueError):
    """A text that is not a LARM; ``line`` and ``column`` are 1-based."""

    def __init__(self, message: str, line: int, column: int, source: str = "<text>"):
        self.message, self.line, self.column, self.source = message, line, column, source
        super().__init__(f"{source}:{line}:{column}: {message}")


class _Line:
    """A cursor over one line of text, with error positions relative to the whole text."""

    def __init__(self, text: str, number: int, source: str):
        self.text, self.lineno, self.source, self.pos = text, number, source, 0

    def fail(self, expected: str) -> LARMParseError:
        rest = self.text[self.pos:].strip()
        found = f"found {rest[:20]!r}" if rest else "found the end of the line"
        return LARMParseError(f"expected {expected}, {found}", self.lineno, self.pos + 1,
                              self.source)

    def skip_space(self) -> None:
        while self.pos < len(self.text) and self.text[self.pos] in " \t":
            self.pos += 1

    def literal(self, token: str, expected: str) -> None:
        self.skip_space()
        if not self.text.startswith(token, self.pos):
            raise self.fail(expected)
        self.pos += len(token)

    def name(self, expected: str) -> str:
        self.skip_space()
        m = _NAME.match(self.text, self.pos)
        if not m:
            raise self.fail(expected)
        self.pos = m.end()
        return m.group()

    def number(self, expected: str) -> Decimal:
        self.skip_space()
        m = _NUMBER.match(self.text, self.pos)
        if not m:
            raise self.fail(expected)
        value = Decimal(m.group())
        if not value.copy_abs() <= MAX_REWARD:  # copy_abs: exact, no context to overflow
            raise self.fail(f"a number of at most {MAX_REWARD:.0E} in magnitude")
        self.pos = m.end()
        return value

    def end(self) -> None:
        self.skip_space()
        if self.pos != len(self.text):
            raise self.fail("the end of the line")

    def names(self, what: str) -> list[str]:
        names = [self.name(f"a {what} name")]
        self.skip_space()
        while self.pos < len(self.text) and self.text[self.pos] == ",":
            self.pos += 1
            names.append(self.name(f"a {what} name after ','"))
            self.skip_space()
        self.end()
        return names


def _check_size(text: str, source: str) -> None:
    if len(text) > MAX_LARM_CHARS:
        raise LARMParseError(f"the text is longer than {MAX_LARM_CHARS:,} characters, the "
                             "most a LARM may have", 1, 1, source)


def parse_larm(text: str, source: str = "<text>") -> LARM:
    """Parse the plaintext format. ``source`` names the text in error messages (a file name)."""
    _check_size(text, source)
    states: list[str] | None = None
    initial: str | None = None
    finals: list[str] | None = None
    transitions: list[Transition] = []
    rewards: list[RewardEntry] = []
    instructions: dict[str, str] = {}
    lines: dict[str, int] = {}
    section = None
    # Lines end at \n (and \r\n) only, as editors count them; str.splitlines would also split
    # at form feeds and U+2028 and shift every line number after them.
    raw_lines = [line.removesuffix("\r") for line in text.split("\n")]
    for number, raw in enumerate(raw_lines, start=1):
        if not raw.strip():
            continue
        header = _HEADER.match(raw)
        if header and header.group(1) in SECTIONS:
            name, rest = header.group(1), header.group(2)
            if name in lines:
                raise LARMParseError(f"{name} appears twice (first on line {lines[name]})",
                                     number, 1, source)
            lines[name] = number
            cursor = _Line(raw, number, source)
            cursor.pos = header.start(2)
            if name == "STATES":
                states = cursor.names("state")
            elif name == "INITIAL_STATE":
                initial = cursor.name("the initial state's name")
                cursor.end()
            elif name == "FINAL_STATES":
                finals = cursor.names("state")
            elif rest.strip():
                raise cursor.fail(f"nothing after '{name}:' (its entries go on the next lines)")
            section = name
            continue
        cursor = _Line(raw, number, source)
        if section == "TRANSITION_FUNCTION":
            transitions.append(_transition(cursor))
        elif section == "REWARD_FUNCTION":
            rewards.append(_reward(cursor))
        elif section == "INSTRUCTIONS":
            state = cursor.name("a state name")
            cursor.literal(":", "':' after the state name")
            if state in instructions:
                raise LARMParseError(f"a second instruction for {state}", number, 1, source)
            instructions[state] = raw[cursor.pos:].strip()
            if not instructions[state]:
                raise cursor.fail("the instruction's text")
        else:
            raise _Line(raw, number, source).fail(
                "a section header (" + ", ".join(s + ":" for s in SECTIONS) + ")")
    end = len(raw_lines) + (0 if raw_lines[-1] == "" else 1)
    if states is None:
        raise LARMParseError("expected a 'STATES:' line, found none", end, 1, source)
    if "TRANSITION_FUNCTION" not in lines:
        raise LARMParseError("expected a 'TRANSITION_FUNCTION:' section, found none", end, 1,
                             source)
    larm = LARM(tuple(states), initial, tuple(transitions), tuple(rewards), (), instructions,
                lines)
    return larm.with_final_states(finals if finals is not None else infer_final_states(larm))


def _transition(cursor: _Line) -> Transition:
    source, event, _ = _arrow_head(cursor, "a transition such as (u0, event) -> u1", False)
    target = cursor.name("the target state's name")
    cursor.end()
    return Transition(source, event, target, cursor.lineno)


def _reward(cursor: _Line) -> RewardEntry:
    source, event, target = _arrow_head(cursor, "a reward such as (u0, event, u1) -> 0.5", True)
    value = cursor.number("a number")
    cursor.end()
    return RewardEntry(source, event, target, value, cursor.lineno)


def _arrow_head(cursor: _Line, example: str, with_target: bool):
    """``(source, event) ->`` or ``(source, event, target) ->``."""
    cursor.literal("(", f"'(' to open {example}")
    source = cursor.name("a state name")
    cursor.literal(",", "',' after the state name")
    event = cursor.name("an event name or 'else'")
    target = None
    if with_target:
        cursor.literal(",", "',' and the target state after the event name")
        target = cursor.name("the target state's name")
        cursor.literal(")", "')' after the target state")
    else:
        cursor.literal(")", "')' after the event name")
    cursor.literal("->", "'->' after ')'")
    return source, event, target


def write_larm(larm: LARM) -> str:
    """The plaintext form; ``parse_larm(write_larm(m)) == m`` for every machine."""
    out = ["REWARD_MACHINE:", "STATES: " + ", ".join(larm.states)]
    if larm.initial_state is not None:
        out.append(f"INITIAL_STATE: {larm.initial_state}")
    if larm.final_states != infer_final_states(larm):
        out.append("FINAL_STATES: " + ", ".join(larm.final_states))
    out.append("TRANSITION_FUNCTION:")
    out += [f"({t.source}, {t.event}) -> {t.target}" for t in larm.transitions]
    out.append("REWARD_FUNCTION:")
    out += [f"({r.source}, {r.event}, {r.target}) -> {r.value}" for r in larm.rewards]
    if larm.instructions:
        out.append("INSTRUCTIONS:")
        for state, text in larm.instructions.items():
            if state in SECTIONS:
                raise ValueError(f"a state named {state} cannot carry an instruction in "
                                 "plaintext (it reads as a section header); use the JSON form")
            if "\n" in text or "\r" in text:
                raise ValueError(f"the instruction of {state} must be one line to be written "
                                 "as plaintext; use the JSON form (write_larm_json)")
            out.append(f"{state}: {text}")
    return "\n".join(out) + "\n"


def larm_to_dict(larm: LARM) -> dict[str, Any]:
    return {
        "format": JSON_FORMAT,
        "states": list(larm.states),
        "initial_state": larm.initial_state,
        "final_states": list(larm.final_states),
        "transitions": [{"source": t.source, "event": t.event, "target": t.target}
                        for t in larm.transitions],
        "rewards": [{"source": r.source, "event": r.event, "target": r.target,
                     "value": float(r.value)} for r in larm.rewards],
        "instructions": dict(larm.instructions),
    }


def write_larm_json(larm: LARM) -> str:
    return json.dumps(larm_to_dict(larm), indent=2) + "\n"


def parse_larm_json(text: str, source: str = "<json>") -> LARM:
    """Read the JSON form. Errors name the JSON path (``transitions[2].event``)."""
    _check_size(text, source)
    try:
        data = json.loads(text, parse_float=Decimal, parse_int=Decimal)
    except json.JSONDecodeError as e:
        raise LARMParseError(f"not JSON: {e.msg}", e.lineno, e.colno, source) from None
    except RecursionError:
        raise LARMParseError("not a LARM: the JSON is nested too deeply", 1, 1, source) from None
    return larm_from_dict(data, source)


def larm_from_dict(data: Any, source: str = "<json>") -> LARM:
    def fail(path: str, expected: str) -> LARMParseError:
        return LARMParseError(f"{path}: expected {expected}", 1, 1, source)

    def name(value: Any, path: str) -> str:
        if not isinstance(value, str) or not _NAME.fullmatch(value):
            raise fail(path, "a name (letters, digits, '_'; not starting with a digit)")
        return value

    def items(key: str, required: bool = True) -> list:
        if key not in data:
            if required:
                raise fail(key, "a list")
            return []
        if not isinstance(data[key], list):
            raise fail(key, "a list")
        return data[key]

    def entry(i: int, key: str, value: Any, fields: tuple[str, ...]) -> dict:
        if not isinstance(value, dict) or set(value) != set(fields):
            raise fail(f"{key}[{i}]", "an object with keys " + ", ".join(fields))
        return value

    if not isinstance(data, dict):
        raise fail("$", "an object")
    if data.get("format", JSON_FORMAT) != JSON_FORMAT:
        raise fail("format", repr(JSON_FORMAT))
    states = [name(s, f"states[{i}]") for i, s in enumerate(items("states"))]
    initial = data.get("initial_state")
    if initial is not None:
        initial = name(initial, "initial_state")
    transitions = []
    for i, t in enumerate(items("transitions")):
        t = entry(i, "transitions", t, ("source", "event", "target"))
        transitions.append(Transition(name(t["source"], f"transitions[{i}].source"),
                                      name(t["event"], f"transitions[{i}].event"),
                                      name(t["target"], f"transitions[{i}].target")))
    rewards = []
    for i, r in enumerate(items("rewards", required=False)):
        r = entry(i, "rewards", r, ("source", "event", "target", "value"))
        value = r["value"]
        if isinstance(value, bool) or not isinstance(value, Decimal) or not value.is_finite() \
                or not value.copy_abs() <= MAX_REWARD:
            raise fail(f"rewards[{i}].value", f"a number of at most {MAX_REWARD:.0E} in "
                       "magnitude")
        rewards.append(RewardEntry(name(r["source"], f"rewards[{i}].source"),
                                   name(r["event"], f"rewards[{i}].event"),
                                   name(r["target"], f"rewards[{i}].target"), value))
    instructions = data.get("instructions", {})
    if not isinstance(instructions, dict) or not all(
            isinstance(v, str) and v.strip() for v in instructions.values()):
        raise fail("instructions", "an object mapping state names to non-empty strings")
    for s in instructions:
        name(s, f"instructions.{s}")
    larm = LARM(tuple(states), initial, tuple(transitions), tuple(rewards), (), instructions)
    if "final_states" in data:
        finals = [name(s, f"final_states[{i}]") for i, s in enumerate(items("final_states"))]
    else:
        finals = list(infer_final_states(larm))
    return larm.with_final_states(finals)


def parse_larm_file_text(text: str, path: str) -> LARM:
    """A file's text in either form: JSON when ``path`` ends in .json or the text starts
    with '{', else plaintext."""
    if str(path).endswith(".json") or text.lstrip().startswith("{"):
        return parse_larm_json(text, str(path))
    return parse_larm(text, str(path))


def load_larm(path: str) -> LARM:
    """Read a file in either form (:func:`parse_larm_file_text`)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read(MAX_LARM_CHARS + 1)
    except UnicodeDecodeError:
        raise LARMParseError("not UTF-8 text", 1, 1, str(path)) from None
    return parse_larm_file_text(text, str(path))


__all__ = ["ELSE", "LARMParseError", "load_larm", "parse_larm", "parse_larm_file_text",
           "parse_larm_json", "write_larm",
           "write_larm_json", "larm_to_dict", "larm_from_dict"]
