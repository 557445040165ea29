"""What every command shares: the app, its consoles, the one place errors are caught, and
small readers. Bad input ends as a message and an exit code, never a traceback: 0 = no error
found, 1 = errors found, 2 = unusable input. Any exception that is not a
:class:`~harness.errors.HarnessError` is a bug and keeps its traceback."""

from __future__ import annotations

import functools
import json
import os
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from harness.errors import HarnessError

#: When the command started (this module is the first the CLI imports): what a user's clock
#: says a command took.
STARTED = time.perf_counter()

# Long paths and messages stay on one line in logs. No emoji codes: ":warning:" in a user's
# text is text. User text (names, paths, messages) goes through escape() or markup=False.
out = Console(soft_wrap=True, emoji=False)
err = Console(stderr=True, soft_wrap=True, emoji=False)
STYLE = {"error": "bold red", "warning": "yellow", "info": "dim"}


class UsageError(HarnessError):
    """Input a command cannot work with at all (exit 2)."""


class HarnessGroup(TyperGroup):
    """Runs a command; a :class:`HarnessError` from any command below becomes one line on
    stderr and its exit code (this is the only place the CLI catches errors)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except HarnessError as e:
            err.print(f"[bold red]error:[/] [red]{escape(str(e))}[/]", highlight=False)
            raise typer.Exit(e.exit_code) from None


#: Help is Markdown: a docstring's lines join into paragraphs, `code` shows as code, and
#: anything in angle brackets goes in backticks (Markdown would take it for an HTML tag).
MARKUP = "markdown"


def group(help: str) -> typer.Typer:
    return typer.Typer(help=help, no_args_is_help=True, rich_markup_mode=MARKUP)


app = typer.Typer(cls=HarnessGroup,
                  help="ARM-FM benchmark harness: Language-Aligned Reward Machines written by "
                       "foundation models, policies trained with RLlib, MLflow leaderboards.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False,
                  rich_markup_mode=MARKUP,
                  context_settings={"help_option_names": ["-h", "--help"]})


def _print_version(value: bool) -> None:
    if value:
        from harness import __version__
        from harness.provenance import git_sha

        sha = git_sha()
        out.print(f"armfm-harness {__version__}" + (f" ({sha})" if sha else ""),
                  highlight=False)
        raise typer.Exit()


@app.callback()
def _options(version: bool = typer.Option(False, "--version", callback=_print_version,
                                          is_eager=True, help="Print the version and exit.")
             ) -> None:
    pass


def logs_under_runs(command):
    """A command with no run folder of its own: the third-party messages that ask nothing of
    the user (:mod:`harness.quiet`) go to ``runs/third-party.log``, not the console."""
    @functools.wraps(command)
    def quietly(*args, **kwargs):
        from harness.quiet import quiet
        from harness.runs import DEFAULT_STORE

        with quiet(os.path.abspath(DEFAULT_STORE)):
            return command(*args, **kwargs)

    return quietly


#: A config file's bound (a few options; a real one is under a kilobyte).
CONFIG_CHARS = 1 << 20


def read_text(path: Path, what: str, limit: int | None = None) -> str:
    """A UTF-8 file's text; ``limit`` (characters) is checked on the size before reading."""
    try:
        size = path.stat().st_size if limit is not None and path.is_file() else 0
        if size and size > 4 * limit:  # UTF-8 takes at most 4 bytes a character
            raise UsageError(f"{path}: {size:,} bytes; a {what} file has at most "
                             f"{limit:,} characters")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise UsageError(f"{path}: is a folder, not a {what} file") from None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: not UTF-8 text") from None
    except OSError as e:
        raise UsageError(f"{path}: cannot read ({e.strerror})") from None


def with_config(ctx, path: Path | None, options: dict, where: str) -> dict:
    """``--config FILE.yaml``: a mapping of the command's options (their parameter names,
    ``-`` or ``_``) fills those the command line left at their defaults; an unknown name or a
    file that is not a mapping is an error naming it. A repeatable option (a list) may be
    one value in the file."""
    import yaml

    from harness import safe_yaml

    if path is None:
        return options
    try:
        data = safe_yaml.load(read_text(path, "YAML", CONFIG_CHARS)) or {}
    except yaml.YAMLError as e:
        raise UsageError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: expected a mapping of {where} options")
    given = {str(k).replace("-", "_"): v for k, v in data.items()}
    unknown = sorted(k for k in given if k not in options)
    if unknown:
        raise UsageError(f"{path}: {', '.join(unknown)}: not an option of {where} (it has "
                         f"{', '.join(sorted(options))})")
    out = dict(options)
    params = {p.name: p for p in ctx.command.params}
    for name, value in given.items():
        source = ctx.get_parameter_source(name)
        if source is None or source.name == "DEFAULT":
            if isinstance(options[name], list):
                value = list(value) if isinstance(value, (list, tuple)) else \
                    [] if value is None else [value]
            out[name] = _typed(ctx, params.get(name), name, value, path)
    return out


def _typed(ctx, param, name: str, value, path: Path):
    """A config file's value through its option's own type and range (typer's ``min=``,
    ``int``, ``float``, ``bool``), as the command line's would be: one schema for both."""
    if param is None or value is None:
        return value
    if isinstance(value, dict) or (isinstance(value, bool) and param.is_bool_flag is False
                                   and not isinstance(param.default, bool)):
        raise UsageError(f"{path}: {name}: {value!r} is not a value of this option")
    try:
        return param.process_value(ctx, value)
    except typer.BadParameter as e:
        raise UsageError(f"{path}: {name}: {e.message}") from None


def seeds(text: str, flag: str = "--seeds") -> list[int]:
    try:
        out_ = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} {text}: expected integers separated by commas") from None
    if not out_:
        raise UsageError(f"{flag}: give at least one seed")
    return out_


#: --epsilon's help, for every command that evaluates a policy.
#: One help text per option that several commands take: the same name means the same thing
#: everywhere (tests/test_cli.py walks every command and holds them to it). An option whose
#: meaning is its command's own is in PER_COMMAND instead.
HELP = {
    "--address": "A Ray cluster's address (default: a local Ray).",
    "--tracking-uri": "The MLflow store (default: runs/mlflow.db, or the store that MLflow's "
                      "tracking URI variable names where it is set).",
    "--models": "Extra model registry YAML files (repeat for several).",
    "--task": "Only these task ids (repeat for several).",
    "--taskset": "A registered task set or a YAML file.",
    "--larms": "'reference', 'paper' (the paper's printed machines, as printed: `harness larm "
               "paper`), or an FM's artifact folder from `harness generate` (`OUT/<fm>`).",
    "--embedder": "phi of the instructions: the packaged MiniLM, a local model folder "
                  "(sentence transformers), or a model in the local Hugging Face cache "
                  "(nothing is downloaded; a policy's own is loaded only when named here).",
    "--seeds": "Evaluation seeds, comma-separated.",
    "--episodes": "Episodes per task and seed.",
    "--json": "Also write the whole result as JSON to this file (`-`: print it instead).",
    "--rounds": "Generator-critic rounds per phase, when an FM writes the LARMs.",
    "--repairs": "Automatic-feedback retries per round (verifier and sandbox errors), when an "
                 "FM writes the LARMs.",
    "--max-tokens": "Cap every FM answer at this many tokens.",
    "--steps": "Env steps to train for.",
    "--crm": "Counterfactual experience: replay every transition in every LARM state (dqn / "
             "rainbow / sac; variants full and no-rm-reward).",
    "--algo": "dqn | rainbow | ppo | sac (default: the task set's family's).",
    "--record": "Record the result on its board.",
    "--gamma": "The training discount: also report cycles that sum to zero but pay under it.",
    "--limit": "At most this many tasks.",
    "--samples": "Env states to probe per task.",
    "--png": "Also write the figure as PNG here.",
    "--epsilon": "A DQN / Rainbow policy acts uniformly at random with this probability. "
                 "Default: the epsilon its training ended at (its preset's epsilon_end: 0.01 "
                 "for DQN, 0.05 for Rainbow), as the field evaluates Q-learners; --greedy "
                 "for 0.",
    "--greedy": "A DQN / Rainbow policy acts greedily (evaluation epsilon 0).",
}
#: Options whose meaning is their command's: what it writes (--out), its own options
#: (--config), what its seed seeds, which split it reads or writes, and the arms and FMs of a
#: command that takes one or several. Filters of `leaderboard chart` match a board's tags.
PER_COMMAND = {"--out", "--config", "--seed", "--split", "--variant", "--fm", "--budget"}
CHART_FILTERS = {"--fm", "--algo", "--budget"}


def option(default, *names: str, **kwargs):
    """A ``typer.Option`` with the shared help text of its name (:data:`HELP`)."""
    return typer.Option(default, *names, help=HELP[names[0].split("/")[0]], **kwargs)


def write_json(path: Path | None, data) -> None:
    """``--json PATH``: the result as JSON in a file, or printed where PATH is ``-``."""
    if path is None:
        return
    text = json.dumps(data, indent=1)
    if str(path) == "-":
        print(text)
    else:
        path.write_text(text)


EPSILON_HELP, GREEDY_HELP = HELP["--epsilon"], HELP["--greedy"]


def epsilon_option(epsilon: float | None, greedy: bool) -> float | None:
    """--epsilon and --greedy as one evaluation epsilon (None: the policy's final one)."""
    if greedy and epsilon not in (None, 0.0):
        raise UsageError(f"--greedy and --epsilon {epsilon:g}: give one of them")
    return 0.0 if greedy else epsilon


def indent(text: str, n: int = 2) -> str:
    return "\n".join(" " * n + line if line else line for line in text.splitlines())


def eval_table(ev) -> Table:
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


def iqm_line(ev) -> str:
    """An evaluation's one line: the success IQM, its interval, what it is over, and where."""
    from harness.eval.stats import estimate

    est, n = estimate(ev), len(ev.tasks)
    return (f"success IQM {est} ({est.label}, {n} task{'s' * (n != 1)} of {ev.taskset}/"
            f"{ev.split}); mean {ev.matrix('success').mean():.3f}"
            + (f" (epsilon {ev.epsilon:g})" if ev.epsilon else ""))
