"""``harness leaderboard show | list | chart``: the MLflow boards, read-only."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape

from leaderboards.store import FORMATS

from .common import UsageError, app, group, logs_under_runs, option, out

leaderboard_app = group("The MLflow leaderboards: `larm-correctness/<taskset>`, "
                        "`policy/<taskset>`.")
app.add_typer(leaderboard_app, name="leaderboard")


@leaderboard_app.command("show")
@logs_under_runs
def leaderboard_show(
    board: str = typer.Argument(..., metavar="BOARD",
                                help="e.g. policy/xland-10 or larm-correctness/xland-1000"),
    fmt: str = typer.Option("table", "--format", help="table (fits the terminal) | md | "
                            "html (a standalone page) | csv | json (numbers in columns of "
                            "their own)."),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
) -> None:
    """Rank a board's entries with their 95% intervals."""
    from leaderboards.store import Store, ranked, render

    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt}: use {', '.join(FORMATS)}")
    cols, rows = ranked(Store(tracking_uri, read_only=True), board)
    text = render(cols, rows, fmt, board)
    typer.echo(text, nl=not text.endswith("\n"))


@leaderboard_app.command("list")
@logs_under_runs
def leaderboard_list(tracking_uri: Optional[str] = option(None, "--tracking-uri")) -> None:
    """The boards in the store, with their entry counts."""
    from leaderboards.store import Store

    store = Store(tracking_uri, read_only=True)
    for board in store.boards():
        n = len(store.entries(board))
        out.print(f"{board}: {n} entr{'y' if n == 1 else 'ies'}", highlight=False)


@leaderboard_app.command("chart")
@logs_under_runs
def leaderboard_chart(
    png: Path = option(Path("success-vs-tasks.png"), "--png"),
    board: List[str] = typer.Option([], "--board", help="Policy boards (default: all)."),
    fm: Optional[str] = typer.Option(None, "--fm", help="Only the entries of this FM."),
    algo: Optional[str] = typer.Option(None, "--algo", help="Only the entries of this "
                                       "algorithm."),
    budget: Optional[str] = typer.Option(None, "--budget", help="Only the entries of "
                                         "`harness run` with this budget."),
    tracking_uri: Optional[str] = option(None, "--tracking-uri"),
) -> None:
    """The paper's bar chart: success (IQM, 95% CI) against the number of training tasks,
    one bar per variant, from the policy boards (e.g. xland-1, -3, -5, -10)."""
    from harness.eval.plots import success_vs_tasks
    from leaderboards.records import success_by_tasks
    from leaderboards.store import Store

    match = {k: v for k, v in (("fm", fm), ("algo", algo), ("extra.budget", budget)) if v}
    data = success_by_tasks(Store(tracking_uri, read_only=True), list(board) or None, **match)
    if not data:
        raise UsageError("no policy entries match (see `harness leaderboard list`)")
    success_vs_tasks(data, str(png))
    for variant, per in data.items():
        out.print(f"{variant}: " + ", ".join(f"{n} tasks {e}" for n, e in sorted(per.items())),
                  highlight=False)
    out.print(f"wrote {escape(str(png))}", highlight=False)
