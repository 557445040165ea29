"""``harness evaluate | correctness | submit``: roll policies out, judge LARMs against the
reference, and put a policy on the board."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from harness.runs import GENERATION_FOLDER

from .common import (UsageError, app, epsilon_option, eval_table, iqm_line, option, write_json,
                     logs_under_runs, out, seeds)


@app.command("evaluate")
@logs_under_runs
def evaluate_cmd(
    policy: Optional[Path] = typer.Argument(None, metavar="POLICY", help="A policy folder "
                                            "(`<run>/policy` from `harness train`) or a "
                                            "training run folder."),
    taskset: Optional[str] = option(None, "--taskset"),
    split: Optional[str] = typer.Option(None, "--split", help="train | held-out (zero-shot) | "
                                        "all (default: held-out where the task set has it, "
                                        "else train)."),
    larms: Optional[str] = option(None, "--larms"),
    seeds_: str = option("0,1,2", "--seeds"),
    episodes: int = option(10, "--episodes", min=1),
    task: List[str] = option([], "--task"),
    address: Optional[str] = option(None, "--address"),
    as_json: Optional[Path] = option(None, "--json"),
    embedder: Optional[str] = option(None, "--embedder"),
    agent: str = typer.Option("policy", "--agent", help="policy (a trained policy folder) | "
                              "react (an FM acting from a text view: --fm, no policy)"),
    fm: Optional[str] = typer.Option(None, "--fm", help="The model of --agent react."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", min=1,
                                            help="Cut every episode at this many steps."),
    epsilon: Optional[float] = option(None, "--epsilon", min=0.0, max=1.0),
    greedy: bool = option(False, "--greedy"),
    models: List[str] = option([], "--models"),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
    record: bool = option(True, "--record/--no-record"),
) -> None:
    """Roll a policy out on a split (held-out = zero-shot), one Ray task per task and seed:
    success, return, length and LARM progress, with the IQM of success and its 95% CI.
    The task set and LARMs default to the policy's (an FM's LARMs are found beside its run;
    where they are not, the set's reference LARMs, with a note). `--agent react --fm F`
    evaluates the FM itself as the agent, on the same episodes."""
    from harness.eval.rollout import evaluate

    if agent == "react":
        if policy is not None or fm is None or taskset is None:
            raise UsageError("--agent react takes --fm and --taskset, and no policy folder")
        if epsilon is not None or greedy:
            raise UsageError("--epsilon and --greedy are a DQN / Rainbow policy's; --agent "
                             "react acts as its FM answers")
        ev = _react(fm, taskset, split, larms or "reference", seeds(seeds_), episodes, task,
                    max_steps, models, tracking_uri, record)
    elif agent != "policy":
        raise UsageError(f"--agent {agent}: use policy or react")
    elif policy is None:
        raise UsageError("give a policy folder (or --agent react --fm F)")
    else:
        folder = policy / "policy" if (policy / "policy").is_dir() else policy
        ev = evaluate(str(folder), taskset, split, larms, seeds(seeds_), episodes, task,
                      max_steps=max_steps, address=address, embedder_model=embedder,
                      epsilon=epsilon_option(epsilon, greedy),
                      on_note=lambda text: out.print(f"note: {escape(text)}", highlight=False))
    out.print(eval_table(ev))
    out.print(iqm_line(ev), highlight=False)
    write_json(as_json, ev.to_json())


def _react(fm, taskset, split, larms, seeds_list, episodes, task, max_steps, models,
           tracking_uri, record):
    from harness.stages import react_stage
    from leaderboards.store import Store
    from llm_serving.base import FMError
    from llm_serving.registry import get_model
    from tasksets.registry import load_taskset

    ts = load_taskset(taskset)
    if record:
        try:
            get_model(fm, models)  # a name that is no model: the option's error, first
        except FMError as e:
            raise UsageError(f"--fm {fm}: {e}") from None
    evals, stats, rec = react_stage(ts, fm, models, {split: task}, larms, seeds_list, episodes,
                                    max_steps, Store(tracking_uri) if record else None)
    cost = stats.summary()
    out.print(f"react/{escape(fm)}: {cost['tokens_per_episode']:,.0f} tokens and "
              f"{cost['seconds_per_episode']:.1f} s per episode "
              f"({cost['seconds_per_step']:.2f} s a step); "
              f"{cost['invalid_answers']:.0f} answers without a legal action", highlight=False)
    if rec is not None:
        out.print(f"{'recorded' if rec.created else 'already on the board:'} "
                  f"{escape(rec.entry)} on policy/{escape(ts.name)} (run {rec.run_id})",
                  highlight=False)
    return next(iter(evals.values()))


@app.command("correctness")
@logs_under_runs
def correctness_cmd(
    taskset: str = option(..., "--taskset"),
    fm: List[str] = typer.Option(..., "--fm", help="FM names (folders under --artifacts); "
                                 "`paper`: the paper's printed machines, which GPT-4o wrote, "
                                 "on the tasks it prints one for."),
    artifacts: Path = typer.Option(Path(GENERATION_FOLDER), "--artifacts",
                                   help="`harness generate`'s --out."),
    task: List[str] = option([], "--task"),
    judge: Optional[str] = typer.Option(None, "--judge", help="A registered FM of another "
                                        "family: the LLM-as-judge, compared by Cohen's kappa."),
    samples: int = option(48, "--samples", min=1),
    solved: int = typer.Option(3, "--solved", min=0, help="Solved episodes per task."),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
    record: bool = option(True, "--record/--no-record"),
    as_json: Optional[Path] = option(None, "--json"),
    models: List[str] = option([], "--models"),
) -> None:
    """LARM correctness per FM against the reference LARMs: parses, verifies, structure
    (product construction, with a counterexample), labeling (on rollout states), fully
    correct; optionally the LLM judge and its agreement with these verdicts."""
    from harness.eval.correctness import PAPER_FM
    from harness.stages import correctness_stage
    from leaderboards.store import Store
    from tasksets.registry import load_taskset

    ts = load_taskset(taskset)
    if set(fm) - {PAPER_FM} and not artifacts.is_dir():
        raise UsageError(f"--artifacts {artifacts}: no such folder")
    corr = correctness_stage(ts, fm, str(artifacts), task, samples, solved, judge, models,
                             Store(tracking_uri) if record else None)
    table = Table(title=f"LARM correctness on {ts.name}")
    for c in ("fm", "family", "tasks", "parses", "verifies", "structure", "labeling",
              "fully correct [95% CI]", "judge kappa (fully correct)"):
        table.add_column(c)
    for name in fm:
        r = corr.rates(name)
        kappa = (corr.agreement[name] or {}).get("fully_correct", {}).get("kappa")
        table.add_row(escape(name), escape(corr.infos[name].family),
                      str(len(corr.verdicts[name])),
                      *(f"{r[c]['rate']:.2f}" for c in ("parses", "verifies", "structure",
                                                         "labeling")),
                      f"{r['fully_correct']['rate']:.2f} [{r['fully_correct']['low']:.2f}, "
                      f"{r['fully_correct']['high']:.2f}]",
                      "-" if kappa is None else f"{kappa:.2f}")
    out.print(table)
    for name in fm:
        for v in corr.verdicts[name]:
            if not v.fully_correct:
                first = next(iter(v.reasons.items()), ("?", ""))
                out.print(f"{escape(name)}/{escape(v.task_id)}: {first[0]}: "
                          f"{escape(first[1])}", highlight=False)
    write_json(as_json, {n: [v.to_json() for v in vs] for n, vs in corr.verdicts.items()})


@app.command("submit")
@logs_under_runs
def submit_cmd(
    checkpoint: Path = typer.Argument(..., metavar="POLICY", help="A policy folder: "
                                      "policy.json and weights.safetensors (or weights.pt, "
                                      "tensors only)."),
    taskset: str = option(..., "--taskset"),
    name: str = typer.Option(..., "--name", help="The entry's name on `policy/<taskset>`."),
    larms: str = option("reference", "--larms"),
    seeds_: str = option("0,1,2", "--seeds"),
    episodes: int = option(10, "--episodes", min=1),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
    embedder: Optional[str] = option(None, "--embedder"),
    epsilon: Optional[float] = option(None, "--epsilon", min=0.0, max=1.0),
    greedy: bool = option(False, "--greedy"),
) -> None:
    """Evaluate a policy with the harness and record it on `policy/<taskset>`. Weights are
    read without running code; an entry is never overwritten; the same checkpoint twice is
    one entry."""
    from harness.stages import submit_stage

    from tasksets.registry import load_taskset

    board = f"policy/{escape(load_taskset(taskset).name)}"  # a YAML path names its set
    rec, evals = submit_stage(str(checkpoint), taskset, name, tracking_uri, larms,
                              seeds(seeds_), episodes, embedder=embedder,
                              epsilon=epsilon_option(epsilon, greedy))
    if not rec.created:
        out.print(f"already on {board} as {escape(repr(rec.entry))} (the same "
                  f"policy digest; run {rec.run_id}); nothing added", highlight=False)
        return
    for ev in evals.values():
        out.print(eval_table(ev))
        out.print(iqm_line(ev), highlight=False)
    out.print(f"recorded {escape(repr(name))} on {board}: run {rec.run_id}",
              highlight=False)
