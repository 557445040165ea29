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

import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

from harness.envs.product import VARIANTS
from harness.errors import HarnessError
from harness.generation.loop import GenerationConfig
from harness.larm.embeddings import DEFAULT_MODEL, resolve_model_path
from harness.runs import run_folder
from harness.stages import (CHECKPOINT_EVERY, Generated, VariantResult, compare_variants,
                            correctness_stage, evaluate_stage, generate_stage, plots_stage,
                            react_stage, record_stage, run_configs, train_stage, uses_crm,
                            variant_result)


@dataclass(frozen=True)
class Budget:
    """What a budget fixes for every family; its env steps and algorithm per family are the
    family's (``Family.budget_steps``, ``Family.budget_algo``), and what it changes in an
    algorithm's presets the algorithm's (``Algorithm.budget_hp``)."""

    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    eval_seeds: tuple[int, ...]
    episodes: int
    samples: tuple[int, int] = (32, 2)  # correctness: random states, solved episodes
    eval_max_steps: int | None = None  # evaluation's cap on an episode's steps (None: the env's)
    # A DQN / Rainbow policy's evaluation epsilon (0: greedy; None: the epsilon its training
    # ended at, as the field evaluates Q-learners)
    eval_epsilon: float | None = None
    # Counterfactual experience where it applies (DQN / Rainbow, variants with z_u); off in
    # every budget until measured to pay (docs/training.md).
    crm: bool = False
    # Also run the family's exploration baselines (Family.paper_baselines: DQN + ICM, RND
    # and Disagreement on MiniGrid, as the paper compares)
    baselines: bool = False


BUDGETS = {
    # A few thousand steps: checks that every stage runs and joins up (CI's end-to-end run).
    "smoke": Budget(("full",), (0,), (0,), 4, (8, 1),
                    # a Craftax episode may last 10,000 steps; a smoke run needs fewer
                    eval_max_steps=1000),
    # The default: shows learning on xland-10 in 12-17 minutes on a 2-core CPU (docs/run.md).
    "small": Budget(("full", "baseline"), (0,), (0, 1, 2), 16),
    # The paper's budgets, algorithms and four variants over three seeds: a cluster's job.
    "paper": Budget(VARIANTS, (0, 1, 2), (0, 1, 2, 3, 4), 32, (64, 4), baselines=True),
}


def parse_arm(arm: str) -> tuple[str, str | None]:
    """An arm of a run: a variant, optionally with an exploration bonus (``baseline+icm``)."""
    from harness.rl.presets import INTRINSICS

    variant, _, bonus = str(arm).partition("+")
    if variant not in VARIANTS or (bonus and bonus not in INTRINSICS[1:]):
        raise PipelineError(f"--variant {arm}: use a variant ({', '.join(VARIANTS)}), "
                            f"optionally +{'|+'.join(INTRINSICS[1:])} (an exploration bonus)")
    return variant, bonus or None


class PipelineError(HarnessError, ValueError):
    pass


@dataclass
class RunResult:
    """What ``harness run`` did; :meth:`to_json` is ``summary.json``."""

    taskset: str
    fm: str
    budget: str
    algo: str
    out: str
    tracking_uri: str
    verified: str  # "k/n"
    correctness: dict[str, float]  # check -> share of tasks passing it
    boards: list[str]
    variants: dict[str, VariantResult] = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)
    stopped: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    # {"full > baseline": {split: P(X > Y) over training seeds, or a note why there is none}}
    comparisons: dict[str, dict[str, Any]] = field(default_factory=dict)
    steps: int = 0  # env steps each run trained for
    train_seeds: list[int] = field(default_factory=list)
    # harness version, git sha, command, date, host, protocol (harness.provenance)
    provenance: dict[str, str | None] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in ("taskset", "fm", "budget", "algo", "steps",
                                               "train_seeds", "out", "tracking_uri",
                                               "verified", "correctness", "boards",
                                               "provenance")}
        out.update(variants={v: r.to_json() for v, r in self.variants.items()},
                   comparisons=self.comparisons, plots=self.plots)
        if self.stopped:
            out["stopped"] = self.stopped
        out["seconds"] = self.seconds
        return out


    def to_markdown(self) -> str:
        """``results.md``: the summary as tables to paste, with what produced them."""
        from harness.eval.stats import comparison_text, interval_text, mean_sd_text, over_label

        sha = self.provenance.get("harness_git_sha") or "unknown"
        lines = [f"# {self.taskset}: LARMs from {self.fm}, {self.algo}, budget {self.budget}",
                 "", f"{self.steps:,} env steps per run; training seeds "
                 f"{', '.join(map(str, self.train_seeds))}; harness "
                 f"{self.provenance.get('harness_version')} at git {sha}; LARMs "
                 f"{self.verified} verified, fully correct "
                 f"{self.correctness.get('fully_correct', 0):.2f}.", "",
                 "| variant | split | evaluated success IQM [95% CI] | interval over | "
                 "mean ± sd (train seeds) | env return | RM return | LARM states reached |",
                 "|---|---|---|---|---|---|---|---|"]
        for variant, row in self.variants.items():
            for split, r in row.splits.items():
                e, progress = r.success, list(r.progress.values())
                lines.append(f"| {variant} | {split} | {interval_text(e)} | "
                             f"{over_label(e.get('over', ''), e.get('runs', 0))} | "
                             f"{mean_sd_text(r.success_mean_sd)} | {r.return_env:.2f} | "
                             f"{r.return_rm:.2f} | "
                             f"{sum(progress) / len(progress) if progress else 0:.2f} |")
        lines += ["", "Training episodes (the paper's statistic, not an evaluation):", "",
                  "| variant | RM return, first -> last tenth | success, last tenth |",
                  "|---|---|---|"]
        for variant, row in self.variants.items():
            (first, last), lived = row.train_return_rm, row.train_success[1]
            lines.append(f"| {variant} | " + ("no episode ended" if first is None else
                                              f"{first:.3f} -> {last:.3f}") + " | "
                         + ("no episode ended" if lived is None else f"{lived:.3f}") + " |")
        comparisons = [(pair, split, p) for pair, by_split in self.comparisons.items()
                       for split, p in by_split.items()]
        if comparisons:
            lines += ["", "| P(X > Y) over training seeds | split | value |", "|---|---|---|"]
            lines += [f"| {pair} | {split} | {comparison_text(p)} |"
                      for pair, split, p in comparisons]
        return "\n".join(lines) + "\n"


def arms(budget: Budget, family, chosen: Sequence[str] | None = None) -> tuple[str, ...]:
    """The arms a run trains: ``chosen`` (``--variant``), else the budget's variants and, where
    the budget says so, the family's exploration baselines; each checked."""
    out = tuple(chosen or budget.variants + (family.paper_baselines if budget.baselines
                                             else ()))
    for arm in out:
        parse_arm(arm)
    return out




def run(plan: "RunPlan", console=None, address: str | None = None) -> RunResult:
    """Run every stage of a checked plan (:meth:`RunPlan.make`); returns the result (also
    written to ``<plan.out>/summary.json``). Third-party chatter goes to
    ``<plan.out>/third-party.log`` (:mod:`harness.quiet`). ``address``: a Ray cluster that
    every stage runs on (generation actors, RLlib's runners and learner, evaluation tasks);
    default a local Ray."""
    from rich.console import Console

    from harness.quiet import quiet

    if address is not None and not isinstance(address, str):  # from a --config file
        raise PipelineError(f"address = {address!r}: expected a Ray address (text)")
    os.makedirs(plan.out, exist_ok=True)
    console = console or Console()
    with quiet(plan.out):
        if address:
            from harness.cluster import init_ray

            init_ray(address)  # every stage uses the Ray it finds initialised: this one
        prepared = prepare(plan, console)
        if prepared.result.stopped:
            return _finish(prepared.result, prepared.timer)
        with prepared.timer(_train_title(prepared.cfgs), "train"):
            trained = train_stage(prepared.cfgs, plan.out)
        return conclude(prepared, trained, console)


def _is_bool(name: str, value) -> None:
    if value is not None and not isinstance(value, bool):  # from a --config file
        raise PipelineError(f"{name} = {value!r}: expected true or false")


@dataclass(frozen=True)
class RunPlan:
    """What one task set's run is to do, checked whole before any stage writes a file: a bad
    budget, ``steps``, ``algo``, variant, seed or hyperparameter (from the command line, a
    ``--config`` or a sweep's grid) is refused here, not after the LARMs are written.

    ``variants`` are arms: a variant, or a variant with an exploration bonus
    (``baseline+icm``); the ``paper`` budget adds the family's baselines. ``per_task``: one
    policy per train task, each evaluated on its own task (the paper's MiniGrid protocol), one
    board entry per arm. ``embedder``: phi of the instructions (``harness train
    --embedder``). ``seeds``: the training seeds (default the budget's).
    ``generation_config``: how an FM writes the LARMs (rounds, repairs, token caps). ``out``
    defaults to :func:`harness.runs.run_folder`."""

    taskset: str
    ts: Any  # tasksets.registry.TaskSet
    fm: str
    budget: str
    out: str
    tracking_uri: str | None
    variants: tuple[str, ...]
    steps: int
    algo: str
    models: tuple[str, ...]
    crm: bool
    embedder: str
    per_task: bool
    seeds: tuple[int, ...]
    hp: dict[str, Any]  # overrides on top of the budget's (a sweep's hp axis)
    generation: str  # harness generate's --out (a sweep shares one per task set and FM)
    spec: Budget  # the budget, with a sweep's evaluation seeds and episodes where it has them
    splits: tuple[str, ...] = ("train", "held-out")  # evaluated where the set has the tasks
    num_gpus: float = 0  # each run's learner
    checkpoint_every: int = 50  # iterations: what a lost node or a stop costs at most
    generation_config: GenerationConfig = GenerationConfig()  # how an FM writes the LARMs

    @classmethod
    def make(cls, taskset: str, fm: str = "reference", budget: str = "small",
             out: str | None = None, tracking_uri: str | None = None,
             variants: Sequence[str] | None = None, steps: int | None = None,
             algo: str | None = None, models: Sequence[str] = (), crm: bool | None = None,
             embedder: str = DEFAULT_MODEL, per_task: bool = False,
             seeds: Sequence[int] | None = None, hp: dict[str, Any] | None = None,
             generation: str | None = None, eval_seeds: Sequence[int] | None = None,
             episodes: int | None = None, splits: Sequence[str] = ("train", "held-out"),
             num_gpus: float = 0, checkpoint_every: int | None = None,
             generation_config: GenerationConfig | None = None) -> "RunPlan":
        from harness.rl.config import TrainError
        from tasksets.registry import load_taskset

        if budget not in BUDGETS:
            raise PipelineError(f"--budget {budget}: use one of {', '.join(BUDGETS)}")
        _is_bool("crm", crm)
        _is_bool("per_task", per_task)
        resolve_model_path(str(embedder))  # a missing embedder: an error before any stage
        ts = load_taskset(taskset)
        b, family = BUDGETS[budget], ts.tasks[0].kind
        variants = arms(b, family, variants)
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                                  or steps < 1):
            raise PipelineError(f"steps = {steps!r}: give a positive number of env steps")
        algo = algo or family.budget_algo[budget]
        if algo not in family.algos:
            raise PipelineError(f"--algo {algo}: {family.title} trains with "
                                f"{', '.join(family.algos)}")
        seeds = tuple(b.seeds if seeds is None else seeds)
        if not seeds or len(set(seeds)) != len(seeds) or not all(
                isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31
                for s in seeds):
            raise PipelineError(f"--train-seeds {','.join(map(str, seeds)) or '(none)'}: give "
                                "distinct whole numbers from 0 to 2^31-1")
        if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or not
                                             isinstance(checkpoint_every, int)
                                             or checkpoint_every < 1):
            raise PipelineError(f"checkpoint_every = {checkpoint_every!r}: give a whole "
                                "number of iterations, at least 1")
        if eval_seeds is not None:
            b = replace(b, eval_seeds=tuple(eval_seeds))
        if episodes is not None:
            b = replace(b, episodes=episodes)
        out = os.path.abspath(out or run_folder(ts.name, fm, budget))
        plan = cls(taskset, ts, fm, budget, out, tracking_uri, variants,
                   steps or family.budget_steps[budget], algo, tuple(models),
                   b.crm if crm is None else crm, str(embedder), bool(per_task), seeds,
                   dict(hp or {}), generation or os.path.join(out, "generation"), b,
                   tuple(splits), float(num_gpus), checkpoint_every or CHECKPOINT_EVERY,
                   generation_config or GenerationConfig())
        for arm in variants:
            variant, bonus = parse_arm(arm)
            try:
                plan.configs("reference", variant, bonus, [], "", out)
            except TrainError as e:
                raise PipelineError(str(e)) from None
        return plan

    @property
    def overrides(self) -> dict[str, Any]:
        """The budget's hyperparameters for this family's preset, then the plan's own."""
        from harness.rl import algos

        budget = algos.get(self.algo).budget_hp.get(self.budget, {})
        return {**budget.get(self.ts.tasks[0].kind.preset(self.algo), {}), **self.hp}

    def configs(self, larms: str, variant: str, bonus: str | None, tasks: Sequence[str],
                uri: str, where: str) -> list:
        return [replace(c, num_gpus=self.num_gpus, checkpoint_every=self.checkpoint_every)
                for c in run_configs(
            self.taskset, larms, self.algo, variant, self.seeds, self.steps, self.overrides,
            where, tasks, uri, crm=uses_crm(self.crm, self.algo, variant),
            embedder=self.embedder, intrinsic=bonus)]


@dataclass
class Prepared:
    """Stages 1-3 of a run done (LARMs generated, verified, judged) and its training runs
    planned: the runs can be trained together with other task sets' (harness sweep)."""

    plan: RunPlan
    result: RunResult
    timer: Any  # _Timer
    store: Any  # leaderboards.store.Store
    gen: Generated
    larms: str
    train_ids: list[str]
    held_ids: list[str]
    new_entries: list[str]
    groups: list[tuple]  # (arm, entry, learner, tasks, its runs' configs)

    @property
    def cfgs(self) -> list:
        return [c for *_, group_cfgs in self.groups for c in group_cfgs]


def prepare(plan: RunPlan, console) -> Prepared:
    """Generation, verification and correctness (the ``larm-correctness`` board), then every
    training run's config; ``result.stopped`` says why nothing is to be trained."""
    from harness.provenance import invocation, provenance
    from harness.runs import default_uri
    from leaderboards.store import Store, board_name

    ts, fm, budget, b = plan.ts, plan.fm, plan.budget, plan.spec
    algo = plan.algo
    uri = plan.tracking_uri or default_uri()
    store = Store(uri)
    timer = _Timer(console)

    with timer("generate + verify"):
        gen = generate_stage(ts, fm, plan.generation, plan.models, console,
                             plan.generation_config)
        console.print(f"{len(gen.verified)}/{len(ts.tasks)} LARMs verified", highlight=False)
    with timer("correctness"):
        corr = correctness_stage(ts, [fm], gen.folder, samples=b.samples[0],
                                 solved=b.samples[1], store=store, rename=True)
    verdicts = corr.verdicts[fm]
    # plots go to the entries this run made: entries never change
    new_entries = [corr.recorded[fm].run_id] if corr.recorded[fm].created else []
    larms = os.path.join(gen.folder, fm)
    train_ids = [t.id for t in ts.split("train") if t.id in gen.verified]
    held_ids = [t.id for t in ts.split("held-out") if t.id in gen.verified]
    result = RunResult(
        ts.name, fm, budget, algo, plan.out, uri, f"{len(gen.verified)}/{len(ts.tasks)}",
        {c: sum(bool(getattr(v, c)) for v in verdicts) / len(verdicts)
         for c in ("parses", "verifies", "structure", "labeling", "fully_correct")},
        [board_name("larm-correctness", ts.name)], steps=plan.steps,
        train_seeds=list(plan.seeds),
        provenance={**provenance(), **invocation(),
                    "protocol": f"{plan.steps:,} env steps a run, training seeds "
                    f"{', '.join(map(str, plan.seeds))}; each policy evaluated on eval seeds "
                    f"{', '.join(map(str, b.eval_seeds))} x {b.episodes} "
                    "episodes a task"})
    groups = []  # (arm, entry, learner, tasks, its runs' configs)
    if not train_ids:
        result.stopped = f"no train task of {ts.name} has a verified LARM from {fm}"
    # one policy for the whole train split, or (per_task) one per train task on its own
    parts = [[t] for t in train_ids] if plan.per_task else [train_ids] if train_ids else []
    # a sweep's hyperparameter setting names its entries
    tag = "/" + hp_tag(plan.hp) if plan.hp else ""
    for arm in plan.variants:
        variant, bonus = parse_arm(arm)
        counterfactual = uses_crm(plan.crm, algo, variant)
        # the entry names how it learned: dqn, dqn+crm, dqn+icm, ...
        learner = algo + ("+crm" if counterfactual else "") + (f"+{bonus}" if bonus else "")
        entry = f"{fm}/{learner}/{variant}/{budget}" + ("/per-task" if plan.per_task
                                                         else "") + tag
        for part in parts:
            where = os.path.join(plan.out, "per-task", part[0]) if plan.per_task else plan.out
            groups.append((arm, entry, learner, part,
                           plan.configs(larms, variant, bonus, part, uri, where)))
    return Prepared(plan, result, timer, store, gen, larms, train_ids, held_ids, new_entries,
                    groups)


def hp_tag(hp: dict[str, Any]) -> str:
    """A hyperparameter setting as a name part: ``lr=0.0003,num_envs=16``."""
    return ",".join(f"{k}={v}" for k, v in sorted(hp.items()))


def conclude(prepared: Prepared, trained: list[dict], console) -> RunResult:
    """Stages 5-7 for a prepared run whose runs ``trained`` (in ``prepared.cfgs``' order):
    evaluation on the train and held-out splits, the ``policy`` board entries, ReAct where
    the budget has it, plots and ``summary.json``."""
    from harness.rl import algos
    from harness.rl.train import task_larms
    from leaderboards.store import board_name

    p, timer, store, result = prepared.plan, prepared.timer, prepared.store, prepared.result
    ts, fm, budget, algo, b = p.ts, p.fm, p.budget, p.algo, p.spec
    family = ts.tasks[0].kind
    larms, train_ids, held_ids = prepared.larms, prepared.train_ids, prepared.held_ids
    new_entries, models, embedder = prepared.new_entries, p.models, p.embedder
    taskset, per_task, gen = p.taskset, p.per_task, prepared.gen
    runs_in_order = iter(trained)
    curves: dict[str, list] = {}
    by_arm: dict[str, tuple[str, list, list]] = {}  # arm -> (entry, runs, evaluations)
    for arm, entry, learner, group, group_cfgs in prepared.groups:
        group_runs = [next(runs_in_order) for _ in group_cfgs]
        with timer(f"evaluate {learner}/{parse_arm(arm)[0]}" + (f" on {group[0]}" if per_task
                                                                 else "")):
            splits = {"train": group, "held-out": [] if per_task else held_ids}
            part = evaluate_stage(taskset, group_runs, larms, b, {
                split: ids for split, ids in splits.items() if split in p.splits}, embedder,
                b.eval_epsilon if algos.get(algo).q_learner else 0.0)
        _, runs, parts = by_arm.setdefault(arm, (entry, [], []))
        runs += group_runs
        parts.append(part)
    evals_by_arm = {}
    for arm, (entry, runs, parts) in by_arm.items():
        curves[arm] = [r["curve"] for r in runs]
        evals = evals_by_arm[arm] = _joined(parts)
        recorded = record_stage(store, ts, entry, runs, evals, gen.info, budget)
        if recorded.created:
            new_entries.append(recorded.run_id)
        result.variants[arm] = variant_result(recorded, runs, evals)
    result.comparisons = compare_variants(evals_by_arm)
    if b.baselines and family.react_actions and _served(fm, models):
        with timer(f"react/{fm}"):  # the FM itself as the agent, on the same episodes
            splits = {"train": train_ids, "held-out": held_ids}
            evals, _, recorded = react_stage(ts, fm, models, {k: v for k, v in splits.items()
                                                              if v}, larms, b.eval_seeds,
                                             b.episodes, b.eval_max_steps, store)
            result.variants["react"] = variant_result(recorded, [], evals)
    result.boards.append(board_name("policy", ts.name))

    with timer("plots"):
        triples = task_larms(ts, larms, train_ids) + (
            task_larms(ts, larms, held_ids, "held-out") if held_ids else [])
        result.plots = plots_stage(store, ts, fm, algo, budget, curves,
                                   [larm for _, larm, _ in triples], os.path.join(p.out, "plots"),
                                   embedder)
        for rid in new_entries:
            for path in result.plots:
                store.client.log_artifact(rid, path, "plots")
    return _finish(result, timer)


def _train_title(cfgs: Sequence[Any]) -> str:
    """The training stage's name: how many runs (Tune trials)."""
    return f"train {len(cfgs)} run{'s' if len(cfgs) != 1 else ''}"


def _served(fm: str, models: Sequence[str]) -> bool:
    """Whether ``fm`` is a served model (vLLM or an OpenAI-compatible server): the paper's
    ReAct baseline needs one; the embedded laptop models take minutes an episode."""
    from llm_serving.registry import get_model

    return get_model(fm, models).backend in ("vllm", "openai")


def _joined(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One {split: EvalResult} from several groups' (per-task policies: each on its tasks)."""
    from harness.eval.rollout import EvalResult

    if len(parts) == 1:
        return parts[0]
    out = {}
    for split in dict.fromkeys(s for part in parts for s in part):
        evs = [part[split] for part in parts if split in part]
        out[split] = EvalResult(",".join(e.policy for e in evs), evs[0].taskset, split,
                                [r for e in evs for r in e.results])
    return out


class _Timer:
    """``with timer(stage):`` prints the stage's rule and keeps its wall time."""

    def __init__(self, console):
        self.console, self.started, self.seconds = console, time.perf_counter(), {}

    @contextmanager
    def __call__(self, name: str, key: str | None = None):
        """``key``: the name ``seconds`` keeps the time under (default ``name``)."""
        self.console.rule(f"[bold]{name}")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[key or name] = time.perf_counter() - t0


def _finish(result: RunResult, timer: _Timer) -> RunResult:
    result.seconds = {**{k: round(v, 1) for k, v in timer.seconds.items()},
                      "total": round(time.perf_counter() - timer.started, 1)}
    with open(os.path.join(result.out, "summary.json"), "w") as f:
        json.dump(result.to_json(), f, indent=1, default=str)
    with open(os.path.join(result.out, "results.md"), "w") as f:
        f.write(result.to_markdown())
    return result


__all__ = ["BUDGETS", "Budget", "PipelineError", "RunPlan", "RunResult", "run"]
