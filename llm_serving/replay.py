"""A backend that answers from a list: replays a recorded run's answers in order.

Use it to reproduce a generation run from its transcript without the model, and to feed the
generation loop answers that a real model gives only by chance (an empty answer, a 1 MB one,
broken Python): what the loop does with them is then testable.
"""

from __future__ import annotations

import json
from typing import Iterable, Sequence

from .base import Completion, FMError, Request


def _json(text: str, where: str):
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as e:
        raise FMError(f"{where}: not JSON ({type(e).__name__}: {str(e)[:120]})") from None


class ReplayBackend:
    constraints = frozenset()

    def __init__(self, answers: Iterable[str]):
        self.answers = list(answers)
        self.requests: list[Request] = []  # what was asked, in order

    #: A transcript's bound: a real one is a few hundred kB.
    MAX_BYTES = 256 * 2**20

    @classmethod
    def from_file(cls, path: str) -> "ReplayBackend":
        """The answers of a ``transcript.jsonl`` written by the generation loop (its
        ``answer`` records, in order), or of a JSON list of strings. A file that is not one
        is an :class:`FMError` naming the file (and the line)."""
        import os

        try:
            if os.path.getsize(path) > cls.MAX_BYTES:
                raise FMError(f"replay {path}: larger than {cls.MAX_BYTES:,} bytes")
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as e:
            raise FMError(f"replay {path}: cannot read it ({e})") from None
        if path.endswith(".jsonl"):
            answers = []
            for i, line in enumerate(text.splitlines(), 1):
                if not line.strip():
                    continue
                record = _json(line, f"replay {path}, line {i}")
                if not isinstance(record, dict):
                    raise FMError(f"replay {path}, line {i}: a JSON {type(record).__name__}, "
                                  "not a transcript record (an object)")
                if record.get("kind") == "answer":
                    if not isinstance(record.get("text"), str):
                        raise FMError(f"replay {path}, line {i}: an answer record without "
                                      "its text")
                    answers.append(record["text"])
            return cls(answers)
        answers = _json(text, f"replay {path}")
        if not isinstance(answers, list) or not all(isinstance(a, str) for a in answers):
            raise FMError(f"replay {path}: expected a JSON list of strings")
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
