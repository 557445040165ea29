"""``harness sweep``: a protocol's grid of runs as Ray Tune trials (harness.sweep), its plan,
and its results table."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape
from rich.table import Table

from .common import app, option, out


@app.command("sweep")
def sweep_cmd(
    grid: Path = typer.Argument(..., metavar="GRID", help="A sweep's YAML grid (sweeps/*.yaml)."),
    plan: bool = typer.Option(False, "--plan", help="Print every trial with the resources "
                              "it asks for and the hours it should take; run nothing."),
    storage: str = typer.Option("runs", "--storage", help="Where the trials and their "
                                "checkpoints are kept: a folder every node reaches, or an "
                                "s3:// or gs:// URI."),
    address: Optional[str] = option(None, "--address"),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
) -> None:
    """Train, evaluate and record every run of a grid, spread over the cluster; the same
    command again resumes a stopped sweep and trains nothing that finished."""
    from rich.console import Console

    from harness.cluster import init_ray
    from harness.quiet import quiet
    from harness.sweep import estimate_hours, planned_trials, read_sweep, run_sweep

    sweep = read_sweep(str(grid), storage, tracking_uri)
    with quiet(sweep.out):
        init_ray(address)
        cpus, per_node, gpus = _cluster()
        trials = planned_trials(sweep, cpus, per_node, gpus)  # a trial that fits no node: exit 2
        if plan:
            _print_plan(sweep, trials, cpus, estimate_hours(trials, cpus))
            return
        command = " ".join(["harness", "sweep", str(grid), "--storage", storage]
                           + (["--address", address] if address else []))
        table = run_sweep(sweep, Console(soft_wrap=True, emoji=False), command=command)
    _print_results(table)


def _cluster() -> tuple[int, int, float]:
    """(CPUs, CPUs of the largest node, GPUs of the largest node) of the connected Ray."""
    import ray

    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    cpus = [int(r.get("CPU", 0)) for r in nodes]
    return sum(cpus), max(cpus, default=0), max((r.get("GPU", 0.0) for r in nodes), default=0)


def _print_plan(sweep, trials, cpus: int, hours: float) -> None:
    table = Table(title=f"sweep {sweep.name}: {len(trials)} trials")
    for c in ("task set", "algo", "variant", "seed", "setting", "env steps", "CPUs", "GPUs",
              "hours alone"):
        table.add_column(c)
    for t in trials:
        from harness.pipeline import hp_tag

        table.add_row(t.plan.ts.name, t.cfg.algo, t.cfg.variant, str(t.cfg.seed),
                      hp_tag(t.plan.hp) or "-", f"{t.cfg.steps:,}", str(t.cpus),
                      f"{t.gpus:g}", f"{t.hours:.2f}")
    out.print(table)
    out.print(f"about {hours:.1f} h on this cluster's {cpus} CPUs (from the measured env "
              "steps/s per family and algorithm in docs/facts.md); storage "
              f"{escape(sweep.storage)}; nothing was run", highlight=False)


def _print_results(t: dict) -> None:
    from harness.eval.stats import comparison_text, interval_text, mean_sd_text, over_label

    out.rule("[bold]results")
    table = Table(title=f"sweep {t['sweep']}")
    for c in ("task set", "algo", "arm", "split", "success IQM [95% CI]", "interval over",
              "mean ± sd (train seeds)"):
        table.add_column(c)
    for a in t["arms"]:
        e, m = a["success_iqm"], a["success_mean_sd"]
        table.add_row(a["taskset"], a["algo"], a["arm"], a["split"],
                      interval_text(e), over_label(e.get("over", ""), e.get("runs", 0)),
                      mean_sd_text(m))
    out.print(table)
    for c in t.get("comparisons", []):
        said = comparison_text(c) + ("" if "note" in c else " over training seeds")
        out.print(f"{c['taskset']} {c['algo']}: P({c['pair']}) on {c['split']}: "
                  f"{escape(said)}", highlight=False)
    nodes = sorted({n for tr in t["trials"] for n in tr["ran_on"] if n})
    out.print(f"{len(t['trials'])} trials ({t['trained_now']} trained now) on "
              f"{len(nodes)} Ray node{'s' if len(nodes) != 1 else ''}; training "
              f"{t['seconds']['train']:.0f} s, total {t['seconds']['total']:.0f} s",
              highlight=False)
    out.print(f"results: {escape(t['out'])}/results.json, results.md", highlight=False)
    for p in t["plots"]:
        out.print(f"plot: {escape(p)}", highlight=False)
