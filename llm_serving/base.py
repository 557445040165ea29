"""One interface for every foundation-model backend.

A backend answers a batch of :class:`Request` s with one :class:`Completion` each; a request
is a chat (a list of ``{"role", "content"}`` messages) with sampling settings and an optional
:class:`Constraint` on the answer's form. Backends batch as well as they can (vLLM in one
``generate`` call, an OpenAI-compatible server through concurrent requests, the embedded model
one after the other) and report tokens and latency, so a run can say where its time went.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, Protocol, Sequence, runtime_checkable

from harness.errors import HarnessError

ConstraintKind = Literal["grammar", "regex", "json_schema"]


class FMError(HarnessError, RuntimeError):
    """A backend that cannot answer (server down, model missing, bad settings); the message
    names the backend and the model."""


@dataclass(frozen=True)
class Constraint:
    """A form the answer must take. ``grammar`` is GBNF (llama.cpp's dialect; vLLM's xgrammar
    reads it too), ``regex`` a Python-style regular expression, ``json_schema`` a JSON text."""

    kind: ConstraintKind
    value: str

    def __post_init__(self) -> None:
        if self.kind not in ("grammar", "regex", "json_schema"):
            raise ValueError(f"constraint kind {self.kind!r}: use grammar, regex or json_schema")


@dataclass(frozen=True)
class Request:
    """A chat (``messages``) or, with ``prompt`` set and no messages, a plain completion of
    that text (for base models, which have no chat template)."""

    messages: tuple[dict[str, str], ...] = ()
    max_tokens: int = 512
    temperature: float = 0.7
    seed: int | None = None
    n: int = 1
    constraint: Constraint | None = None
    stop: tuple[str, ...] = ()
    prompt: str | None = None

    def __post_init__(self) -> None:
        if (self.prompt is None) == (not self.messages):
            raise ValueError("a request is either a chat (messages) or a completion (prompt)")
        for i, m in enumerate(self.messages):
            if set(m) != {"role", "content"} or m["role"] not in ("system", "user", "assistant"):
                raise ValueError(f"message {i}: expected {{'role': system|user|assistant, "
                                 f"'content': text}}, got {sorted(m)}")
        if self.n < 1 or self.max_tokens < 1:
            raise ValueError("n and max_tokens must be at least 1")


def chat(*turns: tuple[str, str], **settings) -> Request:
    """``chat(("system", s), ("user", u), max_tokens=256)``: a request from (role, text) pairs."""
    return Request(tuple({"role": r, "content": c} for r, c in turns), **settings)


def complete(prompt: str, **settings) -> Request:
    """``complete("REWARD_MACHINE:\\n", max_tokens=64)``: continue ``prompt`` as plain text."""
    return Request(prompt=prompt, **settings)


@dataclass
class Completion:
    """The answers to one request (``n`` texts) and what they cost."""

    texts: list[str]
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    finish_reasons: list[str] = field(default_factory=list)
    #: The constraint really applied (None when the backend could not apply the request's).
    constrained: str | None = None

    @property
    def text(self) -> str:
        return self.texts[0] if self.texts else ""


@runtime_checkable
class Backend(Protocol):
    #: Constraint kinds this backend enforces; others are dropped (``Completion.constrained``).
    constraints: frozenset[str]

    def generate(self, requests: Sequence[Request]) -> list[Completion]: ...

    def close(self) -> None: ...


class Timer:
    """``with Timer() as t: ...; t.seconds``."""

    def __enter__(self) -> "Timer":
        self.start = time.perf_counter()
        self.seconds = 0.0
        return self

    def __exit__(self, *exc) -> None:
        self.seconds = time.perf_counter() - self.start
