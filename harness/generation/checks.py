"""The automatic critic: what an FM answer is worth before any FM critic sees it.

Model output is untrusted text. Each check takes an answer and returns what it could make of
it plus diagnostics (codes in :mod:`harness.larm.diagnostics`); none raises on bad input, so a
malformed answer becomes feedback for the generator, never a crash of the run.
"""

from __future__ import annotations

import ast
import re
from dataclasses import replace
from typing import Sequence

from harness.larm.diagnostics import Diagnostic, diagnostic, has_errors
from harness.larm.labeling import load_labeling
from harness.larm.model import LARM
from harness.larm.text import LARMParseError, parse_larm
from harness.larm.verifier import verify

#: Longer answers are not parsed (a runaway model; the transcript still keeps the answer).
MAX_ANSWER_CHARS = 64_000
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n(.*?)(?:```|\Z)", re.S)
_RM_START = re.compile(r"^\s*(REWARD_MACHINE|STATES)\s*:", re.M)


_NOT_TEXT = re.compile("[\x00\ud800-\udfff]")  # NUL and lone surrogates: not UTF-8 text


def _answer_problem(answer: str) -> Diagnostic | None:
    if not answer.strip():
        return diagnostic("answer-empty", "the answer is empty")
    if len(answer) > MAX_ANSWER_CHARS:
        return diagnostic("answer-too-long", f"the answer has {len(answer):,} characters "
                          f"(at most {MAX_ANSWER_CHARS:,} are read)")
    bad = _NOT_TEXT.search(answer)
    if bad:  # such a string cannot be written as UTF-8, nor parsed as Python
        return diagnostic("answer-not-text", f"character {bad.start() + 1} of the answer is "
                          f"{ascii(bad.group())}, not text")
    return None


def fenced_blocks(answer: str, languages: Sequence[str]) -> list[str]:
    """The contents of ```lang blocks whose tag is in ``languages`` ("" = untagged); an
    unclosed last block runs to the end of the answer."""
    return [m.group(2) for m in _FENCE.finditer(answer) if m.group(1).lower() in languages]


def extract_rm(answer: str) -> tuple[LARM | None, str | None, list[Diagnostic]]:
    """(machine, its text as the model wrote it, diagnostics) from a generator's answer: the
    ```plaintext block, or else the text from the first REWARD_MACHINE:/STATES: line. A machine
    that parses is also verified (without labeling coverage: there are no functions yet)."""
    problem = _answer_problem(answer)
    if problem:
        return None, None, [problem]
    blocks = [b for b in fenced_blocks(answer, ("plaintext", "text", "")) if _RM_START.search(b)]
    if blocks:
        text = blocks[-1]
    else:
        start = _RM_START.search(answer)
        if start is None:
            return None, None, [diagnostic("answer-no-block", "no reward machine found: expected "
                                           "a ```plaintext block starting REWARD_MACHINE:")]
        text = answer[start.start():]
    try:
        larm = parse_larm(text, "answer")
    except LARMParseError as e:
        return None, text, [diagnostic("parse-error", f"column {e.column}: {e.message}", e.line,
                                       column=e.column)]
    # Instructions come in their own phase: their absence is no finding yet.
    return larm, text, [d for d in verify(larm) if d.code != "missing-instruction"]


def extract_python(answer: str) -> tuple[str | None, list[Diagnostic]]:
    """The labeling source in an answer: its ```python blocks joined, or the whole answer when
    it is Python by itself."""
    problem = _answer_problem(answer)
    if problem:
        return None, [problem]
    blocks = fenced_blocks(answer, ("python", "py"))
    if blocks:
        return "\n\n".join(b.strip("\n") for b in blocks) + "\n", []
    try:
        ast.parse(answer)
        return answer, []
    except SyntaxError:
        return None, [diagnostic("answer-no-block", "no Python found: expected a ```python "
                                 "block with one function per event")]


def function_names(source: str) -> list[str]:
    """The top-level functions a labeling source defines ([] when it is not Python)."""
    try:
        return [n.name for n in ast.parse(source).body if isinstance(n, ast.FunctionDef)]
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        # ValueError: NUL bytes, lone surrogates (UnicodeEncodeError); deep nesting recurses
        return []


def check_labeling(task, larm: LARM, source: str, samples: Sequence[tuple]) -> list[Diagnostic]:
    """Sandbox check, coverage against the machine's events, a probe on ``samples`` in a child
    process (limits on time and memory), then the family's own checks (XLand: the JAX tracing
    the vector env does)."""
    lab = load_labeling(source, larm.events, task.kind.policy, samples=list(samples))
    out = list(lab.diagnostics)
    if not has_errors(out):
        out += task.kind.extra_checks(task, larm, source)
    return out


_INSTRUCTION = re.compile(r"^[\s*\-#>`]*([A-Za-z_][A-Za-z0-9_]*)[\s*`]*[:=\-\u2013]\s*(.+?)\s*$")


def extract_instructions(answer: str, states: Sequence[str]
                         ) -> tuple[dict[str, str], list[Diagnostic]]:
    """``state: instruction`` lines for the given states (bullets and bold marks tolerated);
    the first line per state wins."""
    problem = _answer_problem(answer)
    if problem:
        return {}, [problem]
    found: dict[str, str] = {}
    for line in answer.splitlines():
        m = _INSTRUCTION.match(line)
        if m and m.group(1) in states and m.group(1) not in found:
            text = m.group(2).strip().strip("*`\"'").strip()
            if text:
                found[m.group(1)] = text[:300]
    return found, missing_instructions(states, found)


def missing_instructions(states: Sequence[str], found: dict[str, str]) -> list[Diagnostic]:
    """Errors here, unlike in a hand-written LARM file: the embedding needs every state's."""
    return [replace(diagnostic("missing-instruction", f"no instruction for state {s}", state=s),
                    severity="error") for s in states if s not in found]


def format_problems(diagnostics: Sequence[Diagnostic], limit: int = 12) -> str:
    """The errors (and warnings) as lines a model can act on; infos are left out."""
    shown = [d for d in diagnostics if d.severity != "info"]
    shown.sort(key=lambda d: d.severity != "error")
    lines = [f"- {d}" for d in shown[:limit]]
    if len(shown) > limit:
        lines.append(f"- ... and {len(shown) - limit} more")
    return "\n".join(lines)
