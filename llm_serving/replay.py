"""A backend that answers from a list: replays a recorded run's answers in order.

Use it to reproduce a generation run from its transcript without the model, and to feed the
generation loop answers that a real model gives only by chance (an empty answer, a 1 MB one,
broken Python): what the loop does with them is then testable.
"""

from __future__ import annotations

import json
from typing import Iterable, Sequence

from .base import Completion, FMError, Request


class ReplayBackend:
    constraints = frozenset()

    def __init__(self, answers: Iterable[str]):
        self.answers = list(answers)
        self.requests: list[Request] = []  # what was asked, in order

    @classmethod
    def from_file(cls, path: str) -> "ReplayBackend":
        """The answers of a ``transcript.jsonl`` written by the generation loop (its
        ``answer`` records, in order), or of a JSON list of strings."""
        with open(path, encoding="utf-8") as f:
            text = f.read()
        if path.endswith(".jsonl"):
            records = [json.loads(line) for line in text.splitlines() if line.strip()]
            return cls(r["text"] for r in records if r.get("kind") == "answer")
        answers = json.loads(text)
        if not isinstance(answers, list) or not all(isinstance(a, str) for a in answers):
            raise ValueError("expected a JSON list of strings")
        return cls(answers)

    def generate(self, requests: Sequence[Request]) -> list[Completion]:
        out = []
        for r in requests:
            self.requests.append(r)
            texts = []
            for _ in range(r.n):
                if not self.answers:
                    raise FMError(f"replay: no answer left for request {len(self.requests)}")
                texts.append(self.answers.pop(0))
            out.append(Completion(texts=texts, finish_reasons=["stop"] * r.n))
        return out

    def close(self) -> None:
        pass
