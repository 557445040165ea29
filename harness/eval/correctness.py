"""LARM correctness per FM family: execution-based verdicts against the reference LARMs.

For one generated artifact (an FM's ``larm.rm`` and ``labeling.py`` for one task):

1. **parses**: the machine text reads as a LARM.
2. **verifies**: the verifier and the labeling sandbox's static gate find no error.
3. **structure correct**: the FM's automaton and the reference accept the same event
   sequences once the FM's events are mapped to the reference events they mean. The meaning
   of an FM event is the reference predicate its function agrees with on the sampled states
   (at least ``MAP_AGREEMENT`` of them; an exact name match breaks ties). The alphabet is
   every valuation of the reference events seen on the sampled states, plus each event alone
   and none at all; a product construction (breadth-first over pairs of states) decides
   equivalence and returns the shortest word one machine accepts and the other does not.
4. **labeling correct**: each FM function agrees with the reference predicate it is mapped to
   on every sampled state. The states come from rollouts of the task's own env: solved
   episodes (the solvers walk through every sub-goal) and random walks. FM functions run in
   the sandbox's probe child, under its time and memory limits.
5. **fully correct**: all of the above.

The FM name ``paper`` (``PAPER_FM``) is the paper's printed machines and labeling functions,
which GPT-4o wrote: each task that one of them is for is judged as an FM's artifact would be,
so the printed machines stand on the board beside the FMs that run here.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np

from harness.errors import HarnessError

MAP_AGREEMENT = 0.9
CHECKS = ("parses", "verifies", "structure", "labeling", "fully_correct")


#: The FM name of the paper's printed machines (``tasksets.paper_machines``), and who wrote them.
PAPER_FM = "paper"
PAPER_FAMILY = "gpt-4o"


class CorrectnessError(HarnessError, ValueError):
    """A correctness request that cannot run (an unknown task, say); the message names it."""


@dataclass
class Verdict:
    fm: str
    family: str
    task_id: str
    parses: bool = False
    verifies: bool = False
    structure: bool = False
    labeling: bool = False
    reasons: dict[str, str] = field(default_factory=dict)  # check -> why it failed
    mapping: dict[str, str] = field(default_factory=dict)  # FM event -> reference event
    counterexample: list[list[str]] | None = None  # letters: the reference events that hold
    samples: int = 0

    @property
    def fully_correct(self) -> bool:
        return self.parses and self.verifies and self.structure and self.labeling

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "fully_correct": self.fully_correct}


# ---------------------------------------------------------------- structure


def _letters(ref_events: Sequence[str], observed: Sequence[frozenset[str]]) -> list[frozenset]:
    letters = [frozenset()] + [frozenset([e]) for e in ref_events] + list(observed)
    return list(dict.fromkeys(letters))


def structure_counterexample(fm, ref, mapping: dict[str, str],
                             observed: Sequence[frozenset[str]] = ()
                             ) -> list[frozenset[str]] | None:
    """The shortest word (letters = sets of reference events that hold) on which ``fm``
    (events renamed by ``mapping``) and ``ref`` disagree on acceptance (ending in a final
    state); None when they accept the same words over this alphabet.

    Example:
        >>> from harness.larm.text import parse_larm
        >>> ref = parse_larm('''REWARD_MACHINE:
        ... STATES: u0, u1, u2
        ... INITIAL_STATE: u0
        ... TRANSITION_FUNCTION:
        ... (u0, key) -> u1
        ... (u1, door) -> u2
        ... REWARD_FUNCTION:
        ... (u0, key, u1) -> 0.5
        ... (u1, door, u2) -> 1
        ... ''')
        >>> skip = parse_larm('''REWARD_MACHINE:
        ... STATES: a, b
        ... INITIAL_STATE: a
        ... TRANSITION_FUNCTION:
        ... (a, opened) -> b
        ... REWARD_FUNCTION:
        ... (a, opened, b) -> 1
        ... ''')
        >>> [sorted(x) for x in structure_counterexample(skip, ref, {"opened": "door"})]
        [['door']]
    """
    letters = _letters(ref.events, observed)
    start = (fm.initial_state, ref.initial_state)
    parent: dict[tuple, tuple | None] = {start: None}
    queue = deque([start])
    while queue:
        pair = queue.popleft()
        u_fm, u_ref = pair
        if (u_fm in fm.final_states) != (u_ref in ref.final_states):
            word = []
            while parent[pair] is not None:
                pair, letter = parent[pair]
                word.append(letter)
            return word[::-1]
        for letter in letters:
            nxt = (fm.step(u_fm, lambda e: mapping.get(e) in letter)[0],
                   ref.step(u_ref, lambda e: e in letter)[0])
            if nxt not in parent:
                parent[nxt] = (pair, letter)
                queue.append(nxt)
    return None


def map_events(fm_values: dict[str, np.ndarray], ref_values: dict[str, np.ndarray]
               ) -> tuple[dict[str, str], dict[str, str]]:
    """FM event -> the reference event its function agrees with most (at least
    ``MAP_AGREEMENT`` of the samples; a name match wins a tie); and, for FM events that map
    to nothing, why."""
    mapping, why = {}, {}
    for e, v in fm_values.items():
        scored = sorted(((float(np.mean(v == r)), k == e, k) for k, r in ref_values.items()),
                        reverse=True)
        if scored and scored[0][0] >= MAP_AGREEMENT:
            mapping[e] = scored[0][2]
        else:
            best = f"best {scored[0][2]} at {scored[0][0]:.0%}" if scored else "no reference"
            why[e] = f"{e} matches no reference predicate ({best} of the states)"
    return mapping, why


# ---------------------------------------------------------------- samples


def rollout_samples(task, n_random: int = 48, solved: int = 3, seed: int = 0) -> list[tuple]:
    """Labeling inputs along solved episodes of ``task`` (every state of the solution) and
    along random walks, as the product MDP passes them."""
    samples = list(task.samples(n_random, seed))
    for k in range(solved):
        try:
            samples += task.kind.solved_episode(task, seed + 1 + k)
        except Exception:  # noqa: BLE001 - a layout the solver gives up on: take the next
            continue
    return samples


def predicate_values(task, source: str, names: Sequence[str], samples: Sequence[tuple]
                     ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Each function's answers on ``samples``, run in the sandbox's probe child; and, for the
    functions that failed, the diagnostic."""
    from harness.larm.labeling import probe

    values: dict[str, list[bool]] = {}
    failed, diags = probe(source, list(names), samples, task.kind.policy, values=values)
    why = {d.data["function"]: f"{d.code}: {d.message}" for d in diags
           if d.data.get("function") in failed}
    return {n: np.array(v, bool) for n, v in values.items() if n not in failed}, why


def reference_values(task, samples: Sequence[tuple]) -> dict[str, np.ndarray]:
    """The reference predicates on ``samples`` (trusted code: run in this process)."""
    ref = task.reference()
    lab = task.labeling(ref.labeling_source, ref.larm.events)
    return {e: np.array([bool(lab(e, *s)) for s in samples]) for e in ref.larm.events}


# ---------------------------------------------------------------- one artifact


def judge_artifact(fm: str, family: str, task, larm, labeling_source: str | None,
                   samples: Sequence[tuple],
                   ref_values: dict[str, np.ndarray]) -> Verdict:
    """The execution-based verdicts for one (FM, task) artifact."""
    from harness.larm.labeling import load_labeling
    from harness.larm.verifier import verify

    v = Verdict(fm, family, task.id, samples=len(samples))
    if larm is None:
        v.reasons["parses"] = "no machine could be read from the FM's answers"
        return v
    v.parses = True
    ref = task.reference().larm
    names: list[str] = []
    problems = []
    if labeling_source is None:
        problems.append("no labeling functions")
    else:
        lab = load_labeling(labeling_source, larm.events, task.kind.policy)
        names = list(lab.names)
        problems += [f"{d.code}: {d.message}" for d in lab.diagnostics if d.severity == "error"]
    problems += [f"{d.code}: {d.message}" for d in verify(larm, names or None)
                 if d.severity == "error"]
    v.verifies = not problems
    if problems:
        v.reasons["verifies"] = "; ".join(problems[:4])
    fm_values, failed = (predicate_values(task, labeling_source, names, samples)
                         if names else ({}, {}))
    fm_values = {e: x for e, x in fm_values.items() if e in larm.events}
    mapping, unmapped = map_events(fm_values, ref_values)
    for e in larm.events:  # a function that failed keeps its name's meaning, if any
        if e not in mapping and e not in fm_values and e in ref.events:
            mapping[e] = e
    v.mapping = mapping
    missing = [e for e in larm.events if e not in mapping]
    if missing:
        v.reasons["structure"] = "; ".join(
            unmapped.get(e) or failed.get(e) or f"{e} has no labeling function"
            for e in missing[:4])
    else:
        observed = list(dict.fromkeys(frozenset(k for k, r in ref_values.items() if r[i])
                                      for i in range(len(samples))))
        word = structure_counterexample(larm, ref, mapping, observed)
        v.structure = word is None
        if word is not None:
            v.counterexample = [sorted(x) for x in word]
            accepts = "the FM's machine" if _accepts(larm, word, mapping, True) else \
                "the reference"
            shown = " ".join("{" + ",".join(sorted(x)) + "}" for x in word) or "(empty)"
            v.reasons["structure"] = f"on {shown} only {accepts} reaches a final state"
    wrong = []
    for e in larm.events:
        if e in failed:
            wrong.append(f"{e}: {failed[e]}")
        elif e not in fm_values:
            wrong.append(f"{e}: no labeling function")
        elif e not in mapping or not np.array_equal(fm_values[e], ref_values[mapping[e]]):
            target = mapping.get(e)
            agree = np.mean(fm_values[e] == ref_values[target]) if target else 0.0
            wrong.append(f"{e} agrees with {target or 'no reference predicate'} on "
                         f"{agree:.0%} of {len(samples)} states")
    v.labeling = not wrong and bool(larm.events)
    if wrong:
        v.reasons["labeling"] = "; ".join(wrong[:4])
    return v


def _accepts(larm, word, mapping, is_fm: bool) -> bool:
    u = larm.initial_state
    for letter in word:
        u = larm.step(u, (lambda e: mapping.get(e) in letter) if is_fm
                      else (lambda e: e in letter))[0]
    return u in larm.final_states


# ---------------------------------------------------------------- many artifacts


@dataclass
class FMInfo:
    name: str
    family: str
    params_b: float | None


def fm_info(artifacts_out: str, fm: str, task_ids: Sequence[str]) -> FMInfo:
    """The FM's registry record as its artifacts' manifests wrote it."""
    import json
    import os

    if fm == PAPER_FM:  # the paper does not say GPT-4o's size
        return FMInfo(fm, PAPER_FAMILY, None)
    for task_id in task_ids:
        path = os.path.join(artifacts_out, fm, task_id, "manifest.json")
        try:
            with open(path) as f:
                record = json.load(f).get("fm") or {}
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(record, dict):
            size = record.get("params_b")
            return FMInfo(fm, str(record.get("family", "unknown")),
                          float(size) if isinstance(size, (int, float)) else None)
    return FMInfo(fm, "unknown", None)


def assess(taskset, fms: Sequence[str], artifacts_out: str, tasks: Sequence[str] = (),
           n_random: int = 48, solved: int = 3, progress: bool = True
           ) -> dict[str, list[Verdict]]:
    """Verdicts for every (FM, task) artifact under ``artifacts_out`` (``harness generate``'s
    ``--out``); the sampled states are drawn once per task and shared by all FMs. A task
    without a finished artifact is a verdict that fails at ``parses``, with the reason."""
    from harness.generation.artifacts import ArtifactError
    from harness.progress import progress_bar

    chosen = [t for t in taskset.tasks if not tasks or t.id in tasks]
    unknown = set(tasks) - {t.id for t in chosen}
    if unknown:
        raise CorrectnessError(f"--task {', '.join(sorted(unknown))}: not in {taskset.name}")
    printed = paper_sources([t.id for t in chosen]) if PAPER_FM in fms else {}
    if PAPER_FM in fms and not printed:
        raise CorrectnessError(f"--fm {PAPER_FM}: the paper prints no reward machine for any "
                               f"task of {taskset.name} chosen here")
    infos = {fm: fm_info(artifacts_out, fm, [t.id for t in chosen]) for fm in fms}
    out: dict[str, list[Verdict]] = {fm: [] for fm in fms}
    with progress_bar("correctness", len(chosen), progress) as bar:
        for task in chosen:
            samples = rollout_samples(task, n_random, solved)
            ref_values = reference_values(task, samples)
            for fm in fms:
                if fm == PAPER_FM and task.id not in printed:
                    continue  # judged only where the paper has a machine
                try:
                    larm, labeling_source = fm_artifact(artifacts_out, fm, task.id)
                except ArtifactError as e:
                    v = Verdict(fm, infos[fm].family, task.id, samples=len(samples))
                    v.reasons["parses"] = str(e)
                    out[fm].append(v)
                    continue
                out[fm].append(judge_artifact(fm, infos[fm].family, task, larm,
                                              labeling_source, samples, ref_values))
            bar.advance()
    return out


def fm_artifact(artifacts_out: str, fm: str, task_id: str) -> tuple[Any, str | None]:
    """(machine or None, labeling source or None) that ``fm`` wrote for ``task_id``: its
    artifact's under ``artifacts_out``, or for ``PAPER_FM`` the printed machine's. An
    ``ArtifactError`` names what is missing."""
    from harness.generation.artifacts import ArtifactError, read_artifact

    if fm == PAPER_FM:
        printed = paper_sources([task_id])
        if task_id not in printed:
            raise ArtifactError(f"the paper prints no reward machine for task {task_id}")
        return printed[task_id]
    art = read_artifact(artifacts_out, fm, task_id)
    return art.larm, art.labeling_source


def paper_sources(task_ids: Sequence[str]) -> dict[str, tuple[Any, str | None]]:
    """task -> (machine, labeling source) of the paper's printed machine for it, as printed,
    for those of ``task_ids`` one is for. Unlike ``--larms paper`` this keeps the machines
    that cannot be trained on (Craftium's): a verdict says what is wrong with them."""
    from tasksets.paper_machines import paper_machines

    return {t: (m.larm, m.labeling_source) for m in paper_machines().values()
            for t in m.tasks if t in task_ids}


def rates(verdicts: Sequence[Verdict]) -> dict[str, dict[str, float]]:
    """Per check: the share of tasks that pass it, with a 95% Wilson interval."""
    from statsmodels.stats.proportion import proportion_confint

    n = len(verdicts)
    out = {}
    for check in CHECKS:
        k = sum(bool(getattr(v, check)) for v in verdicts)
        low, high = proportion_confint(k, n, alpha=0.05, method="wilson") if n else (0, 0)
        out[check] = {"rate": k / n if n else float("nan"), "low": float(low),
                      "high": float(high), "passed": k, "tasks": n}
    return out
