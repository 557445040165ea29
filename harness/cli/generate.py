"""``harness fms list`` and ``harness generate``: the FM registry, and LARMs written by FMs."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from harness.generation.loop import GenerationConfig
from harness.runs import GENERATION_FOLDER

from .common import STYLE, UsageError, app, err, group, indent, option, out, with_config

fms_app = group("The foundation-model registry (llm_serving/models.yaml and yours).")
app.add_typer(fms_app, name="fms")
_DEFAULT = GenerationConfig()


@fms_app.command("list")
def fms_list(
    models: List[str] = option([], "--models"),
) -> None:
    """Every registered FM: backend, family, size, where its weights or server are."""
    from llm_serving.registry import load_registry

    registry = load_registry([str(m) for m in models])
    from rich import box

    table = Table(box=box.SIMPLE_HEAD)
    # under each name its weights' path or its server's URL, whole, folded, never cut
    table.add_column("name\n[dim]model / server[/]", overflow="fold")
    for heading in ("backend", "family", "B params", "GPUs x TP"):
        table.add_column(heading, no_wrap=True)
    for spec in registry.values():
        where = spec.base_url or spec.model or "-"
        table.add_row(f"{escape(spec.name)}\n[dim]{escape(where)}[/]", spec.backend,
                      escape(spec.family), f"{spec.params_b:g}",
                      f"{spec.num_gpus:g} x {spec.tensor_parallel_size}"
                      if spec.backend == "vllm" else "-")
    out.print(table)


def _human_critic(review) -> str:
    """--human: show the task's history and the candidate, read one line of feedback."""
    out.rule(f"[bold]{escape(review.task_id)}[/]: {review.phase}, round {review.round}")
    for record in review.history:
        kind = record["kind"]
        if kind == "answer":
            out.print(f"[dim]{record['phase']} r{record['round']} answer "
                      f"({record.get('completion_tokens', 0)} tokens)[/]", highlight=False)
        elif kind == "diagnostics" and record["items"]:
            for item in record["items"][:6]:
                out.print(f"  [{STYLE.get(item['severity'], '')}]{escape(item['message'])}"
                          f" [{escape(item['code'])}][/]", highlight=False)
        elif kind in ("verdict", "human"):
            out.print(f"[dim]{record['phase']} r{record['round']} {kind}: "
                      f"{escape(str(record.get('text', record.get('approved'))))}[/]",
                      highlight=False)
    out.print("[bold]candidate:[/]")
    out.print(indent(review.candidate.strip()), markup=False, highlight=False)
    try:
        answer = input("feedback for the generator (empty = NO CHANGES NEEDED): ")
    except EOFError:
        answer = ""
    return answer.strip() or "NO CHANGES NEEDED"


@app.command("generate")
def generate_cmd(
    ctx: typer.Context,
    taskset: Optional[str] = option(None, "--taskset"),
    fm: List[str] = typer.Option([], "--fm", help="An FM of the registry (`harness fms "
                                 "list`); repeat for several; 'reference' = the reference "
                                 "compiler (required, here or in --config)."),
    rounds: int = option(_DEFAULT.rounds, "--rounds", min=1),
    repairs: int = option(_DEFAULT.repairs, "--repairs", min=0),
    out_dir: Path = typer.Option(Path(GENERATION_FOLDER), "--out", help="Artifact folder."),
    human: bool = typer.Option(False, "--human", help="Take the critic's place at this "
                               "terminal (runs in this process)."),
    split: Optional[str] = typer.Option(None, "--split", help="Only this split "
                                        "(train / held-out)."),
    task: List[str] = option([], "--task"),
    limit: Optional[int] = option(None, "--limit", min=1),
    workers: int = typer.Option(1, "--workers", min=0, help="Ray actors (model replicas); 0 = "
                                "in this process."),
    batch: int = typer.Option(4, "--batch", min=1, help="Tasks an actor runs in lockstep "
                              "(their requests reach the backend as one batch)."),
    address: Optional[str] = option(None, "--address"),
    seed: int = typer.Option(_DEFAULT.seed, "--seed", min=0, max=2**32 - 1,
                             help="The sampling seed of the FM and the probes."),
    temperature: float = typer.Option(_DEFAULT.temperature, "--temperature", min=0.0,
                                      max=10.0, help="Sampling temperature."),
    no_grammar: bool = typer.Option(not _DEFAULT.constrain, "--no-grammar",
                                    help="Do not constrain decoding."),
    max_tokens: Optional[int] = option(None, "--max-tokens", min=16),
    models: List[str] = option([], "--models"),
    config: Optional[Path] = typer.Option(None, "--config", help="A YAML mapping of these "
                                          "options (their names with _, e.g. out_dir, "
                                          "max_tokens); the command line's own options win."),
) -> None:
    """Write LARMs (machine, labeling functions, instructions) for a task set's tasks with one
    or more FMs; finished tasks are skipped, so re-running resumes."""
    from harness.generation.runner import generate
    from tasksets.registry import load_taskset

    o = with_config(ctx, config, dict(
        taskset=taskset, fm=fm, rounds=rounds, repairs=repairs, out_dir=out_dir, human=human,
        split=split, task=task, limit=limit, workers=workers, batch=batch, address=address,
        seed=seed, temperature=temperature, no_grammar=no_grammar, max_tokens=max_tokens,
        models=models), "harness generate")
    if not o["taskset"] or not o["fm"]:
        raise UsageError("--taskset and --fm: give a task set and at least one FM (here or "
                         "in --config)")
    out_dir = Path(o["out_dir"])
    cfg = GenerationConfig(rounds=o["rounds"], repairs=o["repairs"], seed=o["seed"],
                           temperature=o["temperature"], constrain=not o["no_grammar"]
                           ).capped(o["max_tokens"])
    ts = load_taskset(o["taskset"])
    tasks = list(ts.split(o["split"]) if o["split"] else ts.tasks)
    if o["task"]:
        tasks = [ts.task(t) for t in o["task"]]
    tasks = tasks[:o["limit"]]
    summaries = generate(ts, o["fm"], str(out_dir), cfg, workers=o["workers"],
                         address=o["address"], batch_size=o["batch"],
                         human=_human_critic if o["human"] else None, tasks=tasks,
                         models=[str(m) for m in o["models"]])
    table = Table("FM", "written", "skipped", "verified", "invalid", "no LARM", "lost",
                  "retried", "FM s", "harness s", "wall s")
    for s in summaries:
        table.add_row(escape(s.fm), str(len(s.written)), str(len(s.skipped)),
                      str(s.statuses["verified"]), str(s.statuses["invalid"]),
                      str(s.statuses["no-larm"]), str(len(s.failed)), str(s.retried),
                      f"{s.fm_seconds:.1f}",
                      f"{s.harness_seconds:.1f}", f"{s.wall_seconds:.1f}")
    out.print(table)
    out.print(f"artifacts: {escape(str(out_dir))}", highlight=False)
    for s in summaries:
        for task_id, why in s.failed.items():
            err.print(f"[red]{escape(s.fm)}/{escape(task_id)}: not written: {escape(why)}[/]",
                      highlight=False)
    raise typer.Exit(1 if any(s.failed for s in summaries) else 0)
