"""``harness larm check | show | paper``: verify, summarise and draw LARM files, and the
paper's printed machines with their findings."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from .common import STYLE, UsageError, app, err, group, option, out, read_text, write_json

larm_app = group("Check, summarise and draw LARM files (plaintext or JSON).")
app.add_typer(larm_app, name="larm")


def _parse(path: Path):
    """(larm or None, diagnostics): a parse error is a finding about the file, not unusable."""
    from harness.larm import LARMParseError
    from harness.larm.diagnostics import diagnostic
    from harness.larm.text import MAX_LARM_CHARS, parse_larm_file_text

    try:
        return parse_larm_file_text(read_text(path, "LARM", MAX_LARM_CHARS), str(path)), []
    except LARMParseError as e:
        return None, [diagnostic("parse-error", f"column {e.column}: {e.message}", e.line,
                                 column=e.column)]


@larm_app.command("check")
def larm_check(
    files: list[Path] = typer.Argument(..., metavar="FILES",
                                       help="LARM files (.rm/.txt plaintext or .json)."),
    labels: Path | None = typer.Option(None, "--labels", help="Python file with the "
                                          "labeling functions (checked against every FILE)."),
    env: str | None = typer.Option(None, "--env", help="Gymnasium env id; the labeling "
                                      "functions are also probed on states of it."),
    samples: int = option(16, "--samples", min=1, max=1000),
    as_json: Path | None = option(None, "--json"),
    gamma: float | None = option(None, "--gamma"),
) -> None:
    """Verify LARMs (and their labeling functions): print the diagnostics."""
    if gamma is not None and not 0 < gamma < 1:
        raise UsageError(f"--gamma {gamma}: a discount is in (0, 1)")
    raise typer.Exit(_check(files, labels, env, samples, as_json, gamma))


def _check(files, labels, env, n_samples, as_json, gamma=None) -> int:
    from harness.larm.diagnostics import collapse, has_errors
    from harness.larm.labeling import MAX_SOURCE_CHARS, MINIGRID, load_labeling
    from harness.larm.verifier import verify

    if env and not labels:
        raise UsageError("--env probes labeling functions: give them with --labels FILE.py")
    source = read_text(labels, "labeling", MAX_SOURCE_CHARS) if labels else None
    policy, samples = MINIGRID, None
    if env:
        from harness.families import for_env_id

        family = for_env_id(env)
        policy, samples = family.policy, family.env_samples(env, n_samples, 0)
    reports = []
    for path in files:
        larm, diags = _parse(path)
        if larm is not None:
            diags = verify(larm, gamma=gamma)
            if source is not None:
                lab = load_labeling(source, larm.events, policy, samples)
                diags += lab.diagnostics
        reports.append({"path": str(path), "diagnostics": diags})
    failed = any(has_errors(r["diagnostics"]) for r in reports)
    for r in reports:  # each code's first ten findings, and a count of the rest
        r["shown"], r["omitted"] = collapse(r["diagnostics"])
    write_json(as_json, {"ok": not failed, "files": [
        {"path": r["path"], "errors": sum(d.severity == "error" for d in r["diagnostics"]),
         "diagnostics": [d.to_dict() for d in r["shown"]], "omitted": r["omitted"]}
        for r in reports]})
    if str(as_json) != "-":  # the report on the console, unless the JSON is printed there
        for r in reports:
            n_err = sum(d.severity == "error" for d in r["diagnostics"])
            head = "[bold red]FAIL[/]" if n_err else "[bold green]ok[/]"
            path = escape(r["path"])
            out.print(f"{head} {path}: {n_err} error(s), "
                      f"{sum(d.severity == 'warning' for d in r['diagnostics'])} warning(s)",
                      highlight=False)
            for d in r["shown"]:
                _print_finding(d, f"{path}:{d.line}" if d.line else path)
            for code, n in r["omitted"].items():
                out.print(f"  {path}: [dim]... and {n:,} more \\[{code}][/]", highlight=False)
    return 1 if failed else 0


def _print_finding(d, where: str | None) -> None:
    """One diagnostic as ``  WHERE: severity message [code]`` (``where`` already escaped)."""
    lead = f"{where}: " if where else ""
    out.print(f"  {lead}[{STYLE[d.severity]}]{d.severity}[/] {escape(d.message)} "
              f"[dim]\\[{d.code}][/]", highlight=False)


@larm_app.command("show")
def larm_show(
    file: Path = typer.Argument(..., metavar="FILE", help="A LARM file."),
    png: Path | None = option(None, "--png"),
    dot: Path | None = typer.Option(None, "--dot", help="Write the drawing as DOT here."),
) -> None:
    """A readable summary of a LARM, and its drawing."""
    from harness.larm.render import RenderError, render_png, to_dot
    from harness.larm.verifier import verify

    larm, diags = _parse(file)
    if larm is None:
        err.print(f"[bold red]error:[/] {escape(str(file))}:{diags[0].line}: "
                  f"{escape(diags[0].message)}", highlight=False)
        raise typer.Exit(1)
    table = Table(title=escape(str(file)), show_lines=False)
    for col in ("state", "", "instruction", "transitions (event -> target: reward)"):
        table.add_column(col)
    rewards = larm.reward_table()
    for s in larm.referenced_states:
        mark = ("initial " if s == larm.initial_state else "") + \
               ("final" if s in larm.final_states else "")
        moves = "\n".join(f"{t.event} -> {t.target}: "
                          f"{rewards.get((s, t.event, t.target), 0)}"
                          for t in larm.outgoing(s))
        table.add_row(s, mark.strip(), escape(larm.instructions.get(s, "-")), moves)
    out.print(table)
    diags = verify(larm)
    counts = {sev: sum(d.severity == sev for d in diags) for sev in STYLE}
    out.print(f"{len(larm.referenced_states)} states, {len(larm.events)} events, "
              f"{len(larm.transitions)} transitions; verifier: {counts['error']} error(s), "
              f"{counts['warning']} warning(s) (details: harness larm check "
              f"{escape(str(file))})", highlight=False)
    try:
        if dot:
            dot.write_text(to_dot(larm, str(file.name)))
            out.print(f"wrote {escape(str(dot))}", highlight=False)
        if png:
            render_png(larm, png, str(file.name))
            out.print(f"wrote {escape(str(png))}", highlight=False)
    except (RenderError, OSError) as e:
        raise UsageError(f"cannot draw: {e}") from None


@larm_app.command("paper")
def larm_paper(
    gamma: float | None = option(None, "--gamma"),
) -> None:
    """The paper's six printed machines (the `--larms paper` source): the tasks each is
    for, whether it can be trained on as printed, and the verifier's findings on it."""
    from harness.larm.verifier import discounted_cycle_diagnostics
    from tasksets.paper_machines import paper_machines

    if gamma is not None and not 0 < gamma < 1:
        raise UsageError(f"--gamma {gamma}: a discount is in (0, 1)")
    for m in paper_machines().values():
        if m.runnable:
            head = ("[bold yellow]trained as printed[/]" if m.errors
                    else "[bold green]sound[/]")
        else:
            head = "[bold red]refused[/]" + ("" if m.labeling_source else
                                             " (the paper prints no labeling functions)")
        out.print(f"{head} {m.title} ({m.name}.rm) for {', '.join(m.tasks)}", highlight=False)
        extra = discounted_cycle_diagnostics(m.larm, gamma) if gamma is not None else []
        for d in [*m.findings, *extra]:
            if d.severity == "info":
                continue
            _print_finding(d, f"line {d.line}" if d.line else None)
