"""Every published figure from its kept data: the tables of the docs rendered from
``docs/results/*.json``, the catalogue of those records (``docs/results.md``), and a check that
the documents and the data agree.

    python benchmarks/report.py            # re-render the data regions and docs/results.md
    python benchmarks/report.py --check    # exit 1, naming each place, where they disagree

A table in the README or the docs is one of three kinds, and ``--check`` fails on any other:

- **rendered from its record**: it lies between ``<!-- data: docs/results/NAME.json -->`` and
  ``<!-- /data -->``, and this script writes it from that JSON; editing it by hand fails the
  check.
- **cited**: the text around it (since the previous table or heading, up to the next) names
  the kept JSON it was read from, or the plot kept beside that JSON; or it says that no data
  was kept for it (figures from before the project kept its runs' output, shown as such to
  the reader).
- **not a measurement** (a list of error codes, options, layouts): marked
  ``<!-- not a measurement -->`` just before it.

Every ``docs/results/NAME.json`` the documents name by its path must exist.
"""

from __future__ import annotations

import argparse
import difflib
import glob
import json
import os
import re
import sys
from typing import Any, Callable

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join("docs", "results")
CATALOGUE = os.path.join("docs", "results.md")
#: Pages written by a tool, not by hand: the CLI reference (typer), the catalogue (here), and
#: a sweep's report as ``harness sweep`` wrote it beside the results JSON kept with it.
GENERATED = {
    os.path.join("docs", "cli.md"),
    CATALOGUE,
    os.path.join(RESULTS, "xland-small-sweep-2-cores.md"),
}

REGION = re.compile(r"(<!-- data: (?P<path>[^\s>]+) -->\n)(?P<body>.*?)(<!-- /data -->)", re.DOTALL)
NOT_A_MEASUREMENT = "<!-- not a measurement -->"
NO_DATA = re.compile(r"no data\W+(?:\w+\W+){0,3}?kept|data (?:was|were) not kept", re.I)
JSON_NAME = re.compile(r"[\w.+-]+\.json\b")
#: A plot is kept beside its record, with the same name: naming one names the other.
PLOT_NAME = re.compile(r"([\w.+-]+)\.png\b")
CITED = re.compile(r"results/(?P<name>[\w.+-]+\.json)\b")


class ReportError(ValueError):
    """A kept record that cannot be rendered; the message names the file and the problem."""


# ---------------------------------------------------------------- renderers


def _num(x: Any, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _mean_sd(xs: list[float], ddof: int = 1) -> str:
    import numpy as np

    if not xs:
        return "-"
    sd = float(np.std(xs, ddof=ddof)) if len(xs) > 1 else 0.0
    return f"{np.mean(xs):.2f} ± {sd:.2f}"


def _steps(x: float | None) -> str:
    return "-" if x is None else f"{x / 1000:.0f}k"


def interval_note(ev: dict) -> str:
    """What an evaluated interval is over, as a table cell says it."""
    over, runs = ev.get("over"), ev.get("runs")
    if over == "training-seeds":
        return f"{runs} training seeds"
    if over == "evaluation":
        return "one policy: evaluation interval"
    return "evaluation seeds (recorded before intervals were over training seeds)"


def render_learning_check(rec: dict) -> str:
    """One row per arm: training success and RM return over the last tenth, the evaluated
    success IQM with what its interval is over, mean ± sd over training seeds, steps to 0.9."""
    final, evaluated = rec.get("final", {}), rec.get("evaluated", {})
    reached = rec.get("steps_to_success_0.9", {})
    arms = list(final.get("success", {}))
    if not arms:
        raise ReportError("no arm in 'final.success'")
    rows = [
        "| arm | final training success (per seed) | final RM return (per seed) | evaluated "
        "success IQM [95% CI] | interval over | evaluated mean ± sd | steps to 0.9 (per "
        "seed) |",
        "|---|---|---|---|---|---|---|",
    ]
    for arm in arms:
        success = final["success"][arm]
        rm = final.get("return_rm", {}).get(arm, [])
        ev = evaluated.get(arm)
        iqm = (
            f"{ev['success_iqm']:.3f} [{ev['ci95'][0]:.3f}, {ev['ci95'][1]:.3f}]"
            if ev
            else "not evaluated"
        )
        note = interval_note(ev) if ev else "-"
        spread = _mean_sd(ev["per_seed"]) if ev and "per_seed" in ev else "-"
        per_seed = ", ".join(_num(x) for x in success)
        steps = ", ".join(_steps(x) for x in reached.get(arm, [])) or "-"
        rm_seeds = ", ".join(_num(x) for x in rm)
        rows.append(
            f"| `{arm}` | {_mean_sd(success)} ({per_seed}) | {_mean_sd(rm)} ({rm_seeds}) "
            f"| {iqm} | "
            f"{note} | {spread} | {steps} |"
        )
    return "\n".join(rows) + "\n"


def render_run_summary(rec: dict) -> str:
    """A ``harness run`` summary: per variant and split, the success IQM and what its interval
    is over, mean ± sd over training seeds, the returns, the share of LARM states reached, and
    the training RM return's first and last tenth."""
    rows = [
        "| variant | split | success IQM [95% CI] | interval over | mean ± sd (training "
        "seeds) | env return | RM return | LARM states reached | training RM return, "
        "first -> last tenth |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, v in rec["variants"].items():
        rise = v.get("train_return_rm") or {}
        for split in ("train", "held-out"):
            if split not in v:
                continue
            r, s = v[split], v[split]["success"]
            progress = r.get("progress") or {}
            reached = sum(progress.values()) / len(progress) if progress else None
            spread = r.get("success_mean_sd") or {}
            spread_text = (
                f"{spread['mean']:.3f} ± {spread['sd']:.3f} (n={spread['n']})" if spread else "-"
            )
            rows.append(
                f"| {variant} | {split} | {s['point']:.3f} [{s['low']:.3f}, "
                f"{s['high']:.3f}] | {interval_note(s)} | {spread_text} | "
                f"{_num(r.get('return_env'), 3)} | {_num(r.get('return_rm'), 3)} | "
                f"{_num(reached)} | {_num(rise.get('first_tenth'), 3)} -> "
                f"{_num(rise.get('last_tenth'), 3)} |"
            )
    return "\n".join(rows) + "\n"


def render_run_tasks(rec: dict) -> str:
    """A ``harness run`` summary per task (``NAME.json#tasks``): each variant's success on each
    task, per training seed and as mean ± sd over them, and the share of LARM states reached."""
    rows = [
        "| variant | split | task | success (per training seed) | mean ± sd | LARM states "
        "reached |",
        "|---|---|---|---|---|---|",
    ]
    for variant, v in rec["variants"].items():
        for split in ("train", "held-out"):
            r = v.get(split) or {}
            progress = r.get("progress") or {}
            for task, per_seed in (r.get("task_success") or {}).items():
                rows.append(
                    f"| {variant} | {split} | {task} | "
                    f"{', '.join(_num(x) for x in per_seed)} | {_mean_sd(per_seed)} | "
                    f"{_num(progress.get(task))} |"
                )
    if len(rows) == 2:
        raise ReportError("no per-task success ('task_success') in this summary")
    return "\n".join(rows) + "\n"


def render_craftax_chain(rec: dict) -> str:
    """One row per link of the diamond's chain: the share of evaluated episodes reaching it,
    mean ± sd (population, as the script prints) over training seeds per variant; then the
    diamond's IQM with its interval and what the interval is over."""
    runs, success = rec.get("runs", []), rec.get("success", {})
    variants = list(dict.fromkeys(r["variant"] for r in runs))
    if not variants:
        raise ReportError("no run in 'runs'")
    by = {v: [r for r in runs if r["variant"] == v] for v in variants}
    links = list(by[variants[0]][0]["chain"])
    rows = [
        "| link | " + " | ".join(f"`{v}` ({len(by[v])} seeds)" for v in variants) + " |",
        "|---|" + "---|" * len(variants),
    ]
    for link in links:
        cells = [_mean_sd([r["chain"][link] for r in by[v]], ddof=0) for v in variants]
        rows.append(f"| {link.replace('_', ' ')} | " + " | ".join(cells) + " |")
    cells = []
    for v in variants:
        ev = success.get(v)
        cells.append(
            f"{ev['iqm']:.3f} [{ev['ci95'][0]:.3f}, {ev['ci95'][1]:.3f}] ({interval_note(ev)})"
            if ev
            else "not evaluated"
        )
    rows.append("| diamond (success): IQM [95% CI] | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def kind(rec: Any) -> str | None:
    if not isinstance(rec, dict):
        return None
    result = rec["result"] if isinstance(rec.get("result"), dict) else {}
    if "craftax_chain" in (rec.get("benchmark"), result.get("benchmark")):
        return "craftax_chain"
    if (
        rec.get("benchmark") == "learning_check"
        or isinstance(rec.get("result"), dict)
        and rec["result"].get("benchmark") == "learning_check"
    ):
        return "learning_check"
    if isinstance(rec.get("variants"), dict) and "budget" in rec:
        return "run_summary"
    return None


#: (kind of record, view) -> its table; a region names a view as ``NAME.json#view``.
RENDERERS: dict[tuple[str, str], Callable[[dict], str]] = {
    ("learning_check", ""): render_learning_check,
    ("craftax_chain", ""): render_craftax_chain,
    ("run_summary", ""): render_run_summary,
    ("run_summary", "tasks"): render_run_tasks,
}


def load(path: str, root: str = ROOT) -> Any:
    full = os.path.join(root, path)
    try:
        with open(full) as f:
            return json.load(f)
    except OSError as e:
        raise ReportError(f"{path}: {e.strerror}") from e
    except ValueError as e:
        raise ReportError(f"{path}: not JSON ({e})") from e


def render(path: str, root: str = ROOT) -> str:
    """The table of the kept record at ``path`` (relative to the repository; ``#view`` after
    it picks one of the record's tables)."""
    path, _, view = path.partition("#")
    rec = load(path, root)
    k = kind(rec)
    if (k, view) not in RENDERERS:
        known = ", ".join(f"{a}#{b}" if b else a for a, b in RENDERERS)
        raise ReportError(
            f"{path}: no table is rendered from this kind of record"
            f"{f' as {view!r}' if view else ''} (known: {known})"
        )
    body = rec["result"] if "result" in rec and kind(rec["result"]) else rec
    try:
        return RENDERERS[k, view](body)
    except (KeyError, TypeError, IndexError) as e:
        raise ReportError(f"{path}: a {k} record without {e!r}") from e
    except ReportError as e:
        raise ReportError(f"{path}: {e}") from e


# ---------------------------------------------------------------- the catalogue


def _provenance(rec: Any, key: str) -> str:
    if not isinstance(rec, dict):
        return "not recorded"
    # a benchmark's record keeps these at the top; a harness run summary in "provenance"
    # (git_sha as harness_git_sha); an older hand-kept one in "measured"
    value = rec.get(key)
    for nested in ("provenance", "measured"):
        inner = rec.get(nested) if isinstance(rec.get(nested), dict) else {}
        if value is None:
            value = inner.get(key, inner.get(f"harness_{key}"))
    if key == "host" and value is None:
        value = rec.get("machine", rec.get("host_cores", rec.get("cpus")))
    if value is None:
        return "not recorded"
    text = value if isinstance(value, str) else json.dumps(value)
    return text.replace("|", "\\|").replace("\n", " ")


def catalogue(root: str = ROOT) -> str:
    """``docs/results.md``: every kept record with what, when, where and how it was made."""
    lines = [
        "# Kept results",
        "",
        "Every figure the docs publish comes from one of these records. This page is "
        "written by `python benchmarks/report.py` from the files in `docs/results/`; "
        "`python benchmarks/report.py --check` (run by the tests) fails when a document and "
        "its data disagree. A field a record predates reads *not recorded*.",
        "",
        "| record | what | command | git sha | date | host | protocol |",
        "|---|---|---|---|---|---|---|",
    ]
    for full in sorted(glob.glob(os.path.join(root, RESULTS, "*.json"))):
        name = os.path.basename(full)
        rec = load(os.path.join(RESULTS, name), root)
        what = _provenance(rec, "what")
        if what == "not recorded" and kind(rec) == "learning_check":
            what = f"learning check on {rec.get('task') or rec.get('taskset')}"
        sha, command = _provenance(rec, "git_sha"), _provenance(rec, "command")
        if command != "not recorded":
            command = f"`{command}`"
        lines.append(
            f"| [{name}](results/{name}) | {what} | {command} | "
            f"{sha[:7] if sha != 'not recorded' else sha} | {_provenance(rec, 'date')} "
            f"| {_provenance(rec, 'host')} | {_provenance(rec, 'protocol')} |"
        )
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- pages


def pages(root: str = ROOT) -> list[str]:
    """The hand-written documents: the README and every docs page but the generated ones."""
    found = ["README.md"] + sorted(
        os.path.relpath(p, root)
        for p in glob.glob(os.path.join(root, "docs", "**", "*.md"), recursive=True)
    )
    return [p for p in found if p not in GENERATED]


def rendered_page(text: str, page: str, root: str = ROOT) -> str:
    """``text`` with every data region's table written from its record."""

    def fill(m: re.Match) -> str:
        try:
            table = render(m["path"], root)
        except ReportError as e:
            raise ReportError(f"{page}: {e}") from e
        return f"{m.group(1)}{table}{m.group(4)}"

    return REGION.sub(fill, text)


def tables(text: str) -> list[tuple[int, str, str]]:
    """(first line number, the text since the previous table or heading, the text up to the
    next one) for each table: where its source is said."""
    lines = text.splitlines()
    starts = [
        i
        for i, line in enumerate(lines)
        if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|"))
    ]
    out = []
    for i in starts:
        before = []
        for line in reversed(lines[:i]):
            if line.startswith("|"):
                break
            before.insert(0, line)
            if line.startswith("#"):
                break
        after, j = [], i
        while j < len(lines) and lines[j].startswith("|"):
            j += 1
        for line in lines[j:]:
            if line.startswith("|") or line.startswith("#"):
                break
            after.append(line)
        out.append((i + 1, "\n".join(before), "\n".join(after)))
    return out


def problems(root: str = ROOT) -> list[str]:
    """Every place where a document and the kept data disagree, or a table has no data."""
    found = []
    kept = {os.path.basename(p) for p in glob.glob(os.path.join(root, RESULTS, "*.json"))}
    for page in pages(root):
        text = _read(os.path.join(root, page))
        try:
            want = rendered_page(text, page, root)
        except ReportError as e:
            found.append(str(e))
            want = text
        if want != text:
            diff = "".join(
                difflib.unified_diff(
                    text.splitlines(True), want.splitlines(True), page, f"{page} from its data", n=0
                )
            )
            found.append(f"{page}: a table differs from its record:\n{diff}")
        regions = [
            (text.count("\n", 0, m.start()) + 1, text.count("\n", 0, m.end()) + 1)
            for m in REGION.finditer(text)
        ]
        for line, before, after in tables(text):
            if any(a <= line <= b for a, b in regions):
                continue
            if before.rstrip().endswith(NOT_A_MEASUREMENT):
                continue
            context = before + "\n" + after
            named = {m.group(0) for m in JSON_NAME.finditer(context)}
            named |= {m.group(1) + ".json" for m in PLOT_NAME.finditer(context)}
            if NO_DATA.search(context) or named & kept:
                continue
            found.append(
                f"{page}:{line}: a table with no kept record named beside it (a data "
                "region, the docs/results JSON it comes from, 'no data kept', or "
                f"{NOT_A_MEASUREMENT} before it)"
            )
        for m in CITED.finditer(text):  # a kept record named by its path must exist
            if m["name"] not in kept:
                line = text.count("\n", 0, m.start()) + 1
                found.append(f"{page}:{line}: {m['name']} is not in {RESULTS}/")
    try:
        if _read(os.path.join(root, CATALOGUE)) != catalogue(root):
            found.append(f"{CATALOGUE}: out of date with {RESULTS}/ (run benchmarks/report.py)")
    except ReportError as e:
        found.append(f"{CATALOGUE}: {e}")
    return found


def _read(path: str) -> str:
    if not os.path.isfile(path):
        return ""
    with open(path) as f:
        return f.read()


def write(root: str = ROOT) -> list[str]:
    """Re-render every data region and the catalogue; the files changed."""
    changed = []
    for page in pages(root):
        path = os.path.join(root, page)
        text = _read(path)
        new = rendered_page(text, page, root)
        if new != text:
            with open(path, "w") as f:
                f.write(new)
            changed.append(page)
    path = os.path.join(root, CATALOGUE)
    new = catalogue(root)
    if _read(path) != new:
        with open(path, "w") as f:
            f.write(new)
        changed.append(CATALOGUE)
    return changed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 naming each disagreement"
    )
    p.add_argument("--root", default=ROOT, help=argparse.SUPPRESS)
    args = p.parse_args()
    try:
        if args.check:
            found = problems(args.root)
            for problem in found:
                print(problem)
            print(f"report: {len(found)} problem{'s' * (len(found) != 1)}")
            print(
                json.dumps(
                    {"benchmark": "report", "pages": len(pages(args.root)), "problems": len(found)}
                )
            )  # the last line, as every benchmark's
            sys.exit(1 if found else 0)
        for page in write(args.root):
            print(f"wrote {page}")
    except ReportError as e:
        sys.exit(f"report.py: error: {e}")


if __name__ == "__main__":
    main()
