"""What the rest of the harness needs to know about an environment family, in one object.

A :class:`Family` is the only place where a family's name decides anything: task sets name
it (``family: xland``), and every layer above asks it instead of comparing names. Its parts:

- prompts: ``title``, ``environment`` (the RM prompt's environment section), ``actions``, and
  :meth:`api` (the labeling-function API text);
- the labeling sandbox: ``policy``, :meth:`label_args` and :meth:`success` (what the product
  MDP passes to the labeling functions, and the env's own success test);
- tasks: :meth:`task_fields` (a task-set entry's family part), :meth:`make_env`,
  :meth:`reference` (the ground-truth LARM and its labeling source);
- checks: :meth:`samples` (probe states), :meth:`solved_episode` (states along a solution),
  :meth:`extra_checks` (e.g. XLand's JAX tracing), :meth:`spec_text` (the judge's task spec);
- ReAct: ``react_actions`` and :meth:`describe` (the observation as text for an FM agent);
- RL: :meth:`rl_observation` (what the encoder reads), ``vectorized`` with :meth:`vector_env`
  (all tasks in one compiled vector env), ``algos`` (the algorithms it trains with),
  ``presets`` (an algorithm's family-specific preset), and ``budget_steps`` /
  ``budget_algo`` (per ``harness run`` budget), ``train_rates`` (measured, per algorithm).

Imports of env libraries stay inside the methods, so that a MiniGrid user never imports JAX.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from harness.errors import HarnessError
from harness.larm.labeling import SandboxPolicy


class FamilyError(HarnessError):
    """An unknown family name; the message lists the registered ones."""


class TaskReader:
    """What a family may read of one task-set entry (the task set's loader implements it:
    lookups fall back to the file's top level, and every error names file, task and key)."""

    def get(self, key: str, default: Any = None) -> Any:
        raise NotImplementedError

    def required(self, key: str, inherit: bool = False) -> Any:
        """The entry's ``key`` (or, with ``inherit``, the file's), which must be there."""
        raise NotImplementedError

    def file(self, key: str, what: str) -> str:
        """The path of a file the entry names under ``key``, confined to the task set."""
        raise NotImplementedError

    def ruleset(self):
        """The XLand ruleset the entry points at (``benchmark`` + ``ruleset``)."""
        raise NotImplementedError

    def error(self, message: str) -> Exception:
        """The task set's error for ``message``, naming file and task (for the family to
        raise)."""
        raise NotImplementedError


class Family:
    """One environment family; subclasses set the attributes and override the methods."""

    name: str = ""
    title: str = ""
    environment: str = ""
    actions: str = ""
    policy: SandboxPolicy
    vectorized: bool = False
    algos: tuple[str, ...] = ("dqn", "rainbow", "ppo")
    presets: Mapping[str, str] = {}
    budget_steps: Mapping[str, int] = {}
    budget_algo: Mapping[str, str] = {}
    #: Measured env steps a second of one run on one core per algorithm, learning included
    #: (docs/facts.md, "Training speeds"): what ``harness sweep --plan`` estimates hours from.
    train_rates: Mapping[str, float] = {}
    env_prefixes: tuple[str, ...] = ()  # env ids ``harness larm check --env`` probes
    # The ReAct agent (harness.eval.react): the action names an FM picks from, in the env's
    # action order (empty: the family has no text rendering for an FM to read), the no-op
    # played for an answer with no legal action, one line about the world, a glossary of the
    # actions, and :meth:`describe`.
    # the exploration baselines the paper compares on this family (harness run --budget paper
    # runs them beside the variants): arms "VARIANT+BONUS" (harness.pipeline.parse_arm)
    paper_baselines: tuple[str, ...] = ()
    # make_env(render_mode="rgb_array") renders frames (what --reward clip scores)
    frames: bool = False
    react_actions: tuple[str, ...] = ()
    react_noop: str = ""
    react_environment: str = ""
    react_glossary: str = ""

    def describe(self, env) -> str:
        """What the agent sees now, in words, from the unwrapped env (ReAct's observation)."""
        raise NotImplementedError(f"{self.title} has no text rendering")

    def env_samples(self, env_id: str, n: int, seed: int) -> list[tuple]:
        """Labeling inputs from ``env_id`` (one of ``env_prefixes``) along random walks."""
        raise NotImplementedError

    def api(self) -> str:
        raise NotImplementedError

    def task_fields(self, entry: Mapping[str, Any], read: TaskReader) -> dict[str, Any]:
        """``env``, ``mission``, ``spec`` and the family's own fields of a task."""
        raise NotImplementedError

    def make_env(self, task, **kwargs: Any):
        raise NotImplementedError

    def reference(self, task) -> tuple[Any, str]:
        """(reference LARM, labeling source) of ``task``."""
        raise NotImplementedError

    def label_args(self):
        raise NotImplementedError

    def success(self):
        from harness.envs.product import positive_reward_on_termination

        return positive_reward_on_termination

    def samples(self, task, n: int, seed: int) -> list[tuple]:
        raise NotImplementedError

    def solved_episode(self, task, seed: int) -> list[tuple]:
        """Labeling inputs along one solution of ``task`` (none where there is no solver)."""
        return []

    def extra_checks(self, task, larm, source: str) -> list:
        """Diagnostics beyond the sandbox's for admitted labeling functions."""
        return []

    def spec_text(self, task) -> str:
        """The task's formal specification as the judge reads it."""
        return ""

    def rl_observation(self, env):
        """The product env with the observation the RL encoders read."""
        return env

    def vector_env(self, triples, embedder, variant: str, num_envs: int, with_larm: bool):
        """A vectorized family's compiled vector env: ``num_envs`` sub-envs over the (task,
        LARM, labeling source) ``triples``, dealt in turn."""
        raise NotImplementedError

    @property
    def default_algo(self) -> str:
        """What ``harness train`` trains with when not told: its default budget's algorithm
        (``harness run --budget small``)."""
        return self.budget_algo["small"]

    def preset(self, algo: str) -> str:
        """The preset ``--algo`` means on this family."""
        return self.presets.get(algo, algo)

    def __repr__(self) -> str:
        return f"<Family {self.name}>"


def trace_diagnostics(build, error: type[Exception]) -> list:
    """The JAX tracing a vectorized family's env does (``build()`` constructs it), as
    diagnostics: a labeling function that cannot be traced is feedback for the model and
    not a crash of training."""
    from harness.larm.diagnostics import diagnostic

    try:
        build()
    except error as e:
        return [diagnostic("labeling-trace-error", str(e))]
    except Exception as e:  # noqa: BLE001 - model code reached JAX: report, never crash
        return [diagnostic("labeling-trace-error", f"{type(e).__name__}: {e}")]
    return []


_REGISTRY: dict[str, Family] = {}


def register(family: Family) -> Family:
    if family.name in _REGISTRY:
        raise FamilyError(f"family {family.name!r} is registered twice")
    _REGISTRY[family.name] = family
    return family


def get(name: str) -> Family:
    """The registered family called ``name``."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise FamilyError(f"family {name!r} is not one of {', '.join(_REGISTRY)}") from None


def for_env_id(env_id: str) -> Family:
    """The family whose env ids start like ``env_id``."""
    from harness.envs import UnsupportedEnvError

    for family in _REGISTRY.values():
        if env_id.startswith(family.env_prefixes):
            return family
    known = ", ".join(f"{p}*" for f in _REGISTRY.values() for p in f.env_prefixes)
    others = ", ".join(f.title for f in _REGISTRY.values() if not f.env_prefixes)
    raise UnsupportedEnvError(f"--env {env_id}: --env takes {known} ids; {others} labeling "
                              "functions are probed on their task sets' tasks (`harness "
                              "generate` and `harness correctness` do it)")


def label_samples(env_id: str, n: int = 16, seed: int = 0) -> list[tuple]:
    """``n`` argument tuples for the labeling functions of ``env_id``, as the hot path would
    see them, along random episodes (fresh resets included)."""
    return for_env_id(env_id).env_samples(env_id, n, seed)


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def all_families() -> Sequence[Family]:
    return tuple(_REGISTRY.values())


class FileTasks:
    """A family whose tasks name their reference LARM and labeling functions as files
    (``larm:``, ``labels:``) beside a free ``mission`` and ``spec`` (MiniGrid, Meta-World)."""

    def task_fields(self, entry: Mapping[str, Any], read: TaskReader) -> dict[str, Any]:
        return {"env": str(read.required("env", inherit=True)),
                "mission": str(read.required("mission")),
                "spec": dict(entry.get("spec") or {}),
                "larm_path": read.file("larm", "reference LARM"),
                "labels_path": read.file("labels", "labeling")}

    def reference(self, task) -> tuple[Any, str]:
        from harness.larm.text import load_larm

        larm = load_larm(task.larm_path)
        with open(task.labels_path) as f:
            return larm, f.read()
