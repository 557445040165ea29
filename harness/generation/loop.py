"""The generation loop (the paper's section 2 and appendix prompts), one task at a time or many
in lockstep.

For each task: the RM generator and critic for up to N rounds, until the critic says
NO CHANGES NEEDED; then the labeling-function generator and critic the same way; then one
instruction per state. Beyond the paper, every answer first goes through the automatic critic
(:mod:`harness.generation.checks`: parse, verify, sandbox, probe, JAX tracing): its errors go
back to the generator, up to ``repairs`` times per round, before an FM critic reads anything;
and the RM and the instructions are decoded under a grammar where the backend enforces one.

A task's loop is a Python generator (a *program*) that yields what it needs, a model
:class:`~llm_serving.Request` or a :class:`HumanReview`, and receives the answer. So
:func:`run_programs` can step many tasks together and send their requests to the backend as one
batch (what vLLM wants), and a person can take the critic's place (``--human``) without the loop
knowing. Everything asked and answered is recorded in the task's transcript.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Generator, Iterable, Mapping

from harness.larm.diagnostics import Diagnostic, diagnostic, has_errors
from harness.larm.model import LARM
from harness.larm.text import write_larm
from harness.larm.verifier import verify
from llm_serving.base import Backend, Completion, Constraint, Request

from . import prompts
from .checks import (
    check_labeling,
    extract_instructions,
    extract_python,
    extract_rm,
    format_problems,
    function_names,
    missing_instructions,
)

APPROVED, CHANGES = "NO CHANGES NEEDED", "CHANGES REQUIRED"
HISTORY_CLIP = 8_000  # characters of an old answer kept in the generator's context


@dataclass(frozen=True)
class GenerationConfig:
    rounds: int = 3  # generator-critic rounds per phase (the paper's N)
    repairs: int = 2  # automatic-feedback retries per round, before the critic
    temperature: float = 0.7
    seed: int = 0
    constrain: bool = True  # grammar-constrained RM and instructions where supported
    history: int = 2  # generator-context exchanges kept (all of them in human mode)
    samples: int = 16  # states the labeling probe runs on
    max_tokens_rm: int = 768
    max_tokens_critic: int = 384
    max_tokens_labeling: int = 1024
    max_tokens_instructions: int = 384
    #: (states, transitions, rewards, name length) the RM grammar admits (prompts.rm_grammar)
    rm_grammar_limits: tuple[int, int, int, int] = (12, 32, 24, 40)

    def record(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def capped(self, max_tokens: int | None) -> "GenerationConfig":
        """This config with every answer capped at ``max_tokens`` (None: as it is)."""
        if max_tokens is None:
            return self
        return replace(self, max_tokens_rm=max_tokens, max_tokens_critic=max_tokens,
                       max_tokens_labeling=max_tokens, max_tokens_instructions=max_tokens)


@dataclass(frozen=True)
class HumanReview:
    """A request for a person to play the critic: they see the task's history so far."""

    task_id: str
    phase: str
    round: int
    candidate: str
    history: tuple[dict, ...]


@dataclass
class GenerationResult:
    task_id: str
    status: str  # verified | invalid | no-larm
    larm: LARM | None
    labeling_source: str | None
    diagnostics: list[Diagnostic]
    transcript: list[dict]
    approved: dict[str, bool] = field(default_factory=dict)
    fm_seconds: float = 0.0
    harness_seconds: float = 0.0
    ran_on: dict = field(default_factory=dict)  # harness.cluster.where() of the worker

    @property
    def tokens(self) -> tuple[int, int]:
        answers = [r for r in self.transcript if r["kind"] == "answer"]
        return (sum(r.get("prompt_tokens", 0) for r in answers),
                sum(r.get("completion_tokens", 0) for r in answers))


class _Context:
    """One task's transcript and settings, shared by its phases."""

    def __init__(self, task, cfg: GenerationConfig, human: bool):
        self.task, self.cfg, self.human = task, cfg, human
        self.transcript: list[dict] = []
        self.fm_seconds = 0.0
        self._samples: list[tuple] | None = None

    def record(self, kind: str, phase: str, round: int, **data: Any) -> None:
        self.transcript.append({"kind": kind, "phase": phase, "round": round,
                                "t": round_time(), **data})

    def samples(self) -> list[tuple]:
        if self._samples is None:
            self._samples = self.task.samples(self.cfg.samples, self.cfg.seed)
        return self._samples

    def request(self, phase: str, round: int, messages: list[dict], max_tokens: int,
                constraint: Constraint | None = None, temperature: float | None = None):
        """Yield a model request, record prompt and answer; returns the answer text."""
        self.record("prompt", phase, round, messages=messages[-1:] if len(messages) > 2
                    else messages, constraint=constraint.kind if constraint else None)
        seed = self.cfg.seed + len(self.transcript)
        c: Completion = yield Request(tuple(messages), max_tokens=max_tokens, seed=seed,
                                      temperature=self.cfg.temperature if temperature is None
                                      else temperature,
                                      constraint=constraint if self.cfg.constrain else None)
        self.fm_seconds += c.latency_s
        self.record("answer", phase, round, text=c.text, prompt_tokens=c.prompt_tokens,
                    completion_tokens=c.completion_tokens, latency_s=round6(c.latency_s),
                    finish_reason=(c.finish_reasons or [""])[0], constrained=c.constrained)
        return c


def round_time() -> float:
    return round(time.time(), 3)


def round6(x: float) -> float:
    return round(float(x), 6)


def _messages(first: str, exchanges: list[tuple[str, str]], keep: int | None) -> list[dict]:
    """The chat for one phase: its first prompt, then the last ``keep`` exchanges (answer,
    feedback), answers clipped to ``HISTORY_CLIP`` characters."""
    kept = exchanges if keep is None else exchanges[len(exchanges) - keep:] if keep else []
    out = [{"role": "system", "content": prompts.SYSTEM}, {"role": "user", "content": first}]
    for answer, feedback in kept:
        clipped = answer if len(answer) <= HISTORY_CLIP else (
            answer[:HISTORY_CLIP] + f"\n[... {len(answer) - HISTORY_CLIP:,} characters cut]")
        out += [{"role": "assistant", "content": clipped}, {"role": "user", "content": feedback}]
    return out


def verdict(text: str) -> bool:
    """Approved when the critic's last verdict is NO CHANGES NEEDED. No verdict: not approved
    (its text still goes back to the generator)."""
    upper = text.upper()
    return upper.rfind(APPROVED) > upper.rfind(CHANGES)


def _refine(ctx: _Context, phase: str, first_prompt: str, check: Callable[[str], tuple],
            critic_prompt: Callable[[str, list[Diagnostic]], str], max_tokens: int,
            constraint: Constraint | None):
    """Generator-critic rounds with automatic repairs; returns (best value, its diagnostics,
    approved). ``check(answer) -> (value | None, candidate text, diagnostics)``: a value is
    what could be read (it may still have errors). Best is the last error-free value the
    critic saw, else the last value read, else None."""
    cfg = ctx.cfg
    exchanges: list[tuple[str, str]] = []
    best, best_diags, approved = None, [], False
    fallback, last_diags = None, []
    keep = None if ctx.human else cfg.history
    for rnd in range(1, cfg.rounds + 1):
        value = None
        for _attempt in range(cfg.repairs + 1):
            completion = yield from ctx.request(
                phase, rnd, _messages(first_prompt, exchanges, keep), max_tokens, constraint)
            answer = completion.text
            value, candidate, diags = check(answer)
            if "length" in completion.finish_reasons and value is None:
                diags.append(diagnostic("answer-truncated", f"the answer was cut at the "
                                        f"{max_tokens}-token limit: write less"))
            ctx.record("diagnostics", phase, rnd, items=[d.to_dict() for d in diags])
            last_diags = diags
            if value is not None and not has_errors(diags):
                break
            if value is not None:  # read, but wrong: kept in case nothing better comes
                fallback = (value, candidate, diags)
            exchanges.append((answer, prompts.AUTOMATIC_FEEDBACK.format(
                problems=format_problems(diags) or "- the answer could not be read")))
            value = None
        if value is None:
            continue  # repairs used up: the next round starts from the automatic feedback
        best, best_diags = value, diags
        if ctx.human:
            review = yield HumanReview(ctx.task.id, phase, rnd, candidate,
                                       tuple(ctx.transcript))
            text = review.strip() or APPROVED
            ctx.record("human", phase, rnd, text=text)
        else:
            text = (yield from ctx.request(f"{phase}-critic", rnd, [
                {"role": "system", "content": prompts.SYSTEM},
                {"role": "user", "content": critic_prompt(candidate, diags)}],
                cfg.max_tokens_critic)).text
        approved = verdict(text)
        ctx.record("verdict", phase, rnd, approved=approved)
        if approved:
            break
        exchanges.append((answer, prompts.CRITIC_FEEDBACK.format(feedback=text.strip())))
    if best is None and fallback is not None:
        # Nothing passed the automatic critic: keep the last answer that could be read, so the
        # artifact shows what the model wrote (its status will be invalid).
        best, _, best_diags = fallback
    elif best is None:
        best_diags = last_diags  # nothing could be read: say why (no-larm's verification.json)
    return best, best_diags, approved


def _with_findings(prompt: str, diags: list[Diagnostic]) -> str:
    warnings = format_problems(diags)
    return prompt + (f"\n\nAutomatic checks also report:\n{warnings}" if warnings else "")


def task_program(task, cfg: GenerationConfig = GenerationConfig(), human: bool = False
                 ) -> Generator[Request | HumanReview, Any, GenerationResult]:
    """The whole loop for one task (:class:`tasksets.registry.Task`) as a program.

    A program that raises (a bug of the harness met by some answer) returns a result all the
    same: status no-larm, an internal-error diagnostic, and the transcript so far. So it is
    written like any other task instead of failing its batch, which a retry would repeat."""
    ctx = _Context(task, cfg, human)
    try:
        return (yield from _task_loop(ctx))
    except Exception as e:  # noqa: BLE001 - one task's crash, kept with its transcript
        import traceback

        where = traceback.extract_tb(e.__traceback__)[-1]
        diag = diagnostic("internal-error", f"{type(e).__name__}: {e} (at "
                          f"{os.path.basename(where.filename)}:{where.lineno})")
        ctx.record("error", "harness", 0, text=diag.message)
        return _result(ctx, "no-larm", None, None, [diag], {})


def _task_loop(ctx: _Context) -> Generator[Request | HumanReview, Any, GenerationResult]:
    task, cfg = ctx.task, ctx.cfg
    fam = task.kind

    def check_rm(answer: str):
        larm, text, diags = extract_rm(answer)
        return ((larm, text) if larm is not None else None), text, diags

    rm, rm_diags, rm_ok = yield from _refine(
        ctx, "rm", prompts.rm_prompt(task), check_rm,
        lambda cand, diags: _with_findings(prompts.RM_CRITIC.format(
            family=fam.title, mission=task.mission, candidate=cand.strip(),
            rm_format=prompts.RM_FORMAT), diags),
        cfg.max_tokens_rm, Constraint("grammar", prompts.rm_grammar(*cfg.rm_grammar_limits)))
    if rm is None:
        return _result(ctx, "no-larm", None, None, rm_diags, {"rm": False})
    larm, _ = rm
    larm_text = write_larm(larm)

    def check_lf(answer: str):
        source, diags = extract_python(answer)
        if source is None:
            return None, None, diags
        diags = check_labeling(task, larm, source, ctx.samples())
        return source, source, diags

    source, lf_diags, lf_ok = None, [], True
    if larm.events:
        source, lf_diags, lf_ok = yield from _refine(
            ctx, "labeling", prompts.LF_GENERATOR.format(
                mission=task.mission, larm=larm_text, events=", ".join(larm.events),
                api=task.api),
            check_lf,
            lambda cand, diags: _with_findings(prompts.LF_CRITIC.format(
                mission=task.mission, larm=larm_text, candidate=cand.strip(), api=task.api),
                diags),
            cfg.max_tokens_labeling, None)
    else:
        source = ""

    states = list(larm.referenced_states)
    form = "\n".join(f"{s}: <instruction>" for s in states)
    first = prompts.INSTRUCTIONS.format(mission=task.mission, larm=larm_text, form=form)
    exchanges: list[tuple[str, str]] = []
    found: dict[str, str] = {}
    for _attempt in range(cfg.repairs + 1):
        answer = (yield from ctx.request(
            "instructions", 1, _messages(first, exchanges, cfg.history),
            cfg.max_tokens_instructions,
            Constraint("grammar", prompts.instruction_grammar(states)))).text
        got, diags = extract_instructions(answer, states)
        for state, text in got.items():
            found.setdefault(state, text)
        diags = [d for d in diags if d.data.get("state") not in found]
        ctx.record("diagnostics", "instructions", 1, items=[d.to_dict() for d in diags])
        if len(found) == len(states):
            break
        exchanges.append((answer, prompts.AUTOMATIC_FEEDBACK.format(
            problems=format_problems(diags))))
    # Every state needs an instruction (its embedding is the policy's input): none is invented.
    instr_diags = [d for d in missing_instructions(states, found)]
    final = larm.with_instructions(found)
    # The machine's own findings (labeling coverage included when there are functions), the
    # sandbox's, and the missing instructions as errors (instead of the verifier's warnings).
    diags = [d for d in verify(final, None if source is None else function_names(source))
             if d.code != "missing-instruction"]
    diags += [d for d in lf_diags if d.code.startswith(("labeling-", "answer-"))] + instr_diags
    status = "invalid" if has_errors(diags) or source is None else "verified"
    return _result(ctx, status, final, source, diags, {"rm": rm_ok, "labeling": lf_ok})


def _result(ctx: _Context, status: str, larm, source, diags, approved) -> GenerationResult:
    return GenerationResult(ctx.task.id, status, larm, source, list(diags), ctx.transcript,
                      approved, fm_seconds=ctx.fm_seconds)


def run_programs(programs: Mapping[str, Generator], backend: Backend,
                 human: Callable[[HumanReview], str] | None = None,
                 on_done: Callable[[GenerationResult], None] | None = None
                 ) -> dict[str, GenerationResult]:
    """Step every program until it returns; each round of model requests goes to ``backend``
    as one batch. ``human`` answers :class:`HumanReview` s (the ``--human`` mode)."""
    results: dict[str, GenerationResult] = {}
    harness_s = dict.fromkeys(programs, 0.0)
    pending: dict[str, Any] = {}

    def advance(key: str, value: Any) -> None:
        start = time.perf_counter()
        try:
            pending[key] = programs[key].send(value)
        except StopIteration as stop:
            pending.pop(key, None)
            result: GenerationResult = stop.value
            result.harness_seconds = harness_s[key] + time.perf_counter() - start
            results[key] = result
            if on_done:
                on_done(result)
            return
        harness_s[key] += time.perf_counter() - start

    for key in programs:
        advance(key, None)
    while pending:
        for key in [k for k, v in pending.items() if isinstance(v, HumanReview)]:
            if human is None:
                raise RuntimeError("a program asked for a human review, but none is attached")
            advance(key, human(pending[key]))
        asks = [(k, v) for k, v in pending.items() if isinstance(v, Request)]
        if asks:
            for (key, _), completion in zip(asks, backend.generate([r for _, r in asks])):
                advance(key, completion)
    return results


def generate_tasks(tasks: Iterable, backend: Backend, cfg: GenerationConfig = GenerationConfig(),
                   human: Callable[[HumanReview], str] | None = None,
                   on_done: Callable[[GenerationResult], None] | None = None
                   ) -> dict[str, GenerationResult]:
    """Run the loop for ``tasks`` together on ``backend``."""
    programs = {t.id: task_program(t, cfg, human=human is not None) for t in tasks}
    return run_programs(programs, backend, human, on_done)
