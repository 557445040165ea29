"""``harness run``: every stage in one command (harness.pipeline), and its summary table."""

from __future__ import annotations

import time
from pathlib import Path
from typing import List, Optional

import typer
from rich import box
from rich.markup import escape
from rich.table import Table

from harness.generation.loop import GenerationConfig

from .common import STARTED, app, option, out, seeds, with_config

_GENERATION = GenerationConfig()


@app.command("run")
def run_cmd(
    ctx: typer.Context,
    taskset: Optional[str] = option(None, "--taskset"),
    fm: str = typer.Option("reference", "--fm", help="Who writes the LARMs: 'reference' (the "
                           "reference compiler) or a registered FM (harness fms list)."),
    budget: str = typer.Option("small", "--budget", help="smoke | small | paper"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Where the run writes "
                                           "(default: under runs/run, a folder per task set, "
                                           "FM and budget)."),
    variant: List[str] = typer.Option([], "--variant", help="Override the budget's variants "
                                      "(arms: a variant, or one with a bonus: baseline+icm)."),
    per_task: bool = typer.Option(False, "--per-task", help="One policy per train task, each "
                                  "evaluated on its own task (the paper's MiniGrid protocol)."),
    steps: Optional[int] = option(None, "--steps", min=1),
    train_seeds: Optional[str] = typer.Option(None, "--train-seeds", help="Training seeds, "
                                              "comma-separated (default: the budget's); a "
                                              "method's result needs several."),
    algo: Optional[str] = option(None, "--algo"),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
    models: List[str] = option([], "--models"),
    crm: Optional[bool] = option(None, "--crm/--no-crm"),
    address: Optional[str] = option(None, "--address"),
    embedder: Optional[str] = option(None, "--embedder"),
    rounds: int = option(_GENERATION.rounds, "--rounds", min=1),
    repairs: int = option(_GENERATION.repairs, "--repairs", min=0),
    max_tokens: Optional[int] = option(None, "--max-tokens", min=16),
    config: Optional[Path] = typer.Option(None, "--config", help="A YAML mapping of these "
                                          "options (taskset, fm, budget, out_dir, variant, "
                                          "steps, algo, tracking_uri, models, crm, address, "
                                          "embedder, per_task, train_seeds, rounds, repairs, "
                                          "max_tokens); the command line's own options win."),
) -> None:
    """generate -> verify -> LARM correctness -> train -> zero-shot evaluation -> leaderboards,
    plots and results.md, in one command. What an option leaves out (steps, training seeds,
    variants, algorithm, CRM) is the budget's."""
    from harness.larm.embeddings import DEFAULT_MODEL
    from harness.pipeline import PipelineError, RunPlan, run

    opts = with_config(ctx, config, {
        "taskset": taskset, "fm": fm, "budget": budget, "out_dir": out_dir, "variant": variant,
        "steps": steps, "algo": algo, "tracking_uri": tracking_uri, "models": models,
        "crm": crm, "address": address, "embedder": embedder, "per_task": per_task,
        "train_seeds": train_seeds, "rounds": rounds, "repairs": repairs,
        "max_tokens": max_tokens},
        "harness run")
    if not opts["taskset"]:
        raise PipelineError("--taskset: give a task set (here or in --config)")
    plan = RunPlan.make(
        str(opts["taskset"]), str(opts["fm"]), str(opts["budget"]),
        out=str(opts["out_dir"]) if opts["out_dir"] else None,
        tracking_uri=opts["tracking_uri"], variants=tuple(opts["variant"]) or None,
        steps=opts["steps"], algo=opts["algo"], models=tuple(opts["models"]), crm=opts["crm"],
        embedder=opts["embedder"] or DEFAULT_MODEL, per_task=opts["per_task"],
        seeds=None if opts["train_seeds"] is None else
        seeds(str(opts["train_seeds"]), "--train-seeds"),
        generation_config=GenerationConfig(rounds=opts["rounds"], repairs=opts["repairs"]
                                           ).capped(opts["max_tokens"]))
    result = run(plan, console=out, address=opts["address"])
    print_summary(result)


def print_summary(s) -> None:
    """The run's table: per variant and split, the evaluated success IQM with its interval,
    returns, the LARM states reached, the training RM return's rise and the training
    episodes' success at the end (the paper's statistic, labelled apart)."""
    from harness.eval.stats import (EVALUATION, ONE_POLICY, comparison_text, interval_text,
                                    over_label)

    out.rule("[bold]summary")
    rows = [(variant, split, row.splits[split]) for variant, row in s.variants.items()
            for split in ("train", "held-out") if split in row.splits]
    overs = {over_label(r.success.get("over", ""), r.success.get("runs", 0))
             for _, _, r in rows}
    spread = any(r.success_mean_sd and r.success_mean_sd["n"] > 1 for _, _, r in rows)
    # Fits 80 columns: the interval never wraps; what every row shares (the runs an interval
    # is over, a mean ± sd of one seed) is said once under the table instead of per row.
    table = Table(title=f"{s.taskset}: LARMs from {s.fm}, {s.algo}, budget {s.budget}",
                  box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True)
    table.add_column("variant", no_wrap=True)
    table.add_column("split", no_wrap=True)
    table.add_column("success IQM [95% CI]", no_wrap=True)
    if len(overs) > 1:
        table.add_column("interval over")
    if spread:
        table.add_column("mean ± sd", no_wrap=True)
    for c in ("env return", "RM return", "LARM states"):
        table.add_column(c, justify="right", min_width=6)  # the header wraps, not the value
    for variant, split, r in rows:
        e, m = r.success, r.success_mean_sd
        cells = [variant, split, interval_text(e)]
        if len(overs) > 1:
            cells.append(over_label(e.get("over", ""), e.get("runs", 0)))
        if spread:
            cells.append(f"{m['mean']:.3f} ± {m['sd']:.3f}" if m else "-")
        cells += [f"{r.return_env:.2f}", f"{r.return_rm:.2f}",
                  f"{sum(p := list(r.progress.values())) / len(p):.2f}"]
        table.add_row(*cells)
    out.print(table)
    if len(overs) == 1:
        out.print(f"intervals over: {overs.pop()}", highlight=False)
    training = Table(title="training episodes (the paper's statistic, not an evaluation)",
                     box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True)
    for c in ("variant", "RM return, first -> last tenth", "success, last tenth"):
        training.add_column(c, no_wrap=c != "variant")
    for variant, row in s.variants.items():
        first, last = row.train_return_rm
        lived = row.train_success[1]
        training.add_row(variant, "no episode ended" if first is None else
                         f"{first:.3f} -> {last:.3f}",
                         "no episode ended" if lived is None else f"{lived:.3f}")
    out.print(training)
    for pair, by_split in s.comparisons.items():  # methods compared over training seeds
        for split, p in by_split.items():
            if "point" in p:
                out.print(f"P({pair}) on {split}: {comparison_text(p)} over training seeds",
                          highlight=False)
    if any(r.success.get("over") == EVALUATION for row in s.variants.values()
           for r in row.splits.values()):
        out.print(f"[yellow]{ONE_POLICY}[/]", highlight=False)
    c = s.correctness
    out.print(f"LARMs: {s.verified} verified; fully correct {c['fully_correct']:.2f} "
              f"(structure {c['structure']:.2f}, labeling {c['labeling']:.2f})",
              highlight=False)
    if s.stopped:
        out.print(f"[yellow]stopped: {escape(s.stopped)}[/]", highlight=False)
    out.print(f"run folder: {escape(s.out)} (summary.json, results.md, generation/, train/, "
              "plots/)",
              highlight=False)
    for p in s.plots:
        out.print(f"plot: {escape(p)}", highlight=False)
    out.print("boards: " + ", ".join(s.boards) + "  (harness leaderboard show BOARD)",
              highlight=False)
    out.print(f"MLflow UI: mlflow ui --backend-store-uri {s.tracking_uri}", highlight=False)
    out.print(f"wall time: {s.seconds['total']:.0f} s of stages, "
              f"{time.perf_counter() - STARTED:.0f} s since the command started "
              "(imports, Ray's start)", highlight=False)
