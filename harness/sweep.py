"""``harness sweep FILE.yaml``: a protocol's grid of runs, trained as one set of Ray Tune
trials over whatever cluster it is pointed at, then evaluated, recorded and gathered into
one results table.

The grid is data: task sets x arms (variants) x training seeds x algorithms x
hyperparameter settings, with a budget, an FM, evaluation seeds, episodes and splits. Each
(task set, algorithm, setting) is one :class:`harness.pipeline.RunPlan`, the plan of what
``harness run`` does for one task set: its LARMs are generated and judged once, and its runs
join every other plan's in one :func:`harness.rl.tuning.train_trials` call, so they spread
over the cluster together. A sweep stopped by any means is resumed by the same command:
Tune restores its experiment, and finished trials are read back, not trained.

Outputs, under ``<storage>/<name>/`` (or ``runs/sweep/<name>/`` where the storage is a
bucket): a ``harness run`` folder per plan (``<taskset>/<fm>/<budget>/<algo>[/<setting>]``)
with its summary and plots, and ``results.json`` / ``results.md``, one row per arm with its
interval over training seeds and one row per trial (where it ran, its env steps, its wall
time), and a plot per task set.
"""

from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import dataclass
from typing import Any, Sequence

from harness.errors import HarnessError
from harness.runs import sweep_folder
from harness.pipeline import (RunPlan, conclude, hp_tag, prepare, _finish,
                              _train_title)

#: A grid file's keys; every axis is a list (a single value is read as a list of one).
AXES = ("tasksets", "variants", "train_seeds", "algos", "hp")
SETTINGS = ("name", "budget", "fm", "steps", "eval_seeds", "episodes", "splits", "crm",
            "models", "embedder", "learner_gpus", "per_task", "checkpoint_every", "description")
SPLITS = ("train", "held-out")
#: A run's start-up (Ray, the env's compile, RLlib's build), added to each trial's estimate.
STARTUP_S = 30.0


class SweepError(HarnessError, ValueError):
    """A grid that cannot run; the message names the file and the key."""


@dataclass(frozen=True)
class Sweep:
    """A grid file, read and checked: one plan per (task set, algorithm, setting)."""

    name: str
    path: str
    plans: tuple[RunPlan, ...]
    out: str  # where the plans' folders and the results go
    storage: str  # where Tune keeps the trials (a folder or a URI)


def _as_list(data: dict, key: str, where: str) -> list:
    value = data.get(key)
    if value is None:
        return [None]  # not given: the budget's
    values = value if isinstance(value, list) else [value]
    if not values:
        raise SweepError(f"{where}: {key} is an empty list; give at least one value or "
                         "leave the key out")
    return values


def read_sweep(path: str, storage: str = "runs", tracking_uri: str | None = None) -> Sweep:
    """The grid in ``path`` as a :class:`Sweep`; anything wrong (an unknown key, task set,
    variant or algorithm, an empty axis, a bad value) is one :class:`SweepError` naming the
    file and the key, before anything runs."""
    import yaml

    from harness import safe_yaml
    from harness.rl.tuning import is_uri

    try:
        with open(path, encoding="utf-8") as f:
            text = f.read(1_000_001)
    except OSError as e:
        raise SweepError(f"{path}: cannot read the grid ({e.strerror or e})") from None
    if len(text) > 1_000_000:
        raise SweepError(f"{path}: larger than 1 MB; a grid is a short YAML mapping")
    try:
        data = safe_yaml.load(text)
    except (yaml.YAMLError, ValueError) as e:
        raise SweepError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: expected a mapping of {', '.join(AXES + SETTINGS)}")
    unknown = sorted(str(k) for k in data if k not in AXES + SETTINGS)
    if unknown:
        raise SweepError(f"{path}: {', '.join(unknown)}: not a key of a sweep (it has "
                         f"{', '.join(AXES + SETTINGS)})")
    name = data.get("name") or os.path.splitext(os.path.basename(path))[0]
    if not isinstance(name, str) or not name or os.sep in name or name in (".", ".."):
        raise SweepError(f"{path}: name {name!r} cannot name a folder")
    if data.get("tasksets") is None:
        raise SweepError(f"{path}: tasksets: give the task sets to train on")
    axes = {key: _as_list(data, key, path) for key in AXES}
    splits = data.get("splits", list(SPLITS))
    splits = splits if isinstance(splits, list) else [splits]
    if not splits or any(s not in SPLITS for s in splits):
        raise SweepError(f"{path}: splits {splits}: use {' and/or '.join(SPLITS)}")
    for key in ("train_seeds", "eval_seeds"):
        seeds = data.get(key)
        if seeds is not None and (not isinstance(seeds, list) or not seeds or not all(
                isinstance(s, int) and not isinstance(s, bool) for s in seeds)):
            raise SweepError(f"{path}: {key} {seeds!r}: give a list of whole numbers")
    episodes = data.get("episodes")
    if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int)
                                 or not 1 <= episodes <= 10_000):
        raise SweepError(f"{path}: episodes {episodes!r}: give a whole number from 1 to "
                         "10,000")
    gpus = data.get("learner_gpus", 0)
    if isinstance(gpus, bool) or not isinstance(gpus, (int, float)) or not 0 <= gpus <= 64:
        raise SweepError(f"{path}: learner_gpus {gpus!r}: give a number of GPUs from 0 to 64")
    for setting in axes["hp"]:
        if setting is not None and not (isinstance(setting, dict) and all(
                isinstance(k, str) for k in setting)):
            raise SweepError(f"{path}: hp: each setting is a mapping of hyperparameters "
                             f"(got {setting!r})")
    remote = is_uri(storage)
    out = os.path.abspath(sweep_folder(name) if remote else os.path.join(storage, name))
    variants = [v for v in axes["variants"] if v is not None] or None
    seeds = data.get("train_seeds")
    plans = []
    for taskset, algo, hp in itertools.product(axes["tasksets"], axes["algos"], axes["hp"]):
        if not isinstance(taskset, str):
            raise SweepError(f"{path}: tasksets: {taskset!r} is not a task set name")
        where = os.path.join(out, os.path.splitext(os.path.basename(taskset))[0],
                             str(data.get("fm", "reference")), str(data.get("budget", "small")))
        if len(axes["algos"]) > 1 and algo is not None:
            where = os.path.join(where, str(algo))
        if hp:
            where = os.path.join(where, hp_tag(hp))
        try:
            plan = RunPlan.make(
                taskset, str(data.get("fm", "reference")), str(data.get("budget", "small")),
                where, tracking_uri, variants, data.get("steps"), algo, data.get("models") or (),
                data.get("crm"), data.get("embedder") or _default_embedder(),
                data.get("per_task", False), seeds, hp or {},
                os.path.join(out, os.path.splitext(os.path.basename(taskset))[0],
                             str(data.get("fm", "reference")), "generation"),
                data.get("eval_seeds"), episodes, tuple(splits), float(gpus),
                data.get("checkpoint_every"))
        except HarnessError as e:
            raise SweepError(f"{path}: {e}") from None
        plans.append(plan)
    return Sweep(name, os.path.abspath(path), tuple(plans), out,
                 f"{storage.rstrip('/')}/{name}" if remote else out)


def _default_embedder() -> str:
    from harness.larm.embeddings import DEFAULT_MODEL

    return DEFAULT_MODEL


# --- planning -----------------------------------------------------------------------------

@dataclass(frozen=True)
class PlannedTrial:
    plan: RunPlan
    cfg: Any  # TrainConfig
    cpus: int
    gpus: float
    hours: float  # alone, on its CPUs


def planned_trials(sweep: Sweep, cpus_total: int, cpus_per_node: int, gpus_per_node: float
                   ) -> list[PlannedTrial]:
    """Every trial with what it asks for and its estimated hours; a trial that fits no node
    is refused by name, before anything runs."""
    from harness.rl.tuning import plan_trials

    trials = []
    cfgs = [(p, c) for p in sweep.plans for c in plan_configs(p)]
    try:
        placed = plan_trials([c for _, c in cfgs], cpus_total, cpus_per_node)
    except HarnessError as e:
        raise SweepError(f"{sweep.path}: {e}") from None
    for (plan, cfg), t in zip(cfgs, placed):
        if t.gpus > gpus_per_node:
            raise SweepError(f"{sweep.path}: {t.label} asks for {t.gpus:g} GPUs; no node "
                             f"has more than {gpus_per_node:g}")
        rate = plan.ts.tasks[0].kind.train_rates.get(cfg.algo, 1_000)
        trials.append(PlannedTrial(plan, cfg, t.cpus, t.gpus,
                                   (cfg.steps / rate + STARTUP_S) / 3600))
    return trials


def plan_configs(plan: RunPlan) -> list:
    """The training runs a plan will make once its LARMs exist (the reference LARMs stand
    in for an FM's, which have the same tasks): for ``--plan`` and the fit check."""
    from harness.pipeline import parse_arm

    parts = [[t.id] for t in plan.ts.split("train")] if plan.per_task else [[]]
    return [c for arm in plan.variants for part in parts
            for c in plan.configs("reference", *parse_arm(arm), part, "", plan.out)]


def estimate_hours(trials: Sequence[PlannedTrial], cpus_total: int) -> float:
    """Wall hours on ``cpus_total`` CPUs: the trials' hours shared by as many at once as
    the CPUs hold, never less than the longest trial."""
    if not trials:
        return 0.0
    at_once = max(1, cpus_total // max(t.cpus for t in trials))
    return max(sum(t.hours for t in trials) / min(at_once, len(trials)),
               max(t.hours for t in trials))


# --- running ------------------------------------------------------------------------------

def run_sweep(sweep: Sweep, console, progress: bool = True, command: str = "") -> dict[str, Any]:
    """Every plan prepared (LARMs generated and judged), every run trained as one set of Tune
    trials, then each plan concluded (evaluated, recorded, plotted); returns the results
    (also ``results.json`` and ``results.md`` in ``sweep.out``)."""
    from harness.provenance import provenance
    from harness.rl.tuning import finished, train_trials

    started = time.perf_counter()
    os.makedirs(sweep.out, exist_ok=True)
    prepared = []
    for plan in sweep.plans:
        console.rule(f"[bold]{plan.ts.name}: {plan.algo}" + (f", {hp_tag(plan.hp)}"
                                                             if plan.hp else ""))
        prepared.append(prepare(plan, console))
    cfgs = [c for p in prepared for c in p.cfgs]
    done_before = sum(finished(c.run_dir, c.steps) for c in cfgs)
    console.rule(f"[bold]{_train_title(cfgs)} as Tune trials")
    if done_before == len(cfgs):
        console.print(f"every trial is done ({len(cfgs)}): nothing to train", highlight=False)
    elif done_before:
        console.print(f"{done_before} of {len(cfgs)} trials are done; training the others",
                      highlight=False)
    t0 = time.perf_counter()
    trained = train_trials(cfgs, sweep.storage, progress=progress) if cfgs else []
    train_s = time.perf_counter() - t0
    results, i = [], 0
    for p in prepared:
        n = len(p.cfgs)
        if p.result.stopped:
            results.append(_finish(p.result, p.timer))
        else:
            results.append(conclude(p, trained[i:i + n], console))
        i += n
    table = _table(sweep, prepared, results, trained)
    table.update(seconds={"train": round(train_s, 1),
                          "total": round(time.perf_counter() - started, 1)},
                 provenance=provenance(), trained_now=len(cfgs) - done_before,
                 command=command,
                 trials_at_once=max((t.get("at_once", 0) for t in trained), default=0))
    table["plots"] = _plots(sweep, table)
    with open(os.path.join(sweep.out, "results.json"), "w", encoding="utf-8") as f:
        json.dump(table, f, indent=1, default=str)
    with open(os.path.join(sweep.out, "results.md"), "w", encoding="utf-8") as f:
        f.write(_markdown(table))
    return table


def _table(sweep: Sweep, prepared, results, trained) -> dict[str, Any]:
    arms, trials, comparisons = [], [], []
    for p, r in zip(prepared, results):
        comparisons += [{"taskset": p.plan.ts.name, "algo": p.plan.algo, "hp": p.plan.hp,
                         "pair": pair, "split": split, **c}
                        for pair, by_split in r.comparisons.items()
                        for split, c in by_split.items()]
        for arm, v in r.variants.items():
            for split, s in v.splits.items():
                arms.append({"taskset": p.plan.ts.name, "algo": p.plan.algo,
                             "hp": p.plan.hp, "arm": arm, "split": split, "entry": v.entry,
                             "success_iqm": s.success, "success_mean_sd": s.success_mean_sd,
                             # the paper's statistic: not an evaluation, labelled apart
                             "training_episodes_success_last_tenth": v.train_success[1],
                             "train_seeds": list(p.plan.seeds)})
    i = 0
    for p in prepared:
        for arm, _, _, _, group_cfgs in p.groups:
            for cfg in group_cfgs:
                t = trained[i]
                i += 1
                trials.append({
                    "taskset": p.plan.ts.name, "algo": cfg.algo, "arm": arm,
                    "seed": cfg.seed, "hp": p.plan.hp, "run_dir": t["run_dir"],
                    "trial": t.get("trial"),
                    "ran_on": t["ran_on"].get("drivers") or [t["ran_on"]["driver"]["ray_node"]],
                    "env_runners_on": t["ran_on"].get("env_runners", []),
                    "env_steps": t["curve"][-1]["env_steps"] if t["curve"] else 0,
                    "iterations": len(t["curve"]),
                    "resumed_from": t.get("resumed_from", []),
                    "wall_s": round(t.get("seconds_total", t["seconds"]), 1)})
    return {"sweep": sweep.name, "grid": sweep.path, "out": sweep.out,
            "storage": sweep.storage,
            "protocol": "evaluated success IQM with a 95% stratified-bootstrap interval "
                        "over training seeds (each seed's policy averaged over its evaluation "
                        "seeds and episodes; an arm of one training seed gets its one "
                        "policy's evaluation interval, labelled so), and P(full > arm) over "
                        "training seeds (harness.eval.stats); mean ± sd over training seeds; "
                        "beside it, the success of the training episodes in the last tenth "
                        "of training (mean over training seeds)",
            "comparisons": comparisons,
            "arms": arms, "trials": trials}


def _plots(sweep: Sweep, table: dict) -> list[str]:
    """Per task set, each arm's success IQM with its interval, one bar per split."""
    from harness.eval.plots import arm_bars

    out = []
    for taskset in dict.fromkeys(a["taskset"] for a in table["arms"]):
        rows = [a for a in table["arms"] if a["taskset"] == taskset]
        out.append(arm_bars(rows, os.path.join(sweep.out, f"{taskset}-success.png"),
                            f"{sweep.name}: {taskset}, success IQM (95% CI)"))
    return out


def _markdown(table: dict) -> str:
    from harness.eval.stats import comparison_text, interval_text, mean_sd_text, over_label

    lines = [f"# Sweep {table['sweep']}", "", f"`{table['command']}`", "",
             f"Grid: `{table['grid']}`; git "
             f"{table['provenance'].get('harness_git_sha')}; {table['protocol']}.", "",
             "| task set | algo | setting | arm | split | evaluated success IQM [95% CI] | "
             "interval over | mean ± sd (train seeds) | "
             "training episodes' success (last tenth) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for a in table["arms"]:
        e, m = a["success_iqm"], a["success_mean_sd"]
        lived = a.get("training_episodes_success_last_tenth")
        lines.append(f"| {a['taskset']} | {a['algo']} | {hp_tag(a['hp']) or '-'} | "
                     f"{a['arm']} | {a['split']} | {interval_text(e)} | "
                     f"{over_label(e.get('over', ''), e.get('runs', 0))} | "
                     + mean_sd_text(m) + " | "
                     + ("-" if lived is None else f"{lived:.3f}") + " |")
    if table.get("comparisons"):
        lines += ["", "| task set | algo | setting | P(X > Y) | split | over training seeds |",
                  "|---|---|---|---|---|---|"]
        for c in table["comparisons"]:
            lines.append(f"| {c['taskset']} | {c['algo']} | {hp_tag(c['hp']) or '-'} | "
                         f"{c['pair']} | {c['split']} | {comparison_text(c)} |")
    lines += ["", "| trial | ran on (Ray nodes) | env steps | iterations | resumed from | "
              "wall s |", "|---|---|---|---|---|---|"]
    for t in table["trials"]:
        resumed = ", ".join(f"{s:,.0f}" for s in t["resumed_from"]) or "-"
        nodes = ", ".join(str(n)[:12] for n in t["ran_on"])
        lines.append(f"| {t['taskset']} {t['algo']}/{t['arm']} seed {t['seed']} | {nodes} | "
                     f"{t['env_steps']:,.0f} | {t['iterations']} | {resumed} | "
                     f"{t['wall_s']:,.0f} |")
    return "\n".join(lines) + "\n"


__all__ = ["AXES", "SETTINGS", "Sweep", "SweepError", "estimate_hours",
           "planned_trials", "read_sweep", "run_sweep"]
