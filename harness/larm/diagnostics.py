"""Diagnostics: what the verifier and the labeling sandbox report, with stable codes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from decimal import Decimal
from typing import Any, Iterable

ERROR, WARNING, INFO = "error", "warning", "info"

#: code -> (severity, what it means); docs/larm-format.md lists them all (a test keeps it so).
CODES: dict[str, tuple[str, str]] = {
    "parse-error": (ERROR, "the text is not a LARM in the plaintext or JSON format"),
    "undeclared-state": (ERROR, "a state is used but not listed in STATES"),
    "duplicate-state": (WARNING, "a state is listed twice in STATES"),
    "unused-state": (WARNING, "a declared state appears in no transition"),
    "initial-state-missing": (ERROR, "there is no INITIAL_STATE"),
    "invalid-name": (ERROR, "a state or event name is a Python keyword, a dunder name, 'else' or "
                            "a section name (STATES, ...)"),
    "duplicate-transition": (WARNING, "the same transition is listed twice"),
    "conflicting-transition": (ERROR, "(state, event) is listed again with another target; "
                                      "the later one can never fire"),
    "missing-else": (INFO, "a state has no else transition (it stays put when nothing holds)"),
    "reward-without-transition": (ERROR, "a reward is given for a transition that does not "
                                         "exist"),
    "duplicate-reward": (WARNING, "the same reward entry is listed twice"),
    "conflicting-reward": (ERROR, "a transition is given two different rewards"),
    "unreachable-state": (WARNING, "a state cannot be reached from the initial state"),
    "no-final-state": (ERROR, "the machine has no final state"),
    "no-path-to-final": (ERROR, "no final state can be reached from the initial state"),
    "dead-end-state": (WARNING, "a reachable state from which no final state can be reached"),
    "final-state-not-absorbing": (WARNING, "a final state lists transitions to other states "
                                           "(ignored: final states are absorbing)"),
    "initial-state-final": (WARNING, "the initial state is final: the task is done at start"),
    "positive-reward-cycle": (ERROR, "a cycle whose rewards sum to more than zero "
                                     "(breaks Proposition 1: the agent can farm it)"),
    "discounted-positive-cycle": (WARNING, "a cycle whose rewards sum to zero or less but pay "
                                           "under the training discount (the agent can still "
                                           "farm it)"),
    "terminal-dominance": (ERROR, "a transition into a final state pays no more than some "
                                  "non-terminal trajectory (breaks Proposition 1)"),
    "missing-instruction": (WARNING, "a state has no natural-language instruction"),
    "event-without-labeling-function": (ERROR, "an event has no labeling function"),
    "labeling-function-without-event": (WARNING, "a labeling function matches no event"),
    "labeling-function-misnamed": (ERROR, "a labeling function's name is close to, but not, "
                                          "the name of an event that has none"),
    # FM answers (harness.generation.checks)
    "answer-empty": (ERROR, "the model's answer is empty"),
    "answer-too-long": (ERROR, "the model's answer is too long to be read"),
    "answer-no-block": (ERROR, "the answer has no block of the kind asked for"),
    "answer-truncated": (ERROR, "the answer was cut at the token limit before it was usable"),
    "answer-not-text": (ERROR, "the answer holds a character that is not text (a lone "
                               "surrogate, NUL)"),
    "internal-error": (ERROR, "the harness failed on this task's answers (a bug; the "
                              "transcript keeps them)"),
    "labeling-trace-error": (ERROR, "an XLand labeling function cannot be traced by JAX or "
                                    "does not return one boolean"),
    # the labeling sandbox (harness.larm.labeling)
    "labeling-syntax-error": (ERROR, "the labeling source is not valid Python"),
    "labeling-forbidden": (ERROR, "the labeling source uses something the sandbox forbids"),
    "labeling-signature": (ERROR, "a labeling function has the wrong parameters"),
    "labeling-duplicate-function": (ERROR, "a labeling function is defined twice"),
    "labeling-probe-exception": (ERROR, "a labeling function raised on a sample input"),
    "labeling-probe-forbidden": (ERROR, "a labeling function reached for something the "
                                        "sandbox does not give it (a module, a file method, "
                                        "an unlisted attribute)"),
    "labeling-probe-timeout": (ERROR, "a labeling function ran past its time limit"),
    "labeling-probe-memory": (ERROR, "a labeling function ran out of its memory limit"),
    "labeling-probe-crash": (ERROR, "the probe process died while running a function"),
    "labeling-probe-non-bool": (ERROR, "a labeling function returned something not boolean"),
    "labeling-probe-mutation": (ERROR, "a labeling function changed its input"),
    "labeling-probe-constant": (INFO, "a labeling function gave the same answer on every "
                                        "sample (it may never fire, or always fire)"),
}


@dataclass(frozen=True)
class Diagnostic:
    code: str
    severity: str
    message: str
    line: int | None = None
    data: dict[str, Any] = field(default_factory=dict, compare=False)

    def __str__(self) -> str:
        where = f"line {self.line}: " if self.line else ""
        return f"{where}{self.severity}: {self.message} [{self.code}]"

    def to_dict(self) -> dict[str, Any]:
        return {k: (v if k != "data" else _jsonable(v)) for k, v in asdict(self).items()}


def _jsonable(value: Any) -> Any:
    if isinstance(value, Decimal):
        return float(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def diagnostic(code: str, message: str, line: int | None = None, **data: Any) -> Diagnostic:
    return Diagnostic(code, CODES[code][0], message, line, data)


def collapse(diagnostics: Iterable[Diagnostic], per_code: int = 10
             ) -> tuple[list[Diagnostic], dict[str, int]]:
    """The first ``per_code`` findings of each code, and how many of each were left out: a
    machine with 50,000 duplicate lines gets ten lines and a count, not 50,000 lines."""
    shown: list[Diagnostic] = []
    omitted: dict[str, int] = {}
    seen: dict[str, int] = {}
    for d in diagnostics:
        seen[d.code] = seen.get(d.code, 0) + 1
        if seen[d.code] <= per_code:
            shown.append(d)
        else:
            omitted[d.code] = omitted.get(d.code, 0) + 1
    return shown, omitted


def has_errors(diagnostics: Iterable[Diagnostic]) -> bool:
    return any(d.severity == ERROR for d in diagnostics)


