"""``harness run``: generate -> verify -> train -> zero-shot evaluation -> leaderboards.

One command per task set. The LARMs come from ``fm`` (``reference``, the reference compiler,
by default: the tiny FMs that run on a laptop write nonsense machines, so a default that must
show learning on 2 cores cannot use them; any registered FM, vLLM-served ones included, is one
``--fm`` away). The FM's artifacts are judged against the reference LARMs (the
``larm-correctness/<taskset>`` board); its verified LARMs are trained on, one policy per
variant and seed; each policy is evaluated on the train split and, zero-shot, on the held-out
split; the results go to ``policy/<taskset>``; plots and a summary land in the run folder.
A re-run in the same folder reuses what is finished (artifacts, trained runs, entries).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field, replace
from typing import Any

from harness.envs.product import MODES


@dataclass(frozen=True)
class Budget:
    steps: dict[str, int]  # env steps per family
    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    eval_seeds: tuple[int, ...]
    episodes: int
    algo: dict[str, str]  # per family
    hp: dict[str, dict[str, Any]] = field(default_factory=dict)  # per preset (presets.py)
    samples: tuple[int, int] = (32, 2)  # correctness: random states, solved episodes


# PPO on MiniGrid: the paper's table with a larger step size and more envs. PPO on XLand: the
# ppo-xland preset with 2 epochs, which solved more of xland-10 per env step than 1 epoch
# (evaluated IQM 0.20 at 3M steps against 0.09 at 4M) and than 256 envs (0.16 at 3M; README).
_FAST_HP = {"ppo": {"lr": 3e-4, "num_envs": 16, "rollout_steps": 64},
            "ppo-xland": {"update_epochs": 2}}
BUDGETS = {
    # A few thousand steps: checks that every stage runs and joins up (CI's end-to-end run).
    "smoke": Budget({"xland": 4096, "minigrid": 2048, "metaworld": 600}, ("full",), (0,), (0,),
                    4, {"xland": "ppo", "minigrid": "ppo", "metaworld": "sac"},
                    {"ppo": {"lr": 3e-4, "num_envs": 8, "rollout_steps": 32},
                     "ppo-xland": {"num_envs": 64}}, (8, 1)),
    # The default: fits 15 minutes on a 2-core CPU for xland-10 and shows learning.
    "small": Budget({"xland": 2_300_000, "minigrid": 60_000, "metaworld": 5_000},
                    ("full", "baseline"), (0,), (0, 1, 2), 16,
                    {"xland": "ppo", "minigrid": "ppo", "metaworld": "sac"}, _FAST_HP),
    # The paper's budgets, algorithms and four variants over three seeds: a cluster's job.
    "paper": Budget({"xland": 5_000_000, "minigrid": 10_000_000, "metaworld": 1_000_000},
                    MODES, (0, 1, 2), (0, 1, 2, 3, 4), 32,
                    {"xland": "rainbow", "minigrid": "dqn", "metaworld": "sac"}, {}, (64, 4)),
}


class PipelineError(ValueError):
    pass


def _digest(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _merge(evals: list) -> Any:
    """One EvalResult over several training seeds: rows become (train seed, eval seed)."""
    from harness.eval.rollout import EvalResult

    if len(evals) == 1:
        return evals[0]
    results = []
    for k, ev in enumerate(evals):
        for r in ev.results:
            results.append(replace(r, seed=k * 1000 + r.seed))
    return EvalResult(",".join(e.policy for e in evals), evals[0].taskset, evals[0].split,
                      results)


def run(taskset: str, fm: str = "reference", budget: str = "small", out: str | None = None,
        tracking_uri: str | None = None, variants: tuple[str, ...] | None = None,
        steps: int | None = None, algo: str | None = None, models: tuple[str, ...] = (),
        console=None) -> dict[str, Any]:
    """Run every stage; returns the summary (also written to ``<out>/summary.json``)."""
    import numpy as np
    from rich.console import Console

    from harness.eval import plots
    from harness.eval.correctness import assess, fm_info
    from harness.eval.rollout import evaluate
    from harness.generation.artifacts import ArtifactError, read_artifact
    from harness.generation.runner import generate
    from harness.larm.embeddings import SentenceTransformerEmbedder
    from harness.rl.policy import digest
    from harness.rl.presets import preset_name
    from harness.rl.train import TrainConfig, task_larms, train
    from leaderboards.records import record_correctness, record_policy, success_by_tasks
    from leaderboards.store import Store, board_name, default_uri
    from tasksets.registry import load_taskset

    if budget not in BUDGETS:
        raise PipelineError(f"--budget {budget}: use one of {', '.join(BUDGETS)}")
    b = BUDGETS[budget]
    console = console or Console()
    ts = load_taskset(taskset)
    family = ts.tasks[0].family
    algo = algo or b.algo[family]
    variants = tuple(variants or b.variants)
    bad = [v for v in variants if v not in MODES]
    if bad:
        raise PipelineError(f"--variant {', '.join(bad)}: use {', '.join(MODES)}")
    out = os.path.abspath(out or os.path.join("runs", "run", ts.name, fm, budget))
    os.makedirs(out, exist_ok=True)
    uri = tracking_uri or default_uri()
    store = Store(uri)
    started = time.perf_counter()
    timings: dict[str, float] = {}

    def stage(name: str):
        console.rule(f"[bold]{name}")
        timings[name] = time.perf_counter()

    def done(name: str):
        timings[name] = time.perf_counter() - timings[name]

    # 1-2. generate and verify
    stage("generate + verify")
    gen_out = os.path.join(out, "generation")
    generate(ts, [fm], gen_out, models=list(models), progress=True)
    info = fm_info(gen_out, fm, [t.id for t in ts.tasks])
    statuses = {}
    for t in ts.tasks:
        try:
            statuses[t.id] = read_artifact(gen_out, fm, t.id).status
        except ArtifactError as e:
            console.print(f"[red]{e}[/]", highlight=False)
    verified = [t for t, s in statuses.items() if s == "verified"]
    console.print(f"{len(verified)}/{len(ts.tasks)} LARMs verified", highlight=False)
    done("generate + verify")

    # 3. correctness against the reference
    stage("correctness")
    verdicts = assess(ts, [fm], gen_out, n_random=b.samples[0], solved=b.samples[1])[fm]
    corr_id, corr_new = record_correctness(store, ts, fm, info.family, info.params_b,
                                           verdicts, rename=True)
    new_entries = [corr_id] if corr_new else []  # plots go to these: entries never change
    done("correctness")

    larms = os.path.join(gen_out, fm)
    train_ids = [t.id for t in ts.split("train") if t.id in verified]
    held_ids = [t.id for t in ts.split("held-out") if t.id in verified]
    summary: dict[str, Any] = {
        "taskset": ts.name, "fm": fm, "budget": budget, "algo": algo, "out": out,
        "tracking_uri": uri, "verified": f"{len(verified)}/{len(ts.tasks)}",
        "correctness": {c: sum(bool(getattr(v, c)) for v in verdicts) / len(verdicts)
                        for c in ("parses", "verifies", "structure", "labeling",
                                  "fully_correct")},
        "boards": [board_name("larm-correctness", ts.name)], "variants": {}, "plots": []}
    if not train_ids:
        summary["stopped"] = f"no train task of {ts.name} has a verified LARM from {fm}"
        _write_summary(out, summary, timings, started)
        return summary

    # 4-6. train, evaluate, record
    n_steps = steps or b.steps[family]
    hp = dict(b.hp.get(preset_name(algo, family), {}))
    curves: dict[str, list] = {}
    for variant in variants:
        stage(f"train {algo}/{variant}")
        runs = []
        for seed in b.seeds:
            cfg = TrainConfig(taskset=taskset, larms=larms, algo=algo, variant=variant,
                              steps=n_steps, seed=seed, out=os.path.join(out, "train"),
                              tasks=train_ids, overrides=hp, tracking_uri=uri,
                              checkpoint_every=50)
            cfg = replace(cfg, resume=os.path.isfile(os.path.join(cfg.run_dir, "state.json")))
            runs.append(train(cfg))
        curves[variant] = [r["curve"] for r in runs]
        done(f"train {algo}/{variant}")
        stage(f"evaluate {algo}/{variant}")
        evals = {}
        for split, ids in (("train", train_ids), ("held-out", held_ids)):
            if ids:
                evals[split] = _merge([evaluate(r["policy"], taskset, split, larms,
                                                b.eval_seeds, b.episodes, tasks=ids)
                                       for r in runs])
        ident = _digest(*(digest(r["policy"]) for r in runs))
        rid, created = record_policy(store, ts, f"{fm}/{algo}/{variant}/{budget}", evals,
                               _spec(runs[0]), ident, fm=fm, family=info.family,
                               size_b=info.params_b, rename=True,
                               extra={"budget": budget})
        recorded = store.client.get_run(rid).data
        if created:
            new_entries.append(rid)
        row = {"entry": recorded.tags["entry"], "run_id": rid,
               "train_seconds": sum(r["seconds"] for r in runs)}
        for split, ev in evals.items():
            # The entry's own interval: the bootstrap ran once, when it was recorded.
            m = recorded.metrics
            row[split] = {"success": {k: m[f"{split}.success.{key}"] for k, key in
                                      (("point", "iqm"), ("low", "low"), ("high", "high"))},
                          "return_env": float(np.mean(ev.matrix("return_env"))),
                          "return_rm": float(np.mean(ev.matrix("return_rm"))),
                          "progress": _mean_progress(ev)}
        first, last = _ends(curves[variant], "return_rm")
        row["train_return_rm"] = {"first_tenth": first, "last_tenth": last}
        first, last = _ends(curves[variant], "success")
        row["train_success"] = {"first_tenth": first, "last_tenth": last}
        summary["variants"][variant] = row
        done(f"evaluate {algo}/{variant}")
    summary["boards"].append(board_name("policy", ts.name))

    # 7. plots
    stage("plots")
    plot_dir = os.path.join(out, "plots")
    os.makedirs(plot_dir, exist_ok=True)
    for metric in ("success", "return_rm", "return_env"):
        summary["plots"].append(plots.learning_curves(
            curves, os.path.join(plot_dir, f"learning-{metric}.png"), metric,
            f"{ts.name}, {algo}, LARMs from {fm}"))
    # The paper's bar chart, over every task set this store has run with this FM, algo, budget.
    by_tasks = success_by_tasks(store, fm=fm, algo=algo, **{"extra.budget": budget})
    summary["plots"].append(plots.success_vs_tasks(
        by_tasks, os.path.join(plot_dir, "success-vs-tasks.png"),
        f"{fm}, {algo}, budget {budget}: success against training tasks"))
    triples = task_larms(ts, larms, train_ids) + (task_larms(ts, larms, held_ids, "held-out")
                                                  if held_ids else [])
    summary["plots"].append(plots.embedding_pca(
        [larm for _, larm, _ in triples], SentenceTransformerEmbedder(),
        os.path.join(plot_dir, "instruction-pca.png"), f"{ts.name}: state instructions"))
    for rid in new_entries:
        for path in summary["plots"]:
            store.client.log_artifact(rid, path, "plots")
    done("plots")
    _write_summary(out, summary, timings, started)
    return summary


def _spec(run: dict):
    from harness.rl.policy import read_spec

    return read_spec(run["policy"])


def _mean_progress(ev) -> dict[str, float]:
    """Per task, the mean share of its LARM's states an episode reached."""
    out = {}
    for task in ev.tasks:
        rs = [r for r in ev.results if r.task_id == task]
        out[task] = float(sum(len(e) / len(r.states) for r in rs for e in r.reached)
                          / max(1, sum(len(r.reached) for r in rs)))
    return out


def _ends(curves: list, metric: str) -> tuple[float | None, float | None]:
    """Mean of ``metric`` over the first and the last tenth of the iterations that have it,
    across seeds: a curve that rises has learned something."""
    import numpy as np

    firsts, lasts = [], []
    for c in curves:
        ys = [p[metric] for p in c if metric in p]
        if ys:
            k = max(1, len(ys) // 10)
            firsts.append(np.mean(ys[:k]))
            lasts.append(np.mean(ys[-k:]))
    return (float(np.mean(firsts)) if firsts else None,
            float(np.mean(lasts)) if lasts else None)


def _write_summary(out: str, summary: dict, timings: dict, started: float) -> None:
    summary["seconds"] = {**{k: round(v, 1) for k, v in timings.items()},
                          "total": round(time.perf_counter() - started, 1)}
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=str)


__all__ = ["BUDGETS", "Budget", "PipelineError", "run"]
