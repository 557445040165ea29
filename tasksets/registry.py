"""The task-set registry: YAML files in this folder, loaded by name.

What varies between tasks is data (lm-evaluation-harness style): each task has an id, a family
(``minigrid``, ``xland``, ``metaworld``), env arguments, a mission text, a formal specification,
a reference LARM with labeling functions, and a split (``train`` / ``held-out``). MiniGrid and
Meta-World reference machines are files under ``reference/``; XLand tasks point at a ruleset in
a benchmark file and their mission, specification and reference LARM are derived from it.

Paths in a YAML file are relative to this folder; ``$XLAND_MINIGRID_DATA`` (default
``~/.xland_minigrid``) is where official XLand benchmark files are looked up.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import yaml

from harness import families, safe_yaml
from harness.envs.xland_rules import Ruleset, RulesetError, benchmark_arrays, read_benchmark
from harness.errors import HarnessError
from harness.families import Family, TaskReader
from harness.larm.model import LARM
from harness.larm.text import LARMParseError

HERE = os.path.dirname(os.path.abspath(__file__))
SPLITS = ("train", "held-out")
#: Official upstream files: name -> file name in $XLAND_MINIGRID_DATA (as xminigrid stores it).
OFFICIAL = {"trivial-21k": "trivial_21k", "small-1m": "small_1m_v3",
            "medium-1m": "medium_1m_v3", "medium-3m": "medium_3m_v3", "high-1m": "high_1m_v3",
            "high-3m": "high_3m_v3"}


class TaskSetError(HarnessError, ValueError):
    """A task set that cannot be loaded; the message names the file and the task."""


@dataclass(frozen=True)
class Reference:
    larm: LARM
    labeling_source: str


@dataclass(frozen=True)
class Task:
    id: str
    family: str
    env: str
    split: str
    mission: str
    spec: dict[str, Any]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    larm_path: str | None = None  # minigrid / metaworld
    labels_path: str | None = None
    ruleset: Ruleset | None = None  # xland
    where: str = ""  # "file, task id" for messages

    @property
    def kind(self) -> Family:
        """The task's :class:`harness.families.Family` (``family`` is its name)."""
        return families.get(self.family)

    @property
    def api(self) -> str:
        """The env-API text a labeling-function prompt needs for this family."""
        return self.kind.api()

    def reference(self) -> Reference:
        """The reference LARM and its labeling source (compiled for XLand)."""
        try:
            return Reference(*self.kind.reference(self))
        except (OSError, LARMParseError) as e:
            raise TaskSetError(f"{self.where}: reference LARM: {e}") from None

    def make_env(self, **overrides: Any):
        """The bare environment (no LARM): gymnasium Env for MiniGrid, Meta-World and one
        XLand task (use :class:`harness.envs.xland.XLandVectorEnv` for many)."""
        return self.kind.make_env(self, **{**self.env_kwargs, **overrides})

    def samples(self, n: int = 16, seed: int = 0) -> list[tuple]:
        """Labeling inputs from the task's own env along random walks, as the product MDP
        passes them (``(env,)``, ``(obs, info)``, ``(state,)``: the family says)."""
        return self.kind.samples(self, n, seed)

    def labeling(self, source: str | None = None, events: Sequence[str] | None = None):
        """Admitted labeling functions (the reference ones by default) under this family's
        sandbox policy; any error is a :class:`TaskSetError` naming the task and function."""
        from harness.larm.diagnostics import has_errors
        from harness.larm.labeling import load_labeling

        if source is None or events is None:
            ref = self.reference()
            source = ref.labeling_source if source is None else source
            events = ref.larm.events if events is None else events
        lab = load_labeling(source, events, self.kind.policy)
        if has_errors(lab.diagnostics):
            raise TaskSetError(f"{self.where}: labeling functions: " + "; ".join(
                f"{d.code}: {d.message}" for d in lab.diagnostics if d.severity == "error"))
        return lab

    def make_product_env(self, embedder, variant: str = "full", larm: LARM | None = None,
                         labeling_source: str | None = None, all_labels: bool = False,
                         shaping_gamma: float | None = None, **env_overrides: Any):
        """The product MDP for this task: its env wrapped with a LARM (the reference one by
        default, or a generated ``larm`` with its ``labeling_source``), z_u from ``embedder``;
        ``all_labels``: every event labeled at every step; ``shaping_gamma``: R_RM as
        potential-based shaping at that discount (both ``LARMWrapper``)."""
        from harness.envs import product
        from harness.larm.embeddings import instruction_embeddings

        if larm is None:
            larm = self.reference().larm
        lab = self.labeling(labeling_source, larm.events)
        if set(larm.events) - set(lab.names):
            raise TaskSetError(f"{self.where}: no labeling function for "
                               f"{', '.join(sorted(set(larm.events) - set(lab.names)))}")
        return product.LARMWrapper(self.make_env(**env_overrides), larm, lab,
                                   instruction_embeddings(larm, embedder), task_id=self.id,
                                   variant=variant, label_args=self.kind.label_args(),
                                   success=self.kind.success(), all_labels=all_labels,
                                   shaping_gamma=shaping_gamma)


@dataclass(frozen=True)
class TaskSet:
    name: str
    description: str
    tasks: tuple[Task, ...]
    path: str

    def split(self, split: str) -> tuple[Task, ...]:
        if split not in SPLITS:
            raise TaskSetError(f"{self.name}: unknown split {split!r}; use {', '.join(SPLITS)}")
        return tuple(t for t in self.tasks if t.split == split)

    def task(self, task_id: str) -> Task:
        for t in self.tasks:
            if t.id == task_id:
                return t
        raise TaskSetError(f"{self.name}: no task {task_id!r}; it has "
                           f"{', '.join(t.id for t in self.tasks[:8])}"
                           f"{' ...' if len(self.tasks) > 8 else ''}")


def list_tasksets() -> list[str]:
    return sorted(f[:-5] for f in os.listdir(HERE) if f.endswith(".yaml"))


def load_taskset(name_or_path: str) -> TaskSet:
    """A registered set by name (``xland-10``) or a YAML file by path."""
    path = name_or_path if name_or_path.endswith((".yaml", ".yml")) else \
        os.path.join(HERE, f"{name_or_path}.yaml")
    if not os.path.exists(path):
        raise TaskSetError(f"unknown task set {name_or_path!r}; registered: "
                           f"{', '.join(list_tasksets())}")
    return _load(os.path.abspath(path))


#: A task-set file's size bound; its aliases are bounded by what they expand to
#: (:mod:`harness.safe_yaml`): a 541-byte "billion laughs" file is cheap to load but explodes
#: once walked.
MAX_YAML_BYTES = 1 << 20


def _read_yaml(path: str) -> Any:
    try:
        if os.path.getsize(path) > MAX_YAML_BYTES:
            raise TaskSetError(f"{path}: {os.path.getsize(path):,} bytes; a task-set file has "
                               f"at most {MAX_YAML_BYTES:,}")
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
        return safe_yaml.load(text)
    except IsADirectoryError:
        raise TaskSetError(f"{path}: is a folder, not a task-set file") from None
    except UnicodeDecodeError as e:
        raise TaskSetError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise TaskSetError(f"{path}: cannot read ({e.strerror})") from None
    except RecursionError:
        raise TaskSetError(f"{path}: not a task set: nested too deeply") from None
    except yaml.YAMLError as e:
        raise TaskSetError(f"{path}: not valid YAML: {e}") from None


#: key -> (accepted types, what the message says): the task-set schema, checked in one place
#: for the file's top level and for every task.
SCHEMA: dict[str, tuple[tuple[type, ...], str]] = {
    "name": ((str,), "a name"), "description": ((str,), "text"),
    "family": ((str,), "a family name"), "env": ((str,), "an env id"),
    "benchmark": ((str,), "a file name or official:NAME"), "split": ((str,), "a split name"),
    "id_prefix": ((str,), "text"), "tasks": ((list,), "a list of tasks"),
    "ruleset_range": ((list,), "[start, stop] (two integers)"),
    "id": ((str, int), "a name"), "mission": ((str,), "text"), "spec": ((dict,), "a mapping"),
    "env_kwargs": ((dict,), "a mapping"), "larm": ((str,), "a file name"),
    "labels": ((str,), "a file name"), "ruleset": ((int,), "an index into the benchmark"),
}


def _check_types(data: dict, where: str) -> None:
    """Every key of one mapping against SCHEMA; all its problems in one message."""
    problems = []
    for key, value in data.items():
        if key in SCHEMA and value is not None:
            types, what = SCHEMA[key]
            if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
                problems.append(f"{key!r} must be {what}, not {type(value).__name__} "
                                f"{str(value)[:40]!r}")
    if problems:
        raise TaskSetError(f"{where}: " + "; ".join(problems))


@functools.lru_cache(maxsize=32)
def _load(path: str) -> TaskSet:
    data = _read_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get("tasks"), list):
        raise TaskSetError(f"{path}: expected a mapping with name, description and a list of "
                           "tasks")
    _check_types(data, path)
    name = str(data.get("name") or os.path.basename(path)[:-5])
    base = os.path.dirname(path)
    entries = _expand(data, path)
    tasks, seen = [], set()
    benchmarks: dict[str, Any] = {}
    for i, entry in enumerate(entries):
        where = f"{path}, task {entry.get('id', i) if isinstance(entry, dict) else i}"
        task = _task(entry, data, base, where, benchmarks)
        if task.id in seen:
            raise TaskSetError(f"{where}: duplicate task id {task.id!r}")
        seen.add(task.id)
        tasks.append(task)
    return TaskSet(name, str(data.get("description", "")).strip(), tuple(tasks), path)


def _expand(data: dict, path: str) -> list:
    """Tasks, plus ``ruleset_range: [start, stop]`` shorthand for large XLand sets."""
    entries = list(data["tasks"])
    if "ruleset_range" in data:
        bounds = data["ruleset_range"]
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(
                isinstance(b, int) and not isinstance(b, bool) and b >= 0 for b in bounds)
                and bounds[1] - bounds[0] <= 1_000_000):
            raise TaskSetError(f"{path}: 'ruleset_range' must be [start, stop], two "
                               f"integers >= 0 at most 1,000,000 apart, not {bounds!r:.60}")
        start, stop = bounds
        prefix = data.get("id_prefix", "xland")
        entries += [{"id": f"{prefix}-{i}", "ruleset": i, "split": data.get("split", "train")}
                    for i in range(int(start), int(stop))]
    if not entries:
        raise TaskSetError(f"{path}: the task set has no tasks")
    return entries


def _required(entry: dict, key: str, where: str) -> Any:
    if key not in entry or entry[key] in (None, ""):
        raise TaskSetError(f"{where}: missing '{key}'")
    return entry[key]


def _file(base: str, rel: str, where: str, what: str, key: str) -> str:
    """A file a task set names, confined to the task set's own folder or to the harness's
    registered task sets (whose reference files a custom set may reuse): resolved with its
    symlinks, so neither ``../secret``, an absolute path nor a link can leave them."""
    path = os.path.join(base, rel)
    real = os.path.realpath(path)
    if not any(os.path.commonpath([real, root]) == root
               for root in (os.path.realpath(base), os.path.realpath(HERE))):
        raise TaskSetError(f"{where}: {key} {rel!r} is outside the task set's folder "
                           f"({base}); a task set may only name files beside it")
    if not os.path.isfile(real):
        raise TaskSetError(f"{where}: {what} file {rel!r} does not exist ({path})")
    return path


class _Entry(TaskReader):
    """One task-set entry as its family reads it; every error names file, task and key."""

    def __init__(self, entry: dict, data: dict, base: str, where: str, benchmarks: dict):
        self.entry, self.data, self.base, self.where = entry, data, base, where
        self.benchmarks = benchmarks

    def get(self, key: str, default: Any = None) -> Any:
        return self.entry.get(key, self.data.get(key, default))

    def required(self, key: str, inherit: bool = False) -> Any:
        return _required({key: self.get(key)} if inherit else self.entry, key, self.where)

    def file(self, key: str, what: str) -> str:
        return _file(self.base, _required(self.entry, key, self.where), self.where, what, key)

    def ruleset(self) -> Ruleset:
        return _ruleset(self.entry, self.data, self.base, self.where, self.benchmarks)

    def error(self, message: str) -> TaskSetError:
        return TaskSetError(f"{self.where}: {message}")


def _task(entry: Any, data: dict, base: str, where: str, benchmarks: dict) -> Task:
    if not isinstance(entry, dict):
        raise TaskSetError(f"{where}: a task must be a mapping, got {type(entry).__name__}")
    _check_types(entry, where)
    family = entry.get("family", data.get("family"))
    if family not in families.names():
        raise TaskSetError(f"{where}: family {family!r} is not one of "
                           f"{', '.join(families.names())}")
    task_id = str(_required(entry, "id", where))
    split = entry.get("split", "train")
    if split not in SPLITS:
        raise TaskSetError(f"{where}: split {split!r} is not one of {', '.join(SPLITS)}")
    fields = families.get(family).task_fields(entry, _Entry(entry, data, base, where,
                                                            benchmarks))
    return Task(task_id, family, split=split, env_kwargs=dict(entry.get("env_kwargs") or {}),
                where=where, **fields)


def _ruleset(entry: dict, data: dict, base: str, where: str, benchmarks: dict) -> Ruleset:
    index = _required(entry, "ruleset", where)
    if not isinstance(index, int) or isinstance(index, bool):
        raise TaskSetError(f"{where}: 'ruleset' must be an index into the benchmark file")
    bench = entry.get("benchmark", data.get("benchmark"))
    if bench is None:
        raise TaskSetError(f"{where}: missing 'benchmark' (a file here, or official:NAME)")
    path = _benchmark_path(str(bench), base, where)
    if path not in benchmarks:
        try:  # .npz, or an upstream pickle read by an unpickler that builds arrays only
            benchmarks[path] = benchmark_arrays(path)
        except RulesetError as e:
            raise TaskSetError(f"{where}: {e}") from None
    b = benchmarks[path]
    n = len(b["goals"])
    if not 0 <= index < n:
        raise TaskSetError(f"{where}: ruleset {index} out of range ({path} has {n})")
    try:
        return Ruleset.decode(b["goals"][index], b["rules"][index], b["init_tiles"][index],
                              f"{where} ({path}[{index}])")
    except (RulesetError, IndexError, ValueError, OverflowError, TypeError) as e:
        raise TaskSetError(f"{where}: {path}[{index}]: {e}") from None


def _benchmark_path(bench: str, base: str, where: str) -> str:
    if not bench.startswith("official:"):
        return _file(base, bench, where, "benchmark", "benchmark")
    name = bench[len("official:"):]
    if name not in OFFICIAL:
        raise TaskSetError(f"{where}: unknown official benchmark {name!r}; choose from "
                           f"{', '.join(OFFICIAL)}")
    data_dir = os.environ.get("XLAND_MINIGRID_DATA", os.path.expanduser("~/.xland_minigrid"))
    path = os.path.join(data_dir, OFFICIAL[name])
    if not os.path.exists(path):
        raise TaskSetError(
            f"{where}: needs the official XLand-MiniGrid benchmark {name!r}, which is not on "
            f"this machine (looked for {path}). On a machine with internet run "
            f"`python -c \"import xminigrid; xminigrid.load_benchmark('{name}')\"` (it saves "
            f"~/.xland_minigrid/{OFFICIAL[name]}), or download https://huggingface.co/datasets/"
            f"Howuhh/xland_minigrid/resolve/main/{OFFICIAL[name]}, then copy the file to "
            f"{data_dir} or set XLAND_MINIGRID_DATA to its folder. The generated sets "
            "(xland-1 ... xland-10) need no download.")
    return path


__all__ = ["Task", "TaskSet", "TaskSetError", "Reference", "load_taskset", "list_tasksets",
           "read_benchmark"]
