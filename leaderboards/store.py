"""MLflow-backed leaderboards: one experiment per board, one run per entry.

Boards are ``larm-correctness/<taskset>`` (one entry per FM: its execution-based verdict
rates, and the judge's agreement) and ``policy/<taskset>`` (one entry per policy: success,
returns and lengths per split as IQMs with 95% stratified-bootstrap intervals). Every entry
carries the record schema (:class:`Record`) as tags and params, its headline metrics, and its
raw score matrix as the artifact ``scores.json``, so a row can be re-ranked, re-tested or
reproduced.

An entry's identity is its ``digest`` (of the policy's spec and weights, or of the FM's
artifacts): recording the same digest again returns the existing entry, and an entry name
that is taken by another digest is refused. Nothing is ever overwritten.

The store is a local sqlite file by default (``runs/mlflow.db``, artifacts beside it), or any
tracking server (``--tracking-uri http://host:5000``, or ``$MLFLOW_TRACKING_URI``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import tempfile
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Sequence

from harness.errors import HarnessError
from harness.rl.tracking import first_use_lock
from harness.runs import artifact_location, default_uri

from . import metrics as names

SCHEMA_VERSION = "1"
KINDS = ("larm-correctness", "policy")


class BoardError(HarnessError, ValueError):
    """A board request that cannot be met; the message says which entry or board, and why."""


@dataclass(frozen=True)
class Recorded:
    """What :meth:`Store.record` left on the board: the new entry, or (``created`` False) the
    one with the same digest, which is never rewritten; its name and its metrics as stored."""

    run_id: str
    created: bool
    entry: str
    metrics: dict[str, float]


@dataclass(frozen=True)
class Record:
    """Who made an entry and with what: the columns a leaderboard row is reproduced from."""

    entry: str
    board: str
    taskset: str
    taskset_version: str
    digest: str
    fm: str = ""
    family: str = ""
    size_b: float | None = None
    algo: str = ""
    variant: str = ""
    seeds: str = ""
    source: str = "harness"  # harness (a run of this harness) | submission
    harness_sha: str = ""
    extra: dict[str, str] = field(default_factory=dict)

    def tags(self) -> dict[str, str]:
        out = {k: "" if v is None else str(v) for k, v in asdict(self).items() if k != "extra"}
        return {**out, **{f"extra.{k}": str(v) for k, v in self.extra.items()},
                "schema_version": SCHEMA_VERSION, "mlflow.runName": self.entry}


def board_name(kind: str, taskset: str) -> str:
    if kind not in KINDS:
        raise BoardError(f"board kind {kind!r}: use one of {', '.join(KINDS)}")
    return f"{kind}/{taskset}"


def taskset_version(taskset) -> str:
    """sha256 (first 12 hex) over the task set's definition: its YAML file and what every task
    is (env, arguments, split, mission, spec, ruleset, reference files)."""
    h = hashlib.sha256()
    with open(taskset.path, "rb") as f:
        h.update(f.read())
    for t in taskset.tasks:
        h.update(repr((t.id, t.family, t.env, t.split, t.mission, sorted(t.env_kwargs.items()),
                       t.ruleset)).encode())
        for path in (t.larm_path, t.labels_path):
            if path:
                with open(path, "rb") as f:
                    h.update(f.read())
    return h.hexdigest()[:12]


def _claim_name(board: str, entry: str) -> str:
    """The claim experiment of an entry name (hashed: names may be long or odd)."""
    return f"claims/{board}/{hashlib.sha256(entry.encode()).hexdigest()[:24]}"


SQLITE_MAGIC = b"SQLite format 3\x00"
#: Tables every MLflow sqlite store has; a database without them is another application's.
MLFLOW_TABLES = {"experiments", "runs", "alembic_version"}


def check_store(uri: str, read_only: bool) -> None:
    """Refuse, within seconds and before MLflow touches it, a store MLflow would fail on
    slowly or would change: a missing store (read-only commands create nothing), a folder, a
    file that is not sqlite (truncated, random bytes, text), another application's sqlite
    file (MLflow would add its ~50 tables to it), a server that does not answer (MLflow
    retries for minutes)."""
    import sqlite3
    from urllib.parse import urlparse

    def fail(why: str) -> BoardError:
        return BoardError(f"--tracking-uri {uri}: {why}")

    if uri.startswith(("http://", "https://")):
        import socket

        parts = urlparse(uri)
        try:
            socket.create_connection((parts.hostname, parts.port or
                                      (443 if parts.scheme == "https" else 80)), 5).close()
        except (OSError, ValueError) as e:
            raise fail(f"no tracking server answers there ({e})") from None
        return
    if uri.startswith("file://") or "://" not in uri:  # MLflow's file store: a folder
        path = uri.removeprefix("file://")
        if os.path.exists(path) and not os.path.isdir(path):
            raise fail("a file store must be a folder")
        if read_only and not os.path.isdir(path):
            raise fail("no store there (nothing was recorded yet)")
        return
    if not uri.startswith("sqlite:///"):
        return  # another scheme: MLflow's own message (tested: bogus://)
    path = uri[len("sqlite:///"):]  # relative, or absolute with a fourth slash
    if os.path.isdir(path):
        raise fail("is a folder, not an sqlite file")
    if not os.path.exists(path):
        if read_only:
            raise fail("no store there (nothing was recorded yet)")
        return
    if os.path.getsize(path) == 0:
        if read_only:
            raise fail("the store is empty (nothing was recorded yet)")
        return
    with open(path, "rb") as f:
        if f.read(len(SQLITE_MAGIC)) != SQLITE_MAGIC:
            raise fail("not an sqlite database")
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5) as db:
            tables = {row[0] for row in db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.Error as e:
        raise fail(f"a damaged sqlite database ({e})") from None
    if not MLFLOW_TABLES <= tables:
        raise fail(f"an sqlite database that is not an MLflow store (its tables: "
                   f"{', '.join(sorted(tables)[:5]) or 'none'}); it is left as it is")


#: A claim on an entry name (see :meth:`Store.record`) older than this, with no entry under
#: the name, was left by a process that died while recording; it is released.
STALE_CLAIM_S = 600


class Store:
    def __init__(self, tracking_uri: str | None = None, read_only: bool = False):
        """``read_only``: for commands that only read (show, list, chart); they never create
        a store nor change one (no tables, no migration)."""
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        from mlflow.tracking import MlflowClient

        self.uri = tracking_uri or default_uri()
        check_store(self.uri, read_only)
        try:  # a store that cannot be opened is a message, not a traceback from MLflow
            with contextlib.nullcontext() if read_only else first_use_lock(self.uri):
                self.client = MlflowClient(tracking_uri=self.uri)
                self.client.search_experiments(max_results=1)
        except Exception as e:  # noqa: BLE001 - MLflow's, sqlalchemy's and the OS's errors
            raise BoardError(f"--tracking-uri {self.uri}: cannot open the MLflow store "
                             f"({str(e).strip().splitlines()[0][:200]})") from None

    def _experiment(self, board: str, create: bool):
        exp = self.client.get_experiment_by_name(board)
        if exp is None and create:
            try:
                exp_id = self.client.create_experiment(
                    board, artifact_location=artifact_location(self.uri, board),
                    tags={"board": board, "schema_version": SCHEMA_VERSION})
            except Exception:  # noqa: BLE001 - another process made it first: take theirs
                exp = self.client.get_experiment_by_name(board)
                if exp is None:
                    raise
                return exp
            exp = self.client.get_experiment(exp_id)
        return exp

    def _claim(self, board: str, entry: str) -> bool:
        """Claim ``entry`` on ``board`` for this process, atomically on sqlite and on a
        tracking server alike: the claim is an experiment whose name encodes (board, entry),
        and an experiment name is unique in MLflow, so of two processes creating it one
        fails. The claim is deleted as soon as it is made: MLflow keeps a deleted experiment's
        name, so the claim still holds, and `mlflow ui`'s experiment list (active ones) shows
        only the boards. A stale claim (older than STALE_CLAIM_S, no entry under the name) is
        released once and claimed again."""
        name = _claim_name(board, entry)
        for _ in range(2):
            try:
                claim = self.client.create_experiment(name, tags={"claim": board,
                                                                  "entry": entry})
                self.client.delete_experiment(claim)  # out of sight; the name stays taken
                return True
            except Exception:  # noqa: BLE001 - RESOURCE_ALREADY_EXISTS, from any backend
                held = self.client.get_experiment_by_name(name)
                if held is None:
                    raise  # not a name taken: the store's own error
                if self.find(board, entry=entry, active=True) is not None or \
                        time.time() - held.creation_time / 1000 < STALE_CLAIM_S:
                    return False
                self._release(held)
        return False

    def _release(self, claim) -> None:
        """Free a claim's name: MLflow keeps a deleted experiment's name and renames only an
        active one, so restore it, rename it, and delete it again."""
        if claim.lifecycle_stage == "deleted":
            self.client.restore_experiment(claim.experiment_id)
        self.client.rename_experiment(claim.experiment_id, f"claims-released/{uuid.uuid4()}")
        self.client.delete_experiment(claim.experiment_id)

    def entries(self, board: str) -> list:
        exp = self._experiment(board, create=False)
        if exp is None:
            return []
        return self.client.search_runs([exp.experiment_id], filter_string="",
                                       max_results=10_000)

    def find(self, board: str, entry: str | None = None, digest: str | None = None,
             active: bool = False):
        """The first entry with these tags; a run still being recorded counts only with
        ``active``."""
        for run in self.entries(board):
            tags = run.data.tags
            if (entry is None or tags.get("entry") == entry) and \
                    (digest is None or tags.get("digest") == digest) and \
                    (active or run.info.status == "FINISHED"):
                return run
        return None

    def boards(self) -> list[str]:
        return sorted(e.name for e in self.client.search_experiments()
                      if e.name.split("/")[0] in KINDS)

    def record(self, record: Record, metrics: dict[str, float], params: dict[str, Any],
               scores: dict[str, Any], files: dict[str, str] = (),
               rename: bool = False) -> Recorded:
        """Add an entry. The same digest again returns the entry already there. A name taken
        by another digest is a :class:`BoardError`, or, with ``rename`` (the harness's own
        runs), the first free ``name-2``, ``name-3``, ..."""
        same = self.find(record.board, digest=record.digest)
        if same is not None:
            return Recorded(same.info.run_id, False, same.data.tags.get("entry", ""),
                            dict(same.data.metrics))
        base, k = record.entry, 1
        exp = self._experiment(record.board, create=True)
        # An entry made before claims existed holds its name by being there; any other name
        # is claimed atomically, so two processes racing for one name cannot both land.
        while (taken := self.find(record.board, entry=record.entry, active=True)) is not None \
                or not self._claim(record.board, record.entry):
            if not rename:
                held = f"run {taken.info.run_id}, digest {taken.data.tags.get('digest')}" \
                    if taken is not None else "being recorded by another process"
                raise BoardError(f"{record.board}: the entry name {record.entry!r} is taken "
                                 f"({held}); choose another --name")
            k += 1
            record = replace(record, entry=f"{base}-{k}")
        run = self.client.create_run(exp.experiment_id, tags=record.tags(),
                                     run_name=record.entry)
        rid = run.info.run_id
        try:
            from mlflow.entities import Metric, Param

            flat = {**{k: v for k, v in asdict(record).items() if k != "extra"},
                    **params}
            self.client.log_batch(rid, params=[Param(k, str(v)[:6000]) for k, v in
                                               flat.items() if v is not None],
                                  metrics=[Metric(k, float(v), 0, 0) for k, v in
                                           metrics.items() if v is not None])
            with tempfile.TemporaryDirectory() as tmp:
                path = os.path.join(tmp, "scores.json")
                with open(path, "w") as f:
                    json.dump(scores, f, indent=1, default=float)
                self.client.log_artifact(rid, path)
                for name, src in dict(files).items():
                    self.client.log_artifact(rid, src, name)
            self.client.set_terminated(rid, "FINISHED")
        except BaseException:
            self.client.set_terminated(rid, "FAILED")
            self.client.delete_run(rid)  # a half entry never ranks, nor holds its name
            claim = self.client.get_experiment_by_name(_claim_name(record.board, record.entry))
            if claim is not None:
                self._release(claim)
            raise
        return Recorded(rid, True, record.entry,
                        {k: float(v) for k, v in metrics.items() if v is not None})

    def scores(self, run) -> dict[str, Any]:
        path = self.client.download_artifacts(run.info.run_id, "scores.json",
                                              tempfile.mkdtemp(prefix="armfm-scores-"))
        with open(path) as f:
            return json.load(f)


def policy_order_key(success_iqm: float | None, scores: dict) -> tuple[float, ...]:
    """What a policy board sorts by, best highest: success IQM, then (for equal IQMs) mean
    success, mean env return, and the mean share of LARM states reached, from the entry's
    raw score matrices. Entries with equal keys share a rank."""
    import numpy as np

    def mean(name: str) -> float:
        values = scores.get(name)
        return float(np.mean(values)) if values else float("-inf")

    # progress: {task: {LARM state: share of episodes that reached it}}
    progress = [float(np.mean(list(shares.values())))
                for shares in (scores.get("progress") or {}).values() if shares]
    return (float("-inf") if success_iqm is None else round(float(success_iqm), 6),
            round(mean("success"), 6), round(mean("return_env"), 6),
            round(float(np.mean(progress)), 6) if progress else float("-inf"))


class Figures(str):
    """A cell shown as one text whose numbers an export keeps apart: CSV and JSON give each
    of ``fields`` (header -> number) a column of its own."""

    fields: dict[str, float]

    def __new__(cls, text: str, fields: dict[str, float]):
        cell = super().__new__(cls, text)
        cell.fields = fields
        return cell


def _interval_cell(low: float, high: float, digits: int) -> Figures:
    return Figures(f"[{low:.{digits}f}, {high:.{digits}f}]", {"CI low": low, "CI high": high})


def _mean_sd_cell(metrics: dict, split: str) -> str:
    """``0.342 ± 0.021 (3)``; ``-`` for an entry recorded before boards kept it."""
    mean = metrics.get(names.policy(split, "success", "mean"))
    if mean is None:
        return "-"
    sd = metrics.get(names.policy(split, "success", "sd"), 0.0)
    n = int(metrics.get(names.train_seeds(split), 1))
    return Figures(f"{mean:.3f} ± {sd:.3f} ({n})", {"mean": mean, "sd": sd, "n": n})


def _training_cell(metrics: dict) -> str:
    """``0.612 ± 0.040``: the training episodes' success, labelled apart from the evaluation;
    ``-`` for a submission (the harness did not watch it train) or an older entry."""
    mean = metrics.get(names.training_success("mean"))
    if mean is None:
        return "-"
    sd = metrics.get(names.training_success("sd"), 0.0)
    return Figures(f"{mean:.3f} ± {sd:.3f}",
                   {"training success mean": mean, "training success sd": sd})


def _improvement(here: dict, below: dict) -> str:
    """P(an entry > the next one down) from their kept score matrices, over like rows: their
    training seeds where both have two or more (methods), their evaluation seeds where both
    are one policy (two fixed artifacts); ``""`` where one has no matrix or they differ."""
    from harness.eval.rollout import EvalResult, by_training_seed
    from harness.eval.stats import probability_of_improvement

    if not (here.get("success") and below.get("success")):
        return ""
    stride = EvalResult.SEED_STRIDE
    seeds = [len({s // stride for s in m.get("seeds", [])}) for m in (here, below)]
    if min(seeds) >= 2:
        x, y = (by_training_seed(m["success"], m["seeds"], stride) for m in (here, below))
    elif max(seeds) <= 1:
        x, y = here["success"], below["success"]
    else:
        return "n/a (seeds differ)"
    return f"{probability_of_improvement(x, y).point:.2f}"


def ranked(store: Store, board: str) -> tuple[list[str], list[list[Any]]]:
    """(columns, rows) of ``board``, best first. Policy boards rank by the IQM of success on
    the held-out split (train when there is none), with its interval and the probability that
    each entry beats the next one down; correctness boards by the fully-correct rate."""
    from harness.eval.stats import StatsError, over_label

    nan = float("nan")
    runs = [r for r in store.entries(board) if r.info.status == "FINISHED"]
    if not runs:
        raise BoardError(f"board {board!r} has no entries at {store.uri} (boards there: "
                         f"{', '.join(store.boards()) or 'none'})")
    kind = board.split("/")[0]
    if kind == "policy":
        split = names.board_split(r.data.metrics for r in runs)
        key = names.policy(split, "success")
        matrices = {r.info.run_id: store.scores(r).get(split, {}) for r in runs}
        order = {rid: policy_order_key(m.get(key), matrices[rid]) for rid, m in
                 ((r.info.run_id, r.data.metrics) for r in runs)}
        runs.sort(key=lambda r: order[r.info.run_id], reverse=True)
        cols = ["rank", "entry", "algo", "variant", "fm", "source", f"{split} success IQM",
                "95% CI", "interval over", "mean ± sd (seeds)", "return IQM", "episodes",
                "P(> next)", "eval epsilon", "training episodes' success (last tenth)"]
        rows = []
        for i, r in enumerate(runs):
            m, t = r.data.metrics, r.data.tags
            poi = ""
            if i + 1 < len(runs):
                try:
                    poi = _improvement(matrices[r.info.run_id],
                                       matrices[runs[i + 1].info.run_id])
                except StatsError:
                    poi = "n/a"
            # Entries whose whole key is equal share a rank (1, 1, 3: competition ranking).
            rank = rows[-1][0] if i and order[r.info.run_id] == order[runs[i - 1].info.run_id] \
                else i + 1
            rows.append([rank, t.get("entry"), t.get("algo"), t.get("variant"), t.get("fm"),
                         t.get("source"), f"{m.get(key, float('nan')):.3f}",
                         _interval_cell(m.get(names.policy(split, "success", "low"), nan),
                                        m.get(names.policy(split, "success", "high"), nan), 3),
                         over_label(*names.interval_over(m, split)),
                         _mean_sd_cell(m, split),
                         f"{m.get(names.policy(split, 'return_env'), nan):.3f}",
                         int(m.get(names.episodes(split), 0)), poi,
                         t.get("extra.eval_epsilon", "0"), _training_cell(m)])
        # How entries were evaluated and how their training ended: shown where any entry
        # says more than the default (greedy, no training episodes seen), so a board of
        # greedy submissions keeps its width
        for col, default in (("training episodes' success (last tenth)", "-"),
                             ("eval epsilon", "0")):
            i = cols.index(col)
            if all(r[i] == default for r in rows):
                cols.pop(i)
                for r in rows:
                    r.pop(i)
        return cols, rows
    runs.sort(key=lambda r: (-r.data.metrics.get(names.check("fully_correct"), -1),
                             -r.data.metrics.get(names.check("structure"), -1)))
    cols = ["rank", "fm", "family", "size (B)", "tasks", "parses", "verifies", "structure",
            "labeling", "fully correct", "95% CI", "judge kappa"]
    rows = []
    for i, r in enumerate(runs):
        m, t = r.data.metrics, r.data.tags
        kappa = m.get(names.judge("fully_correct", "kappa"))
        rows.append([i + 1, t.get("entry"), t.get("family"), t.get("size_b"),
                     int(m.get("tasks", 0)),
                     *(f"{m.get(names.check(c), nan):.2f}" for c in
                       ("parses", "verifies", "structure", "labeling", "fully_correct")),
                     _interval_cell(m.get(names.check("fully_correct", "low"), nan),
                                    m.get(names.check("fully_correct", "high"), nan), 2),
                     "" if kappa is None else f"{kappa:.2f}"])
    return cols, rows


#: A standalone HTML page's style: readable in any browser, nothing fetched.
HTML_STYLE = ("body{font-family:system-ui,sans-serif;margin:2em}"
              "table{border-collapse:collapse}caption{font-weight:bold;margin:.5em}"
              "th,td{border:1px solid #ccc;padding:.3em .6em;text-align:left}"
              "th{background:#f3f3f3}tr:nth-child(even){background:#fafafa}")
FORMATS = ("table", "md", "html", "csv", "json")


def _number(value):
    """A cell's text as a number where it is one; a missing or non-finite figure is None (an
    export's empty cell: JSON has no NaN)."""
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return value
        if math.isfinite(number) and number.is_integer() and "." not in value:
            return int(number)
        value = number
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def exported(cols: Sequence[str], rows: Sequence[Sequence[Any]]) -> tuple[list[str], list[list]]:
    """Columns and rows for a data export: a :class:`Figures` column becomes one column per
    number it holds, and number-like text becomes a number."""
    wide = [next((list(r[i].fields) for r in rows if isinstance(r[i], Figures)), None)
            for i in range(len(cols))]
    head = [name for c, fields in zip(cols, wide) for name in (fields or [c])]
    out = []
    for row in rows:
        line = []
        for cell, fields in zip(row, wide):
            if fields:
                values = cell.fields if isinstance(cell, Figures) else {}
                line += [_number(values.get(f)) for f in fields]
            else:
                line.append(_number(cell))
        out.append(line)
    return head, out


def render(cols: Sequence[str], rows: Sequence[Sequence[Any]], fmt: str, title: str = "",
           width: int | None = None) -> str:
    """``table`` (rich, for a terminal ``width`` wide: the terminal's by default; the entry
    column is never cut), ``md``, ``html`` (a standalone page), ``csv`` or ``json`` (numbers
    in columns of their own: :func:`exported`)."""
    import csv
    import html
    import io
    import json

    cells = [[("" if c is None else str(c)) for c in row] for row in rows]
    if fmt in ("csv", "json"):
        head, data = exported(cols, rows)
        if fmt == "json":
            return json.dumps({"board": title, "rows": [dict(zip(head, r)) for r in data]},
                              indent=1, allow_nan=False, default=str) + "\n"
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(head)
        writer.writerows(["" if v is None else v for v in r] for r in data)
        return buf.getvalue()
    if fmt == "md":
        esc = [[c.replace("|", "\\|") for c in row] for row in cells]
        lines = [f"| {' | '.join(cols)} |", f"|{'---|' * len(cols)}"]
        lines += [f"| {' | '.join(row)} |" for row in esc]
        return (f"### {title}\n\n" if title else "") + "\n".join(lines) + "\n"
    if fmt == "html":
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                       for row in cells)
        cap = f"<caption>{html.escape(title)}</caption>" if title else ""
        return (f"<!doctype html>\n<html><head><meta charset=\"utf-8\">"
                f"<title>{html.escape(title or 'leaderboard')}</title>"
                f"<style>{HTML_STYLE}</style></head><body>\n"
                f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>\n"
                "</body></html>\n")
    if fmt == "table":
        from rich.console import Console
        from rich.table import Table

        table = Table(title=title or None)
        for i, c in enumerate(cols):  # a column no narrower than its longest word (to 24)
            words = [len(w) for row in cells for w in row[i].split()] or [0]
            whole = c in ("entry", "fm")  # the name a reader looks for is never cut
            table.add_column(c, min_width=max(words) if whole else min(24, max(words)),
                             no_wrap=whole)
        for row in cells:
            table.add_row(*row)
        buf = io.StringIO()
        Console(file=buf, width=width or shutil.get_terminal_size((160, 24)).columns,
                color_system=None).print(table)
        return buf.getvalue()
    raise BoardError(f"--format {fmt}: use {', '.join(FORMATS)}")
