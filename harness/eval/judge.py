"""The paper's LLM-as-judge protocol, and its agreement with the execution-based verdicts.

A judge FM of another family than the FM that wrote the artifact reads the task, the machine
and the labeling functions and answers two lines, ``STRUCTURE: CORRECT|INCORRECT`` and
``LABELING: CORRECT|INCORRECT`` (under a grammar where the backend enforces one). Cohen's kappa
(scikit-learn) measures how far the judge agrees with :mod:`harness.eval.correctness` beyond
chance, per check; an answer that cannot be read counts as no verdict and is reported.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

from harness.errors import HarnessError

JUDGE_CHECKS = ("structure", "labeling", "fully_correct")
GRAMMAR = ('root ::= "STRUCTURE: " v "\\nLABELING: " v\n'
           'v ::= "CORRECT" | "INCORRECT"\n')
_ANSWER = re.compile(r"STRUCTURE:\s*(CORRECT|INCORRECT)\s*LABELING:\s*(CORRECT|INCORRECT)",
                     re.IGNORECASE)

SYSTEM = ("You are an expert in reinforcement learning and formal methods. You judge whether "
          "a reward machine and its labeling functions correctly specify a task.")
PROMPT = """Task: {mission}
{spec}
Environment API for the labeling functions:
{api}

Reward machine (the first listed event of the current state that holds fires; `else` when
none holds; a final state means the task is done):
{larm}

Labeling functions (one per event; each returns True when its event holds):
```python
{labeling}
```

STRUCTURE is CORRECT when the machine reaches a final state exactly when the task is done,
through sub-goals that match the task. LABELING is CORRECT when every function detects
exactly its event. Answer in exactly two lines:
STRUCTURE: CORRECT or INCORRECT
LABELING: CORRECT or INCORRECT"""


class JudgeError(HarnessError, ValueError):
    pass


@dataclass
class JudgeVerdict:
    task_id: str
    fm: str
    structure: bool | None
    labeling: bool | None
    answer: str

    @property
    def fully_correct(self) -> bool | None:
        if self.structure is None or self.labeling is None:
            return None
        return self.structure and self.labeling


def parse_answer(text: str) -> tuple[bool | None, bool | None]:
    """``(structure, labeling)`` from a judge's answer; ``(None, None)`` when unreadable.

    Example:
        >>> parse_answer("STRUCTURE: CORRECT\\nLABELING: INCORRECT")
        (True, False)
        >>> parse_answer("I think it is fine")
        (None, None)
    """
    m = _ANSWER.search(text or "")
    if not m:
        return None, None
    return m.group(1).upper() == "CORRECT", m.group(2).upper() == "CORRECT"


def judge_prompt(task, larm_text: str, labeling: str) -> str:
    return PROMPT.format(mission=task.mission, spec=task.kind.spec_text(task), api=task.api.strip(),
                         larm=larm_text.strip(), labeling=(labeling or "").strip()[:6000])


def run_judge(backend, items: Sequence[tuple], seed: int = 0, batch: int = 8
              ) -> list[JudgeVerdict]:
    """``items``: (task, fm name, LARM text, labeling source); one judge answer each."""
    from llm_serving.base import Constraint, chat

    constraint = Constraint("grammar", GRAMMAR) if "grammar" in backend.constraints else None
    out: list[JudgeVerdict] = []
    for i in range(0, len(items), batch):
        chunk = items[i:i + batch]
        requests = [chat(("system", SYSTEM), ("user", judge_prompt(task, text, lab)),
                         max_tokens=16, temperature=0.0, seed=seed, constraint=constraint)
                    for task, _, text, lab in chunk]
        for (task, fm, _, _), completion in zip(chunk, backend.generate(requests)):
            structure, labeling = parse_answer(completion.text)
            out.append(JudgeVerdict(task.id, fm, structure, labeling, completion.text))
    return out


def check_families(judge_family: str, fm_families: Sequence[str]) -> None:
    """The paper's protocol: the judge is not of a family it judges."""
    same = sorted({f for f in fm_families if f == judge_family})
    if same:
        raise JudgeError(f"the judge is of the {judge_family} family, which it would judge; "
                         "pick a judge from another family (harness fms list)")


def agreement(execution: Sequence, judged: Sequence[JudgeVerdict]) -> dict[str, dict]:
    """Per check: Cohen's kappa between the execution verdicts and the judge's, the raw
    agreement, and how many answers were unreadable. Kappa is undefined (None) when both
    raters give one label throughout."""
    import numpy as np
    from sklearn.metrics import cohen_kappa_score

    by_key = {(v.fm, v.task_id): v for v in execution}
    out = {}
    for check in JUDGE_CHECKS:
        pairs = [(bool(getattr(by_key[(j.fm, j.task_id)], check)), getattr(j, check))
                 for j in judged if (j.fm, j.task_id) in by_key]
        read = [(a, b) for a, b in pairs if b is not None]
        a = np.array([x for x, _ in read], bool)
        b = np.array([y for _, y in read], bool)
        kappa = None
        if read and len(set(a) | set(b)) > 1:
            kappa = float(cohen_kappa_score(a, b))
            kappa = None if np.isnan(kappa) else kappa
        out[check] = {"kappa": kappa, "agreement": float(np.mean(a == b)) if read else None,
                      "judged": len(read), "unreadable": len(pairs) - len(read)}
    return out


def judge_fms(taskset, fms: Sequence[str], artifacts_out: str, verdicts: dict, judge: str,
              models: Sequence[str] = ()) -> dict[str, dict]:
    """The LLM-as-judge ``judge`` on every artifact of ``fms`` (``harness generate``'s
    ``--out``), and per FM its agreement with the execution ``verdicts``; the judge must be of
    another family than every FM it judges."""
    from harness.generation.artifacts import ArtifactError
    from harness.larm.text import write_larm
    from llm_serving.registry import get_model, make_backend

    from .correctness import fm_artifact, fm_info

    spec = get_model(judge, models)
    check_families(spec.family, [fm_info(artifacts_out, n, [t.id for t in taskset.tasks]).family
                                 for n in fms])
    backend = make_backend(spec)
    try:
        result = {}
        for name in fms:
            items = []
            for v in verdicts[name]:
                try:
                    larm, labeling_source = fm_artifact(artifacts_out, name, v.task_id)
                except ArtifactError:
                    continue
                if larm is not None:
                    items.append((taskset.task(v.task_id), name, write_larm(larm),
                                  labeling_source or ""))
            result[name] = agreement(verdicts[name], run_judge(backend, items))
        return result
    finally:
        backend.close()
