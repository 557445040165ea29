"""The one progress reporter every long stage uses (generation, correctness, training,
evaluation): a rich bar with the stage's label, done / total, a short note and the time."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator


class Bar:
    def __init__(self, progress, job):
        self._progress, self._job = progress, job

    def advance(self, n: float = 1, note: str | None = None) -> None:
        self._progress.update(self._job, advance=n, **({} if note is None else {"note": note}))

    def update(self, completed: float, note: str | None = None) -> None:
        self._progress.update(self._job, completed=completed,
                              **({} if note is None else {"note": note}))


def _columns(unit: str, with_label: bool):
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    count = ("{task.completed:,.0f}/{task.total:,.0f} " + unit) if unit else \
        "{task.completed:.0f}/{task.total:.0f}"
    return ([TextColumn("[bold]{task.description}[/]")] if with_label else []) + [
        BarColumn(), TextColumn(count), TextColumn("{task.fields[note]}"), TimeElapsedColumn()]


@contextmanager
def progress_bar(label: str, total: float, enabled: bool = True, completed: float = 0,
                 unit: str = "") -> Iterator[Bar]:
    """``with progress_bar("evaluate xland-10/train", 30) as bar: ... bar.advance()``;
    ``unit`` (e.g. "steps") shows counts with thousands separators and the unit."""
    from rich.markup import escape
    from rich.progress import Progress, TextColumn

    with Progress(TextColumn(f"[bold]{escape(label)}[/]"), *_columns(unit, False),
                  disable=not enabled) as progress:
        yield Bar(progress, progress.add_task(label, total=total, completed=completed, note=""))


@contextmanager
def progress_bars(jobs: list[tuple[str, float]], enabled: bool = True, unit: str = ""
                  ) -> Iterator[list[Bar]]:
    """One bar per (label, total) of ``jobs``, shown together (runs trained side by side)."""
    from rich.markup import escape
    from rich.progress import Progress

    with Progress(*_columns(unit, True), disable=not enabled) as progress:
        yield [Bar(progress, progress.add_task(escape(label), total=total, note=""))
               for label, total in jobs]
