"""ReAct: a foundation model as the agent (``harness evaluate --agent react --fm F``).

The paper's LLM-as-agent baseline (Yao et al. 2023, as BALROG runs it on BabyAI): at every step
the FM reads the mission and a text rendering of what the agent sees (the family's
:meth:`~harness.families.base.Family.describe`), writes one thought, then one action from the
env's action set. The answer is decoded under a grammar (a regex where the backend has only
that), so with the embedded model or vLLM it is always a legal action; a backend without
either (a plain OpenAI server) may answer something else, which is counted as an invalid
answer and played as the no-op action, as BALROG does.

The agent runs on the same episodes as a policy evaluation (the same env seeds per task and
evaluation seed, :func:`harness.eval.rollout._episodes`), so its success sits on the same
policy board (entry ``react/<fm>``), next to the trained policies. Tokens and wall time are
counted per episode.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .rollout import EvalError, EvalResult, TaskResult, _episodes, _states

SYSTEM = """\
You are an agent in a grid world ({title}). {environment_line}
Each turn you get the mission and what you see, and you answer in exactly two lines:
Thought: <one short sentence about what to do next>
Action: <one of: {actions}>
The actions: {glossary}."""
HISTORY = 4  # the last actions shown back to the model
THOUGHT_CHARS = 160
MAX_TOKENS = 96


@dataclass
class ReActStats:
    """What the agent cost: per episode, in the order episodes ran."""

    prompt_tokens: list[int] = field(default_factory=list)
    completion_tokens: list[int] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    invalid: int = 0  # answers with no legal action (only without a grammar or regex)

    def summary(self) -> dict[str, float]:
        n = max(1, len(self.seconds))
        return {"episodes": len(self.seconds),
                "tokens_per_episode": (sum(self.prompt_tokens) + sum(self.completion_tokens)) / n,
                "completion_tokens_per_episode": sum(self.completion_tokens) / n,
                "seconds_per_episode": sum(self.seconds) / n,
                "seconds_per_step": sum(self.seconds) / max(1, sum(self.steps)),
                "invalid_answers": float(self.invalid)}


def action_grammar(actions: Sequence[str]) -> str:
    """GBNF: one thought line, then ``Action:`` and one of ``actions``."""
    names = " | ".join(f'"{a}"' for a in actions)
    return (f'root ::= "Thought: " thought "\\nAction: " action\n'
            f'thought ::= [^\\n]{{1,{THOUGHT_CHARS}}}\n'
            f'action ::= {names}\n')


def action_regex(actions: Sequence[str]) -> str:
    return (f"Thought: [^\\n]{{1,{THOUGHT_CHARS}}}\\nAction: ("
            + "|".join(re.escape(a) for a in actions) + ")")


def parse_action(text: str, actions: Sequence[str]) -> int | None:
    """The index of the action the answer's last ``Action:`` line names, or None."""
    found = re.findall(r"Action:\s*([a-z_ ]+)", text)
    if not found:
        return None
    word = found[-1].strip()
    return actions.index(word) if word in actions else None


class ReActAgent:
    """Acts in ``env`` (a product env of a family with a text rendering) through ``backend``;
    shaped like a loaded policy (``act(obs, rng)``), so the policy rollout loop drives it."""

    def __init__(self, backend, family, env, seed: int = 0, temperature: float = 0.0):
        from llm_serving.base import Constraint

        self.backend, self.family, self.env = backend, family, env
        self.actions = list(family.react_actions)
        self.seed, self.temperature = seed, temperature
        kinds = getattr(backend, "constraints", frozenset())
        self.constraint = (Constraint("grammar", action_grammar(self.actions))
                           if "grammar" in kinds else
                           Constraint("regex", action_regex(self.actions))
                           if "regex" in kinds else None)
        self.system = SYSTEM.format(
            title=family.title, environment_line=family.react_environment,
            actions=", ".join(self.actions), glossary=family.react_glossary)
        self.stats = ReActStats()
        self._history: list[str] = []
        self.transcript: list[tuple[str, str]] = []  # (prompt, answer) of every step
        self._episode = None  # [prompt tokens, completion tokens, seconds, steps]

    def _prompt(self) -> str:
        unwrapped = self.env.unwrapped
        recent = ", ".join(self._history[-HISTORY:]) or "none yet"
        return (f"Mission: {unwrapped.mission}\n"
                f"Step {unwrapped.step_count}. {self.family.describe(unwrapped)}\n"
                f"Your last actions: {recent}.")

    def act(self, obs: Any, rng: np.random.Generator) -> np.ndarray:
        from llm_serving.base import chat

        if self.env.unwrapped.step_count == 0:  # a new episode
            self.end_episode()
            self._history, self._episode = [], [0, 0, 0.0, 0]
        prompt = self._prompt()
        request = chat(("system", self.system), ("user", prompt),
                       max_tokens=MAX_TOKENS, temperature=self.temperature,
                       seed=int(rng.integers(1 << 31)), constraint=self.constraint,
                       stop=("\n\n",))
        t0 = time.perf_counter()
        completion = self.backend.generate([request])[0]
        self._episode[2] += time.perf_counter() - t0
        self._episode[0] += completion.prompt_tokens
        self._episode[1] += completion.completion_tokens
        self._episode[3] += 1
        self.transcript.append((prompt, completion.text))
        index = parse_action(completion.text, self.actions)
        if index is None:
            self.stats.invalid += 1
            index = self.actions.index(self.family.react_noop)
        self._history.append(self.actions[index])
        return np.array([index])

    def end_episode(self) -> None:
        if self._episode is not None:
            for part, value in zip((self.stats.prompt_tokens, self.stats.completion_tokens,
                                    self.stats.seconds, self.stats.steps), self._episode):
                part.append(value)
            self._episode = None


def agent_digest(model_record: dict, family) -> str:
    """What names one ReAct agent: its model, prompt, action set, decoding and settings."""
    import hashlib
    import json

    agent = {"model": model_record, "system": SYSTEM, "actions": list(family.react_actions),
             "grammar": action_grammar(family.react_actions), "history": HISTORY,
             "max_tokens": MAX_TOKENS, "temperature": 0.0}
    return hashlib.sha256(json.dumps(agent, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class ReActSpec:
    """What the policy board reads of an entry's spec, for a ReAct agent."""

    larms: str
    fm: str
    algo: str = "react"
    variant: str = "baseline"  # it sees the mission only: no z_u, no machine reward
    fusion: str = "none"
    seed: int | None = None
    steps: int | None = None
    crm: bool = False
    shaping: str = "none"
    embedder: str = "none"
    intrinsic: str = "none"
    reward: str = "env"
    overrides: dict = field(default_factory=dict)


def evaluate_react(fm: str, taskset: str, split: str | None = None, larms: str = "reference",
                   seeds: Sequence[int] = (0, 1, 2), episodes: int = 10,
                   tasks: Sequence[str] = (), max_steps: int | None = None,
                   models: Sequence[str] = (), progress: bool = True, backend=None,
                   agents: list | None = None) -> tuple[EvalResult, ReActStats]:
    """The ReAct agent on ``split`` of ``taskset`` with the FM ``fm`` (a registered model;
    ``backend`` instead, when the caller has one open), in this process, one episode at a
    time. The LARMs only score progress (LARM states reached): the agent never sees them.
    ``agents``: a list that gets each (task, seed)'s :class:`ReActAgent` (its transcript)."""
    from harness import families
    from harness.progress import progress_bar
    from harness.rl.envs import product_env
    from llm_serving.base import FMError
    from llm_serving.registry import get_model, make_backend

    from .rollout import split_pairs

    if episodes < 1 or not seeds:
        raise EvalError("--episodes must be at least 1 and --seeds not empty")
    ts, split, pairs = split_pairs(taskset, split, larms, tasks)
    family = families.get(ts.tasks[0].family)
    if not family.react_actions:
        raise EvalError(f"--agent react on {ts.name}: {family.title} has no text rendering of "
                        "its observations for an FM to read (MiniGrid and BabyAI have one)")
    own = backend is None
    if own:
        try:
            spec = get_model(fm, models)
            if spec.backend == "reference":
                raise EvalError("--agent react --fm reference: the reference compiler writes "
                                "LARMs, it cannot act; name a served or embedded model")
            backend = make_backend(spec)
        except FMError as e:
            raise EvalError(f"--fm {fm}: {e}") from None
    stats, done = ReActStats(), []
    try:
        with progress_bar(f"react/{fm} on {ts.name}/{split}", len(pairs) * len(seeds),
                          progress) as bar:
            for s, (task, larm, src) in pairs:
                for seed in seeds:
                    result = TaskResult(task.id, s, seed, states=_states(larm))
                    env = product_env(task, _NoEmbedder(), "baseline", larm, src)
                    agent = ReActAgent(backend, family, env, seed=seed)
                    agent.stats = stats
                    try:
                        _episodes(agent, env, result, seed, episodes, max_steps)
                    except FMError as e:
                        raise EvalError(f"--fm {fm}, task {task.id}, seed {seed}: {e}") from None
                    agent.end_episode()
                    done.append(result)
                    if agents is not None:
                        agents.append(agent)
                    bar.advance()
    finally:
        if own:
            backend.close()
    return EvalResult(f"react/{fm}", ts.name, split, done), stats


class _NoEmbedder:
    """The product env's embedder for an agent that never reads z_u (variant baseline)."""

    def embed(self, texts):
        return np.zeros((len(texts), 1), np.float32)
