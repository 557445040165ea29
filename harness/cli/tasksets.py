"""``harness tasksets list | show``: the registered task sets and their tasks."""

from __future__ import annotations

import re

import typer
from rich.markup import escape
from rich.table import Table

from .common import app, group, indent, option, out

tasksets_app = group("List and inspect the registered task sets (tasksets/*.yaml).")
app.add_typer(tasksets_app, name="tasksets")


def _first_sentence(text: str) -> str:
    text = " ".join(text.split())
    match = re.search(r"(?<=[.!?])\s+(?=[A-Z(])", text)
    return text[:match.start()] if match else text


def _load_problem(message: str, path: str) -> str:
    """The first clause of a TaskSetError, without the "FILE, task ID: " it starts with."""
    if message.startswith(path):
        message = message[len(path):].partition(": ")[2] or message
    return re.split(r",\s|;\s|\.\s|\s\(", message, maxsplit=1)[0].rstrip(".")


def _declared_family(path: str) -> str:
    """The set's family from its YAML alone (for a set that does not load)."""
    import yaml

    try:
        with open(path) as f:
            data = yaml.safe_load(f)
        return str(data.get("family") or "?") if isinstance(data, dict) else "?"
    except (OSError, yaml.YAMLError):
        return "?"


@tasksets_app.command("list")
def tasksets_list() -> None:
    """Every registered task set: family, train / held-out task counts, description."""
    import os

    from tasksets.registry import HERE, TaskSetError, list_tasksets, load_taskset

    table = Table(title="task sets (harness tasksets show NAME)")
    table.add_column("name", no_wrap=True)
    table.add_column("family", no_wrap=True)
    table.add_column("train", justify="right")
    table.add_column("held-out", justify="right")
    table.add_column("description", overflow="fold")
    for name in list_tasksets():
        try:
            ts = load_taskset(name)
        except TaskSetError as e:  # one broken set is a row, not the end of the list
            path = os.path.join(HERE, f"{name}.yaml")
            table.add_row(escape(name), escape(_declared_family(path)), "-", "-",
                          f"[yellow]{escape(_load_problem(str(e), path))}[/]")
            continue
        families = ", ".join(sorted({t.family for t in ts.tasks}))
        table.add_row(escape(name), escape(families), str(len(ts.split("train"))),
                      str(len(ts.split("held-out"))), escape(_first_sentence(ts.description)))
    out.print(table)
    raise typer.Exit(0)


@tasksets_app.command("show")
def tasksets_show(
    name: str = typer.Argument(..., metavar="NAME", help="A registered task set (see "
                               "`harness tasksets list`) or a YAML file."),
    task: list[str] = option([], "--task"),
    larm: bool | None = typer.Option(None, "--larm/--no-larm", help="Also print the "
                                        "reference LARM and its labeling source (default: on "
                                        "with --task, off otherwise)."),
    limit: int = option(20, "--limit", min=1),
) -> None:
    """A task set's description and its tasks: id, family, env, split and mission."""
    from harness.larm.text import write_larm
    from tasksets.registry import load_taskset

    with_larm = bool(task) if larm is None else larm
    ts = load_taskset(name)
    tasks = [ts.task(t) for t in task] if task else list(ts.tasks)
    out.print(f"[bold]{escape(ts.name)}[/] [dim]({escape(ts.path)})[/]: {len(ts.tasks)} "
              f"task(s), {len(ts.split('train'))} train, {len(ts.split('held-out'))} "
              "held-out", highlight=False)
    if ts.description:
        out.print(escape(ts.description), highlight=False)
    for t in tasks[:limit]:
        out.print()
        out.print(f"[bold cyan]{escape(t.id)}[/]  family: {escape(t.family)}  env: "
                  f"{escape(t.env)}  split: {escape(t.split)}", highlight=False)
        out.print(indent(t.mission), markup=False, highlight=False)
        if with_larm:
            ref = t.reference()
            out.print("  [bold]reference LARM:[/]")
            out.print(indent(write_larm(ref.larm), 4), markup=False, highlight=False)
            out.print("  [bold]labeling source:[/]")
            out.print(indent(ref.labeling_source.rstrip(), 4), markup=False, highlight=False)
    if len(tasks) > limit:
        out.print(f"\n[dim]... {len(tasks) - limit} more task(s) not shown "
                  f"(--limit {len(tasks)} shows all)[/]", highlight=False)
