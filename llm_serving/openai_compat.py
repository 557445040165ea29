"""Any OpenAI-compatible chat server by base URL: vLLM's, llama.cpp's, others.

Requests of a batch go out concurrently (the server batches them). Constraints travel in the
request body in the dialect of the server: ``flavour="vllm"`` sends vLLM's
``structured_outputs`` (grammar, regex, json), ``flavour="llama.cpp"`` sends llama.cpp's
``grammar`` field and its ``response_format`` schema, ``flavour="plain"`` sends none.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Sequence

from .base import Completion, FMError, Request, Timer

FLAVOURS = {"vllm": frozenset({"grammar", "regex", "json_schema"}),
            "llama.cpp": frozenset({"grammar", "json_schema"}),
            "plain": frozenset()}


class OpenAIBackend:
    def __init__(self, base_url: str, model: str, api_key: str = "EMPTY",
                 flavour: str = "plain", concurrency: int = 8, timeout_s: float = 600.0,
                 max_retries: int = 2):
        try:
            import openai
        except ImportError as e:
            raise FMError("the OpenAI-compatible backend needs the openai package") from e
        if flavour not in FLAVOURS:
            raise FMError(f"{base_url}: unknown server flavour {flavour!r}; use "
                          f"{', '.join(FLAVOURS)}")
        self.base_url, self.model, self.flavour = base_url, model, flavour
        self.constraints = FLAVOURS[flavour]
        self._errors = (openai.APIError, openai.APIConnectionError, openai.APITimeoutError)
        self.client = openai.OpenAI(base_url=base_url, api_key=api_key, timeout=timeout_s,
                                    max_retries=max_retries)
        self.pool = ThreadPoolExecutor(max_workers=max(1, concurrency))

    def _body(self, request: Request) -> dict[str, Any]:
        c = request.constraint
        if c is None or c.kind not in self.constraints:
            return {}
        if self.flavour == "vllm":
            key = {"grammar": "grammar", "regex": "regex", "json_schema": "json"}[c.kind]
            return {"extra_body": {"structured_outputs": {key: c.value}}}
        if c.kind == "grammar":
            return {"extra_body": {"grammar": c.value}}
        return {"response_format": {"type": "json_object", "schema": json.loads(c.value)}}

    def _one(self, request: Request, i: int) -> tuple[str, str, int, int]:
        settings = dict(model=self.model, max_tokens=request.max_tokens,
                        temperature=request.temperature,
                        seed=None if request.seed is None else request.seed + i,
                        stop=list(request.stop) or None, **self._body(request))
        try:
            if request.prompt is not None:
                answer = self.client.completions.create(prompt=request.prompt, **settings)
                text = answer.choices[0].text
            else:
                answer = self.client.chat.completions.create(messages=list(request.messages),
                                                             **settings)
                text = answer.choices[0].message.content
        except self._errors as e:
            raise FMError(f"{self.base_url} ({self.model}): {type(e).__name__}: {e}") from None
        choice = answer.choices[0]
        usage = answer.usage
        return (text or "", choice.finish_reason or "",
                getattr(usage, "prompt_tokens", 0) or 0,
                getattr(usage, "completion_tokens", 0) or 0)

    def generate(self, requests: Sequence[Request]) -> list[Completion]:
        with Timer() as t:
            futures = [[self.pool.submit(self._one, r, i) for i in range(r.n)] for r in requests]
            results = [[f.result() for f in fs] for fs in futures]
        out = []
        for r, answers in zip(requests, results):
            c = r.constraint
            out.append(Completion(
                texts=[a[0] for a in answers], finish_reasons=[a[1] for a in answers],
                prompt_tokens=sum(a[2] for a in answers),
                completion_tokens=sum(a[3] for a in answers),
                # Requests run concurrently: each reports the batch's wall time.
                latency_s=t.seconds,
                constrained=c.kind if c is not None and c.kind in self.constraints else None))
        return out

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.client.close()
