"""Turning evaluations and correctness verdicts into board entries (``harness submit``'s
stage, which evaluates and then records here, is :func:`harness.stages.submit_stage`)."""

from __future__ import annotations

import hashlib
from typing import Any, Sequence

from . import metrics as names
from .store import BoardError, Record, Recorded, Store, board_name, taskset_version


def _sha() -> str:
    from harness.provenance import git_sha

    return git_sha() or ""


def policy_metrics(evals: dict[str, Any], reps: int | None = None) -> tuple[dict, dict]:
    """Headline metrics (per split: IQM and 95% interval of success and env return, their
    mean ± sd over training seeds, mean length, episode count) and the raw score matrices,
    from {split: EvalResult}."""
    import numpy as np

    from harness.eval.stats import REPS, estimate, mean_sd

    metrics, scores = {}, {}
    for split, ev in evals.items():
        per = {}
        for metric in ("success", "return_env", "return_rm", "length"):
            # rows: (training seed, evaluation seed); "seeds" below says which is which
            per[metric] = ev.evaluation_matrix(metric).tolist()
            if metric in ("success", "return_env"):
                # over training seeds where there are two or more, else the one policy's
                # evaluation seeds; `runs` says how many (names.interval_over reads it back)
                est = estimate(ev, metric, reps=reps or REPS)
                metrics.update({names.policy(split, metric, stat): value for stat, value in
                                zip(names.INTERVAL, (est.point, est.low, est.high))})
                metrics[names.policy(split, metric, "runs")] = float(est.runs)
                spread = mean_sd(ev.per_train_seed(metric))
                metrics.update({names.policy(split, metric, stat): value for stat, value in
                                zip(names.MEAN_SD, (spread.mean, spread.sd))})
                metrics[names.train_seeds(split)] = float(spread.n)
        metrics[names.length(split)] = float(np.mean(per["length"]))
        metrics[names.episodes(split)] = float(sum(len(r.success) for r in ev.results))
        scores[split] = {**per, "tasks": ev.tasks, "seeds": ev.seeds,
                         "progress": {r.task_id: r.progress() for r in ev.results
                                      if r.seed == ev.seeds[0]}}
    return metrics, scores


def record_policy(store: Store, taskset, entry: str, evals: dict[str, Any], spec, digest: str,
                  source: str = "harness", fm: str = "", family: str = "",
                  size_b: float | None = None, files: dict[str, str] | None = None,
                  rename: bool = False, extra: dict[str, str] | None = None,
                  training_success: Sequence[float] = ()) -> Recorded:
    """``training_success``: each training seed's success over the training episodes of its
    last tenth of training (the harness's own runs; never a submitter's number)."""
    from harness.eval.stats import mean_sd

    metrics, scores = policy_metrics(evals)
    if training_success:
        spread = mean_sd(list(training_success))
        metrics.update({names.training_success(stat): value for stat, value in
                        zip(names.MEAN_SD, (spread.mean, spread.sd))})
    seeds = sorted({s for ev in evals.values() for s in ev.seeds})
    record = Record(entry=entry, board=board_name("policy", taskset.name),
                    taskset=taskset.name, taskset_version=taskset_version(taskset),
                    digest=digest, fm=fm or spec.larms, family=family, size_b=size_b,
                    algo=spec.algo, variant=spec.variant, seeds=",".join(map(str, seeds)),
                    source=source, harness_sha=_sha(),
                    extra={"fusion": spec.fusion, "train_seed": str(spec.seed),
                           "train_steps": str(spec.steps), "crm": str(spec.crm).lower(),
                           "shaping": spec.shaping, "embedder": spec.embedder,
                           "intrinsic": spec.intrinsic, "reward": spec.reward,
                           # how it was evaluated: greedy (0) or epsilon-greedy
                           "eval_epsilon": f"{_epsilon(evals):g}", **(extra or {})})
    params = {f"hp.{k}": v for k, v in spec.overrides.items()}
    return store.record(record, metrics, params, scores, files or {}, rename=rename)


def _epsilon(evals: dict[str, Any]) -> float:
    """The evaluation epsilon of ``evals`` (one protocol for every split)."""
    found = {float(getattr(ev, "epsilon", 0.0)) for ev in evals.values()}
    if len(found) > 1:
        raise BoardError(f"one entry evaluated with several epsilons: {sorted(found)}")
    return found.pop() if found else 0.0


def correctness_digest(verdicts: Sequence) -> str:
    h = hashlib.sha256()
    for v in verdicts:
        h.update(repr(sorted(v.to_json().items())).encode())
    return h.hexdigest()


def record_correctness(store: Store, taskset, fm: str, family: str, size_b: float | None,
                       verdicts: Sequence, judge: dict | None = None,
                       judge_fm: str = "", rename: bool = False) -> Recorded:
    from harness.eval.correctness import rates

    metrics = {"tasks": float(len(verdicts))}
    for check, r in rates(verdicts).items():
        metrics.update({names.check(check, stat): r[stat] for stat in ("rate", "low", "high")})
    for check, a in (judge or {}).items():
        for k in ("kappa", "agreement"):
            if a.get(k) is not None:
                metrics[names.judge(check, k)] = a[k]
    record = Record(entry=fm, board=board_name("larm-correctness", taskset.name),
                    taskset=taskset.name, taskset_version=taskset_version(taskset),
                    digest=correctness_digest(verdicts), fm=fm, family=family, size_b=size_b,
                    harness_sha=_sha(), extra={"judge": judge_fm} if judge_fm else {})
    scores = {"verdicts": [v.to_json() for v in verdicts], "judge": judge or {}}
    return store.record(record, metrics, {}, scores, rename=rename)


def record_react(store: Store, taskset, fm_spec, evals: dict[str, Any], stats,
                 larms: str = "reference") -> Recorded:
    """The ReAct agent of ``fm_spec`` (a registered model) on ``policy/<taskset>`` as
    ``react/<fm>`` (``-2``, ... when that name holds another agent), with what it cost per
    episode. Its digest names the agent (model, prompt, grammar, settings): the same agent
    again is the entry already there."""
    from harness.eval.react import ReActSpec, agent_digest

    summary = {k: f"{v:.6g}" for k, v in stats.summary().items()}
    return record_policy(store, taskset, f"react/{fm_spec.name}", evals,
                         ReActSpec(larms=larms, fm=fm_spec.name),
                         agent_digest(fm_spec.record(), taskset.tasks[0].kind),
                         source="harness", fm=fm_spec.name, family=fm_spec.family,
                         size_b=fm_spec.params_b, rename=True,
                         extra={"agent": "react", **summary})


def success_by_tasks(store: Store, boards: Sequence[str] | None = None, **match: str
                     ) -> dict[str, dict[int, Any]]:
    """{variant: {number of training tasks: success Estimate}} over the policy boards
    (default: all in the store), from the entries whose tags equal ``match`` (e.g. fm=...,
    algo=..., ``extra.budget``=...). Held-out success where a set has a held-out split."""
    from harness.eval.stats import Estimate
    from tasksets.registry import TaskSetError, load_taskset

    out: dict[str, dict[int, Any]] = {}
    for board in boards or [b for b in store.boards() if b.startswith("policy/")]:
        try:
            n = len(load_taskset(board.split("/", 1)[1]).split("train"))
        except TaskSetError:
            continue  # a board of a task set this checkout does not have
        for run in store.entries(board):
            tags, m = run.data.tags, run.data.metrics
            if run.info.status != "FINISHED" or any(tags.get(k) != v for k, v in match.items()):
                continue
            est = Estimate(*names.success_interval(m, names.board_split([m])))
            best = out.setdefault(tags.get("variant", "?"), {}).get(n)
            if best is None or est.point > best.point:  # several entries: the best one
                out[tags.get("variant", "?")][n] = est
    return out
