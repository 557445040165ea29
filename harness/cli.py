"""The ``harness`` command line. Bad input ends as a message and an exit code, never a
traceback: 0 = no error found, 1 = errors found, 2 = unusable input."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

app = typer.Typer(help="ARM-FM benchmark harness: Language-Aligned Reward Machines written by "
                       "foundation models, policies trained with RLlib, MLflow leaderboards.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False)
larm_app = typer.Typer(help="Check, summarise and draw LARM files (plaintext or JSON).",
                       no_args_is_help=True)
app.add_typer(larm_app, name="larm")
tasksets_app = typer.Typer(help="List and inspect the registered task sets (tasksets/*.yaml).",
                           no_args_is_help=True)
app.add_typer(tasksets_app, name="tasksets")

# Long paths and messages stay on one line in logs. No emoji codes: ":warning:" in a user's
# text is text. User text (names, paths, messages) goes through escape() or markup=False.
out = Console(soft_wrap=True, emoji=False)
err = Console(stderr=True, soft_wrap=True, emoji=False)
STYLE = {"error": "bold red", "warning": "yellow", "info": "dim"}


class Unusable(Exception):
    """Input the command cannot work with at all (exit 2)."""


def _read_text(path: Path, what: str, limit: int | None = None) -> str:
    """A UTF-8 file's text; ``limit`` (characters) is checked on the size before reading."""
    try:
        size = path.stat().st_size if limit is not None and path.is_file() else 0
        if size and size > 4 * limit:  # UTF-8 takes at most 4 bytes a character
            raise Unusable(f"{path}: {size:,} bytes; a {what} file has at most "
                           f"{limit:,} characters")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise Unusable(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise Unusable(f"{path}: is a folder, not a {what} file") from None
    except UnicodeDecodeError:
        raise Unusable(f"{path}: not UTF-8 text") from None
    except OSError as e:
        raise Unusable(f"{path}: cannot read ({e.strerror})") from None


def _parse(path: Path):
    """(larm or None, diagnostics): a parse error is a finding about the file, not unusable."""
    from harness.larm import LARMParseError, parse_larm, parse_larm_json
    from harness.larm.diagnostics import diagnostic
    from harness.larm.text import MAX_LARM_CHARS

    text = _read_text(path, "LARM", MAX_LARM_CHARS)
    try:
        if path.suffix == ".json" or text.lstrip().startswith("{"):
            return parse_larm_json(text, str(path)), []
        return parse_larm(text, str(path)), []
    except LARMParseError as e:
        return None, [diagnostic("parse-error", f"column {e.column}: {e.message}", e.line,
                                 column=e.column)]


@larm_app.command("check")
def larm_check(
    files: list[Path] = typer.Argument(..., help="LARM files (.rm/.txt plaintext or .json)."),
    labels: Path | None = typer.Option(None, "--labels", help="Python file with the "
                                          "labeling functions (checked against every FILE)."),
    env: str | None = typer.Option(None, "--env", help="Gymnasium env id; the labeling "
                                      "functions are also probed on states of it."),
    samples: int = typer.Option(16, min=1, max=1000, help="How many env states to probe with "
                                "--env."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead."),
) -> None:
    """Verify LARMs (and their labeling functions): print the diagnostics."""
    try:
        code = _check(files, labels, env, samples, as_json)
    except Unusable as e:
        err.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        code = 2
    raise typer.Exit(code)


def _check(files, labels, env, n_samples, as_json) -> int:
    from harness.larm.diagnostics import collapse, has_errors
    from harness.larm.labeling import MAX_SOURCE_CHARS, MINIGRID, load_labeling
    from harness.larm.verifier import verify

    if env and not labels:
        raise Unusable("--env probes labeling functions: give them with --labels FILE.py")
    source = _read_text(labels, "labeling", MAX_SOURCE_CHARS) if labels else None
    policy, samples = MINIGRID, None
    if env:
        from harness.envs.samples import UnsupportedEnvError, label_samples, policy_for

        try:
            policy, samples = policy_for(env), label_samples(env, n_samples)
        except UnsupportedEnvError as e:
            raise Unusable(str(e)) from None
    reports = []
    for path in files:
        larm, diags = _parse(path)
        if larm is not None:
            diags = verify(larm)
            if source is not None:
                lab = load_labeling(source, larm.events, policy, samples)
                diags += lab.diagnostics
        reports.append({"path": str(path), "diagnostics": diags})
    failed = any(has_errors(r["diagnostics"]) for r in reports)
    for r in reports:  # each code's first ten findings, and a count of the rest
        r["shown"], r["omitted"] = collapse(r["diagnostics"])
    if as_json:
        print(json.dumps({"ok": not failed, "files": [
            {"path": r["path"], "errors": sum(d.severity == "error" for d in r["diagnostics"]),
             "diagnostics": [d.to_dict() for d in r["shown"]], "omitted": r["omitted"]}
            for r in reports]}, indent=2))
    else:
        for r in reports:
            n_err = sum(d.severity == "error" for d in r["diagnostics"])
            head = "[bold red]FAIL[/]" if n_err else "[bold green]ok[/]"
            path = escape(r["path"])
            out.print(f"{head} {path}: {n_err} error(s), "
                      f"{sum(d.severity == 'warning' for d in r['diagnostics'])} warning(s)",
                      highlight=False)
            for d in r["shown"]:
                where = f"{path}:{d.line}" if d.line else path
                out.print(f"  {where}: [{STYLE[d.severity]}]{d.severity}[/] {escape(d.message)} "
                          f"[dim]\\[{d.code}][/]", highlight=False)
            for code, n in r["omitted"].items():
                out.print(f"  {path}: [dim]... and {n:,} more \\[{code}][/]", highlight=False)
    return 1 if failed else 0


@larm_app.command("show")
def larm_show(
    file: Path = typer.Argument(..., help="A LARM file."),
    png: Path | None = typer.Option(None, "--png", help="Write the drawing as PNG here."),
    dot: Path | None = typer.Option(None, "--dot", help="Write the drawing as DOT here."),
) -> None:
    """A readable summary of a LARM, and its drawing."""
    from harness.larm.render import RenderError, render_png, to_dot
    from harness.larm.verifier import verify

    try:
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
        if dot:
            dot.write_text(to_dot(larm, str(file.name)))
            out.print(f"wrote {escape(str(dot))}", highlight=False)
        if png:
            render_png(larm, png, str(file.name))
            out.print(f"wrote {escape(str(png))}", highlight=False)
    except Unusable as e:
        err.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        raise typer.Exit(2)
    except (RenderError, OSError) as e:
        err.print(f"[bold red]error:[/] cannot draw: {escape(str(e))}", highlight=False)
        raise typer.Exit(2)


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
        except TaskSetError as e:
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
    name: str = typer.Argument(..., help="A registered task set (see `harness tasksets list`) "
                               "or a YAML file."),
    task: str | None = typer.Option(None, "--task", help="Show only this task id."),
    larm: bool | None = typer.Option(None, "--larm/--no-larm", help="Also print the "
                                        "reference LARM and its labeling source (default: on "
                                        "with --task, off otherwise)."),
    limit: int = typer.Option(20, "--limit", min=1, help="Show at most this many tasks."),
) -> None:
    """A task set's description and its tasks: id, family, env, split and mission."""
    from harness.larm.text import write_larm
    from tasksets.registry import TaskSetError, load_taskset

    with_larm = task is not None if larm is None else larm
    try:
        ts = load_taskset(name)
        tasks = [ts.task(task)] if task is not None else list(ts.tasks)
        out.print(f"[bold]{escape(ts.name)}[/] [dim]({escape(ts.path)})[/]: {len(ts.tasks)} "
                  f"task(s), {len(ts.split('train'))} train, {len(ts.split('held-out'))} "
                  "held-out", highlight=False)
        if ts.description:
            out.print(escape(ts.description), highlight=False)
        for t in tasks[:limit]:
            out.print()
            out.print(f"[bold cyan]{escape(t.id)}[/]  family: {escape(t.family)}  env: "
                      f"{escape(t.env)}  split: {escape(t.split)}", highlight=False)
            out.print(_indent(t.mission), markup=False, highlight=False)
            if with_larm:
                ref = t.reference()
                out.print("  [bold]reference LARM:[/]")
                out.print(_indent(write_larm(ref.larm), 4), markup=False, highlight=False)
                out.print("  [bold]labeling source:[/]")
                out.print(_indent(ref.labeling_source.rstrip(), 4), markup=False,
                          highlight=False)
        if len(tasks) > limit:
            out.print(f"\n[dim]... {len(tasks) - limit} more task(s) not shown "
                      f"(--limit {len(tasks)} shows all)[/]", highlight=False)
    except TaskSetError as e:
        err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
        raise typer.Exit(2)


fms_app = typer.Typer(help="The foundation-model registry (llm_serving/models.yaml and yours).",
                      no_args_is_help=True)
app.add_typer(fms_app, name="fms")


@fms_app.command("list")
def fms_list(
    models: List[Path] = typer.Option([], "--models", help="Extra registry YAML files."),
) -> None:
    """Every registered FM: backend, family, size, where its weights or server are."""
    from llm_serving.base import FMError
    from llm_serving.registry import load_registry

    try:
        registry = load_registry([str(m) for m in models])
    except FMError as e:
        err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
        raise typer.Exit(2)
    table = Table("name", "backend", "family", "params (B)", "model / server", "GPUs x TP")
    for spec in registry.values():
        where = spec.base_url or spec.model or "-"
        table.add_row(escape(spec.name), spec.backend, escape(spec.family),
                      f"{spec.params_b:g}", escape(where),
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
    out.print(_indent(review.candidate.strip()), markup=False, highlight=False)
    try:
        answer = input("feedback for the generator (empty = NO CHANGES NEEDED): ")
    except EOFError:
        answer = ""
    return answer.strip() or "NO CHANGES NEEDED"


@app.command("generate")
def generate_cmd(
    taskset: str = typer.Option(..., "--taskset", help="A registered task set or a YAML file."),
    fm: List[str] = typer.Option(..., "--fm", help="An FM of the registry (`harness fms "
                                 "list`); repeat for several; 'reference' = the reference "
                                 "compiler."),
    rounds: int = typer.Option(3, "--rounds", min=1, help="Generator-critic rounds per phase."),
    repairs: int = typer.Option(2, "--repairs", min=0, help="Automatic-feedback retries per "
                                "round (verifier and sandbox errors), before the critic."),
    out_dir: Path = typer.Option(Path("runs/generation"), "--out", help="Artifact folder."),
    human: bool = typer.Option(False, "--human", help="Take the critic's place at this "
                               "terminal (runs in this process)."),
    split: Optional[str] = typer.Option(None, "--split", help="Only this split "
                                        "(train / held-out)."),
    task: List[str] = typer.Option([], "--task", help="Only these task ids."),
    limit: Optional[int] = typer.Option(None, "--limit", min=1, help="At most this many tasks."),
    workers: int = typer.Option(1, "--workers", min=0, help="Ray actors (model replicas); 0 = "
                                "in this process."),
    batch: int = typer.Option(4, "--batch", min=1, help="Tasks an actor runs in lockstep "
                              "(their requests reach the backend as one batch)."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address "
                                          "(default: a local Ray)."),
    seed: int = typer.Option(0, "--seed"),
    temperature: float = typer.Option(0.7, "--temperature", min=0.0),
    no_grammar: bool = typer.Option(False, "--no-grammar", help="Do not constrain decoding."),
    max_tokens: Optional[int] = typer.Option(None, "--max-tokens", min=16, help="Cap every "
                                             "answer at this many tokens."),
    models: List[Path] = typer.Option([], "--models", help="Extra registry YAML files."),
) -> None:
    """Write LARMs (machine, labeling functions, instructions) for a task set's tasks with one
    or more FMs; finished tasks are skipped, so re-running resumes."""
    from harness.generation.artifacts import ArtifactError
    from harness.generation.loop import GenerationConfig
    from harness.generation.runner import generate
    from llm_serving.base import FMError
    from tasksets.registry import TaskSetError, load_taskset

    caps = {} if max_tokens is None else {k: max_tokens for k in (
        "max_tokens_rm", "max_tokens_critic", "max_tokens_labeling", "max_tokens_instructions")}
    cfg = GenerationConfig(rounds=rounds, repairs=repairs, seed=seed, temperature=temperature,
                           constrain=not no_grammar, **caps)
    try:
        ts = load_taskset(taskset)
        tasks = list(ts.split(split) if split else ts.tasks)
        if task:
            tasks = [ts.task(t) for t in task]
        tasks = tasks[:limit]
        summaries = generate(ts, fm, str(out_dir), cfg, workers=workers, address=address,
                             batch_size=batch, human=_human_critic if human else None,
                             tasks=tasks, models=[str(m) for m in models])
    except (TaskSetError, FMError, ArtifactError) as e:
        err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
        raise typer.Exit(2)
    table = Table("FM", "written", "skipped", "verified", "invalid", "no LARM", "lost",
                  "FM s", "harness s", "wall s")
    for s in summaries:
        table.add_row(escape(s.fm), str(len(s.written)), str(len(s.skipped)),
                      str(s.statuses["verified"]), str(s.statuses["invalid"]),
                      str(s.statuses["no-larm"]), str(len(s.failed)), f"{s.fm_seconds:.1f}",
                      f"{s.harness_seconds:.1f}", f"{s.wall_seconds:.1f}")
    out.print(table)
    out.print(f"artifacts: {escape(str(out_dir))}", highlight=False)
    for s in summaries:
        for task_id, why in s.failed.items():
            err.print(f"[red]{escape(s.fm)}/{escape(task_id)}: not written: {escape(why)}[/]",
                      highlight=False)
    raise typer.Exit(1 if any(s.failed for s in summaries) else 0)


@app.command("train")
def train_cmd(
    taskset: str = typer.Option(..., "--taskset", help="A registered task set or a YAML file."),
    larms: str = typer.Option("reference", "--larms", help="'reference', or an FM's artifact "
                              "folder from `harness generate` (OUT/<fm>)."),
    algo: str = typer.Option("dqn", "--algo", help="dqn | rainbow | ppo | sac (the paper's "
                             "presets; sac is for Meta-World)."),
    variant: str = typer.Option("full", "--variant", help="full | no-rm-reward | no-embedding "
                                "| baseline."),
    steps: int = typer.Option(100_000, "--steps", min=1, help="Env steps to train for."),
    seed: int = typer.Option(0, "--seed"),
    task: List[str] = typer.Option([], "--task", help="Only these train tasks."),
    num_env_runners: Optional[int] = typer.Option(
        None, "--num-env-runners", min=0,
        help="remote env runners (default: 1 for dqn/rainbow on 2+ cores, 0 for ppo/sac)"),
    num_envs: Optional[int] = typer.Option(None, "--num-envs", min=1, help="Envs per runner."),
    num_gpus: float = typer.Option(0, "--num-gpus", min=0, help="GPUs per learner."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address."),
    out_dir: Path = typer.Option(Path("runs/train"), "--out"),
    checkpoint_every: int = typer.Option(20, "--checkpoint-every", min=1,
                                         help="Iterations between checkpoints."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint."),
    fusion: str = typer.Option("concat", "--fusion", help="concat | film (z_u and the obs)."),
    hp: List[str] = typer.Option([], "--hp", help="Override a preset value: --hp lr=3e-4."),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML of preset overrides."),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", help="MLflow store "
                                               "(default: sqlite in --out)."),
) -> None:
    """Train one embedding-conditioned policy over a task set's train split with RLlib."""
    import yaml

    from harness.rl.train import TrainConfig, TrainError, train
    from tasksets.registry import TaskSetError

    overrides: dict = {}
    try:
        if config is not None:
            loaded = yaml.safe_load(_read_text(config, "YAML")) or {}
            if not isinstance(loaded, dict):
                raise Unusable(f"{config}: expected a mapping of hyperparameters")
            overrides.update(loaded)
        for item in hp:
            key, sep, value = item.partition("=")
            if not sep:
                raise Unusable(f"--hp {item}: expected NAME=VALUE")
            overrides[key.strip()] = yaml.safe_load(value)
        cfg = TrainConfig(taskset=taskset, larms=larms, algo=algo, variant=variant, steps=steps,
                          seed=seed, tasks=list(task), num_env_runners=num_env_runners,
                          num_envs_per_env_runner=num_envs, num_gpus=num_gpus, address=address,
                          out=str(out_dir), checkpoint_every=checkpoint_every, resume=resume,
                          fusion=fusion, overrides=overrides, tracking_uri=tracking_uri)
        result = train(cfg)
    except (Unusable, TrainError, TaskSetError, yaml.YAMLError, ValueError) as e:
        err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
        raise typer.Exit(2)
    last = result["curve"][-1] if result["curve"] else {}
    out.print(f"trained {last.get('env_steps', 0):,.0f} env steps in {result['seconds']:.0f} s; "
              f"success {last.get('success', float('nan')):.2f}", highlight=False)
    out.print(f"checkpoint: {escape(str(result['checkpoint']))}", highlight=False)
    out.print(f"MLflow run {result['run_id']}", highlight=False)


def _fail(e: Exception, code: int = 2):
    err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
    raise typer.Exit(code)


def _eval_errors():
    from harness.eval.correctness import CorrectnessError
    from harness.eval.judge import JudgeError
    from harness.eval.rollout import EvalError
    from harness.eval.stats import StatsError
    from harness.pipeline import PipelineError
    from harness.rl.policy import PolicyError
    from harness.rl.train import TrainError
    from leaderboards.store import BoardError
    from llm_serving.base import FMError
    from tasksets.registry import TaskSetError

    return (EvalError, PolicyError, BoardError, TrainError, TaskSetError, StatsError,
            JudgeError, PipelineError, FMError, CorrectnessError, Unusable)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise Unusable(f"--seeds {text}: expected integers separated by commas") from None
    if not seeds:
        raise Unusable("--seeds: give at least one seed")
    return seeds


def _eval_table(ev) -> Table:
    table = Table(title=f"{ev.taskset} / {ev.split}")
    for c in ("task", "seed", "episodes", "success", "return", "RM return", "length",
              "LARM progress (share reaching each state)"):
        table.add_column(c)
    for r in ev.results:
        s = r.summary()
        table.add_row(escape(r.task_id), str(r.seed), str(s["episodes"]), f"{s['success']:.2f}",
                      f"{s['return_env']:.3f}", f"{s['return_rm']:.3f}", f"{s['length']:.0f}",
                      " ".join(f"{u}:{p:.2f}" for u, p in s["progress"].items()))
    return table


@app.command("evaluate")
def evaluate_cmd(
    policy: Path = typer.Argument(..., help="A policy folder (<run>/policy from `harness "
                                  "train`) or a training run folder."),
    taskset: Optional[str] = typer.Option(None, "--taskset", help="Default: the policy's."),
    split: str = typer.Option("held-out", "--split", help="train | held-out (zero-shot) | all"),
    larms: Optional[str] = typer.Option(None, "--larms", help="'reference' or an FM's "
                                        "artifact folder (default: the policy's)."),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Evaluation seeds, comma-separated."),
    episodes: int = typer.Option(10, "--episodes", min=1, help="Episodes per task and seed."),
    task: List[str] = typer.Option([], "--task", help="Only these tasks."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address."),
    as_json: Optional[Path] = typer.Option(None, "--json", help="Write every episode here."),
) -> None:
    """Roll a policy out on a split (held-out = zero-shot), one Ray task per task and seed:
    success, return, length and LARM progress, with the IQM of success and its 95% CI."""
    from harness.eval.rollout import evaluate
    from harness.eval.stats import iqm

    folder = policy / "policy" if (policy / "policy").is_dir() else policy
    try:
        ev = evaluate(str(folder), taskset, split, larms, _seeds(seeds), episodes, task,
                      address=address)
        est = iqm(ev.matrix("success"))
    except _eval_errors() as e:
        _fail(e)
    out.print(_eval_table(ev))
    out.print(f"success IQM {est} over {len(ev.seeds)} seeds x {len(ev.tasks)} tasks",
              highlight=False)
    if as_json:
        as_json.write_text(json.dumps(ev.to_json(), indent=1))


@app.command("correctness")
def correctness_cmd(
    taskset: str = typer.Option(..., "--taskset"),
    fm: List[str] = typer.Option(..., "--fm", help="FM names (folders under --artifacts)."),
    artifacts: Path = typer.Option(Path("runs/generation"), "--artifacts",
                                   help="`harness generate`'s --out."),
    task: List[str] = typer.Option([], "--task", help="Only these tasks."),
    judge: Optional[str] = typer.Option(None, "--judge", help="A registered FM of another "
                                        "family: the LLM-as-judge, compared by Cohen's kappa."),
    samples: int = typer.Option(48, "--samples", min=1, help="Random-walk states per task."),
    solved: int = typer.Option(3, "--solved", min=0, help="Solved episodes per task."),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
    record: bool = typer.Option(True, "--record/--no-record",
                                help="Record on the larm-correctness board."),
    as_json: Optional[Path] = typer.Option(None, "--json", help="Write every verdict here."),
    models: List[str] = typer.Option([], "--models", help="Extra model registry files."),
) -> None:
    """LARM correctness per FM against the reference LARMs: parses, verifies, structure
    (product construction, with a counterexample), labeling (on rollout states), fully
    correct; optionally the LLM judge and its agreement with these verdicts."""
    from harness.eval.correctness import assess, fm_info, rates
    from tasksets.registry import load_taskset

    try:
        ts = load_taskset(taskset)
        if not artifacts.is_dir():
            raise Unusable(f"--artifacts {artifacts}: no such folder")
        verdicts = assess(ts, fm, str(artifacts), task, samples, solved)
        agreement = {name: None for name in fm}
        if judge:
            agreement = _run_judge(ts, fm, artifacts, verdicts, judge, models)
        table = Table(title=f"LARM correctness on {ts.name}")
        for c in ("fm", "family", "tasks", "parses", "verifies", "structure", "labeling",
                  "fully correct [95% CI]", "judge kappa (fully correct)"):
            table.add_column(c)
        from leaderboards.records import record_correctness
        from leaderboards.store import Store
        store = Store(tracking_uri) if record else None
        for name in fm:
            info = fm_info(str(artifacts), name, [v.task_id for v in verdicts[name]])
            r = rates(verdicts[name])
            kappa = (agreement[name] or {}).get("fully_correct", {}).get("kappa")
            table.add_row(escape(name), escape(info.family), str(len(verdicts[name])),
                          *(f"{r[c]['rate']:.2f}" for c in ("parses", "verifies", "structure",
                                                             "labeling")),
                          f"{r['fully_correct']['rate']:.2f} [{r['fully_correct']['low']:.2f}, "
                          f"{r['fully_correct']['high']:.2f}]",
                          "-" if kappa is None else f"{kappa:.2f}")
            if store is not None:
                record_correctness(store, ts, name, info.family, info.params_b, verdicts[name],
                                   agreement[name], judge or "")
    except _eval_errors() as e:
        _fail(e)
    out.print(table)
    for name in fm:
        for v in verdicts[name]:
            if not v.fully_correct:
                first = next(iter(v.reasons.items()), ("?", ""))
                out.print(f"{escape(name)}/{escape(v.task_id)}: {first[0]}: "
                          f"{escape(first[1])}", highlight=False)
    if as_json:
        as_json.write_text(json.dumps({n: [v.to_json() for v in vs] for n, vs in
                                       verdicts.items()}, indent=1))


def _run_judge(ts, fms, artifacts, verdicts, judge, models):
    from harness.eval.correctness import fm_info
    from harness.eval.judge import agreement, check_families, run_judge
    from harness.generation.artifacts import ArtifactError, read_artifact
    from harness.larm.text import write_larm
    from llm_serving.registry import get_model, make_backend

    spec = get_model(judge, models)
    check_families(spec.family, [fm_info(str(artifacts), n, [t.id for t in ts.tasks]).family
                                 for n in fms])
    backend = make_backend(spec)
    try:
        result = {}
        for name in fms:
            items = []
            for v in verdicts[name]:
                try:
                    art = read_artifact(str(artifacts), name, v.task_id)
                except ArtifactError:
                    continue
                if art.larm is not None:
                    items.append((ts.task(v.task_id), name, write_larm(art.larm),
                                  art.labeling_source or ""))
            result[name] = agreement(verdicts[name], run_judge(backend, items))
        return result
    finally:
        backend.close()


leaderboard_app = typer.Typer(help="The MLflow leaderboards: larm-correctness/<taskset>, "
                              "policy/<taskset>.", no_args_is_help=True)
app.add_typer(leaderboard_app, name="leaderboard")


@leaderboard_app.command("show")
def leaderboard_show(
    board: str = typer.Argument(..., help="e.g. policy/xland-10 or larm-correctness/xland-1000"),
    fmt: str = typer.Option("table", "--format", help="table | md | html | csv"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri",
                                               help="Default: sqlite in runs/."),
) -> None:
    """Rank a board's entries with their 95% intervals."""
    from leaderboards.store import Store, ranked, render

    try:
        if fmt not in ("table", "md", "html", "csv"):
            raise Unusable(f"--format {fmt}: use table, md, html or csv")
        cols, rows = ranked(Store(tracking_uri, read_only=True), board)
    except _eval_errors() as e:
        _fail(e)
    text = render(cols, rows, fmt, board)
    typer.echo(text, nl=not text.endswith("\n"))


@leaderboard_app.command("list")
def leaderboard_list(tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri")) -> None:
    """The boards in the store, with their entry counts."""
    from leaderboards.store import Store

    try:
        store = Store(tracking_uri, read_only=True)
    except _eval_errors() as e:
        _fail(e)
    for board in store.boards():
        out.print(f"{board}: {len(store.entries(board))} entries", highlight=False)


@leaderboard_app.command("chart")
def leaderboard_chart(
    png: Path = typer.Option(Path("success-vs-tasks.png"), "--png"),
    board: List[str] = typer.Option([], "--board", help="Policy boards (default: all)."),
    fm: Optional[str] = typer.Option(None, "--fm"),
    algo: Optional[str] = typer.Option(None, "--algo"),
    budget: Optional[str] = typer.Option(None, "--budget", help="Entries of `harness run`."),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
) -> None:
    """The paper's bar chart: success (IQM, 95% CI) against the number of training tasks,
    one bar per variant, from the policy boards (e.g. xland-1, -3, -5, -10)."""
    from harness.eval.plots import success_vs_tasks
    from leaderboards.records import success_by_tasks
    from leaderboards.store import Store

    match = {k: v for k, v in (("fm", fm), ("algo", algo), ("extra.budget", budget)) if v}
    try:
        data = success_by_tasks(Store(tracking_uri, read_only=True), list(board) or None,
                                **match)
    except _eval_errors() as e:
        _fail(e)
    if not data:
        _fail(Unusable("no policy entries match (see `harness leaderboard list`)"))
    success_vs_tasks(data, str(png))
    for variant, per in data.items():
        out.print(f"{variant}: " + ", ".join(f"{n} tasks {e}" for n, e in sorted(per.items())),
                  highlight=False)
    out.print(f"wrote {escape(str(png))}", highlight=False)


@app.command("submit")
def submit_cmd(
    checkpoint: Path = typer.Argument(..., help="A policy folder: policy.json and "
                                      "weights.safetensors (or weights.pt, tensors only)."),
    taskset: str = typer.Option(..., "--taskset"),
    name: str = typer.Option(..., "--name", help="The entry's name on policy/<taskset>."),
    larms: str = typer.Option("reference", "--larms", help="The LARMs it is evaluated with."),
    seeds: str = typer.Option("0,1,2", "--seeds"),
    episodes: int = typer.Option(10, "--episodes", min=1),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
) -> None:
    """Evaluate a policy with the harness and record it on policy/<taskset>. Weights are
    read without running code; an entry is never overwritten; the same checkpoint twice is
    one entry."""
    from leaderboards.records import submit

    try:
        rid, created, evals = submit(str(checkpoint), taskset, name, tracking_uri, larms,
                                     _seeds(seeds), episodes)
    except _eval_errors() as e:
        _fail(e)
    if not created:
        out.print(f"already on the board as run {rid} (same checkpoint digest); nothing added",
                  highlight=False)
        return
    for ev in evals.values():
        out.print(_eval_table(ev))
    out.print(f"recorded {escape(repr(name))} on policy/{escape(taskset)}: run {rid}",
              highlight=False)


@app.command("run")
def run_cmd(
    taskset: str = typer.Option(..., "--taskset"),
    fm: str = typer.Option("reference", "--fm", help="Who writes the LARMs: 'reference' (the "
                           "reference compiler) or a registered FM (harness fms list)."),
    budget: str = typer.Option("small", "--budget", help="smoke | small | paper"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Default: runs/run/<taskset>/"
                                           "<fm>/<budget>."),
    variant: List[str] = typer.Option([], "--variant", help="Override the budget's variants."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Override env steps."),
    algo: Optional[str] = typer.Option(None, "--algo", help="Override the budget's algorithm."),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
    models: List[str] = typer.Option([], "--models", help="Extra model registry files."),
) -> None:
    """generate -> verify -> train -> zero-shot evaluation -> leaderboards, in one command."""
    from harness.pipeline import run

    try:
        summary = run(taskset, fm, budget, str(out_dir) if out_dir else None, tracking_uri,
                      tuple(variant) or None, steps, algo, tuple(models), console=out)
    except _eval_errors() as e:
        _fail(e)
    _print_summary(summary)


def _print_summary(s: dict) -> None:
    out.rule("[bold]summary")
    table = Table(title=f"{s['taskset']}: LARMs from {s['fm']}, {s['algo']}, budget {s['budget']}")
    for c in ("variant", "split", "success IQM [95% CI]", "env return", "RM return",
              "LARM states reached", "train RM return (first -> last tenth)"):
        table.add_column(c)
    for variant, row in s["variants"].items():
        first, last = row["train_return_rm"]["first_tenth"], row["train_return_rm"]["last_tenth"]
        rise = "-" if first is None else f"{first:.3f} -> {last:.3f}"
        for split in ("train", "held-out"):
            if split in row:
                e = row[split]["success"]
                table.add_row(variant, split, f"{e['point']:.3f} [{e['low']:.3f}, "
                              f"{e['high']:.3f}]", f"{row[split]['return_env']:.3f}",
                              f"{row[split]['return_rm']:.3f}",
                              f"{sum(p := list(row[split]['progress'].values())) / len(p):.2f}",
                              rise)
    out.print(table)
    c = s["correctness"]
    out.print(f"LARMs: {s['verified']} verified; fully correct {c['fully_correct']:.2f} "
              f"(structure {c['structure']:.2f}, labeling {c['labeling']:.2f})",
              highlight=False)
    if s.get("stopped"):
        out.print(f"[yellow]stopped: {escape(s['stopped'])}[/]", highlight=False)
    out.print(f"run folder: {escape(s['out'])} (summary.json, generation/, train/, plots/)",
              highlight=False)
    for p in s["plots"]:
        out.print(f"plot: {escape(p)}", highlight=False)
    out.print("boards: " + ", ".join(s["boards"]) + "  (harness leaderboard show BOARD)",
              highlight=False)
    out.print(f"MLflow UI: mlflow ui --backend-store-uri {s['tracking_uri']}", highlight=False)
    out.print(f"wall time: {s['seconds']['total']:.0f} s", highlight=False)


def _indent(text: str, n: int = 2) -> str:
    return "\n".join(" " * n + line if line else line for line in text.splitlines())


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    app()
