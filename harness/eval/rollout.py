"""``harness evaluate``: roll a trained policy out on a split of a task set, as Ray tasks.

Held-out tasks are zero-shot: their LARMs come from the same source as training (the
reference compiler or the same FM's artifacts) and the policy is not trained further. Each
(task, seed) pair is one Ray task that loads the policy from its spec and weights (never a
pickle), runs ``episodes`` episodes and reports, per episode, success (the env's own), env
return, RM return, length, and which LARM states were reached. ``progress`` is the share of
episodes that reach each state.
"""

from __future__ import annotations

import logging
import os
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from harness.errors import HarnessError

logger = logging.getLogger(__name__)

SPLITS = ("train", "held-out", "all")
#: Re-runs of a rollout whose worker or node was lost, before the evaluation gives up.
RETRIES = 3


class EvalError(HarnessError, ValueError):
    """An evaluation that cannot run; the message names the task, folder or setting."""


def achievement_shares(episodes: Sequence[Sequence[str]],
                       names: Sequence[str] | None = None) -> dict[str, float]:
    """Share of ``episodes`` (each the achievements it reached) that reached each of
    ``names`` (default: every achievement any episode reached, in order of appearance)."""
    n = max(1, len(episodes))
    names = names if names is not None else dict.fromkeys(a for e in episodes for a in e)
    return {a: sum(a in e for e in episodes) / n for a in names}


@dataclass
class TaskResult:
    """One (task, seed): per-episode values in episode order."""

    task_id: str
    split: str
    seed: int
    success: list[float] = field(default_factory=list)
    return_env: list[float] = field(default_factory=list)
    return_rm: list[float] = field(default_factory=list)
    length: list[int] = field(default_factory=list)
    reached: list[list[str]] = field(default_factory=list)  # LARM states each episode reached
    states: list[str] = field(default_factory=list)  # the LARM's states, in order
    # the env's own achievements each episode reached (Craftax), whatever the LARM says
    achievements: list[list[str]] = field(default_factory=list)
    ran_on: dict = field(default_factory=dict)  # harness.cluster.where() of the rollout

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if self.success else float("nan")

    def progress(self) -> dict[str, float]:
        """Share of episodes that reached each LARM state."""
        n = max(1, len(self.reached))
        return {u: sum(u in r for r in self.reached) / n for u in self.states}

    def achieved(self) -> dict[str, float]:
        """Share of episodes that reached each env achievement (empty where the env has
        none)."""
        return achievement_shares(self.achievements)

    def summary(self) -> dict[str, Any]:
        out = {"task_id": self.task_id, "split": self.split, "seed": self.seed,
               "episodes": len(self.success), "success": self.success_rate,
               "return_env": float(np.mean(self.return_env)),
               "return_rm": float(np.mean(self.return_rm)),
               "length": float(np.mean(self.length)), "progress": self.progress()}
        if self.achievements:
            out["achievements"] = self.achieved()
        return out


def by_training_seed(rows, seeds: Sequence[int], stride: int) -> np.ndarray:
    """The rows of an evaluation matrix (one per merged seed ``train_index * stride +
    eval_seed``) averaged within each training seed: [training seeds, tasks]."""
    rows, keys = np.asarray(rows, dtype=float), [s // stride for s in seeds]
    return np.stack([rows[[i for i, k in enumerate(keys) if k == key]].mean(0)
                     for key in sorted(set(keys))])


@dataclass
class EvalResult:
    """Every (task, seed) of an evaluation. Merged over several training seeds
    (:meth:`merge`), a row's seed is ``train_index * SEED_STRIDE + eval_seed``."""

    policy: str
    taskset: str
    split: str
    results: list[TaskResult]
    epsilon: float = 0.0  # the Q-learner's evaluation epsilon (0: greedy)

    SEED_STRIDE = 1000

    @classmethod
    def merge(cls, evals: Sequence["EvalResult"]) -> "EvalResult":
        """One result over several training seeds' policies: rows become (train seed, eval
        seed)."""
        if len(evals) == 1:
            return evals[0]
        results = [replace(r, seed=k * cls.SEED_STRIDE + r.seed)
                   for k, ev in enumerate(evals) for r in ev.results]
        return cls(",".join(e.policy for e in evals), evals[0].taskset, evals[0].split,
                   results, evals[0].epsilon)

    def per_train_seed(self, metric: str = "success") -> list[float]:
        """Each training seed's mean of ``metric`` over its tasks, evaluation seeds and
        episodes (one value for one policy)."""
        return self.matrix(metric).mean(axis=1).tolist()

    @property
    def tasks(self) -> list[str]:
        return list(dict.fromkeys(r.task_id for r in self.results))

    @property
    def seeds(self) -> list[int]:
        return sorted({r.seed for r in self.results})

    @property
    def train_seeds(self) -> int:
        """How many training seeds' policies this evaluates (1 unless merged by merge())."""
        return len({s // self.SEED_STRIDE for s in self.seeds})

    def evaluation_matrix(self, metric: str = "success") -> np.ndarray:
        """[(training seed, evaluation seed), tasks] of the per-(task, seed) mean of
        ``metric``: for one policy, the rows of an evaluation interval."""
        tasks, seeds = self.tasks, self.seeds
        out = np.full((len(seeds), len(tasks)), np.nan)
        for r in self.results:
            out[seeds.index(r.seed), tasks.index(r.task_id)] = np.mean(getattr(r, metric))
        return out

    def matrix(self, metric: str = "success") -> np.ndarray:
        """[training seeds, tasks]: rliable's score matrix (runs x tasks), each entry one
        training seed's policy averaged over its evaluation seeds and episodes."""
        return by_training_seed(self.evaluation_matrix(metric), self.seeds, self.SEED_STRIDE)

    def to_json(self) -> dict[str, Any]:
        return {"policy": self.policy, "taskset": self.taskset, "split": self.split,
                "epsilon": self.epsilon, "tasks": self.tasks, "seeds": self.seeds,
                "results": [asdict(r) for r in self.results]}


def rollout(policy, pairs, table, seed: int, episodes: int,
            max_steps: int | None = None, epsilon: float = 0.0) -> list[TaskResult]:
    """``episodes`` episodes of every (split, task, LARM, labeling source) in ``pairs`` with
    one seed, a Q-learner acting epsilon-greedily with ``epsilon``; the body of one Ray task.
    A vectorized family (XLand, Craftax) runs all of them in one compiled vector env
    (compiling costs about 10 s, stepping 300 sub-envs a few ms)."""
    import torch

    from harness.cluster import where
    from harness.rl.envs import product_env, vector_train_env
    from harness.rl.policy import load_policy

    torch.set_num_threads(1)
    results = [TaskResult(task.id, split, seed, states=_states(larm), ran_on=where())
               for split, task, larm, _ in pairs]
    variant = policy.spec.variant
    if pairs[0][1].kind.vectorized:
        triples = [(task, larm, src) for _, task, larm, src in pairs]
        env = vector_train_env(triples, table, variant, episodes * len(pairs))
        pol = load_policy(policy, env.single_observation_space, env.single_action_space,
                          epsilon=epsilon)
        _vector_episodes(pol, env, results, seed, max_steps)
        return results
    for (_, task, larm, src), result in zip(pairs, results):
        env = product_env(task, table, variant, larm, src)
        pol = load_policy(policy, env.observation_space, env.action_space, epsilon=epsilon)
        _episodes(pol, env, result, seed, episodes, max_steps)
    return results


def _states(larm) -> list[str]:
    from harness.larm.runtime import compile_larm

    return list(compile_larm(larm).states)


def _record(result: TaskResult, success, return_env, return_rm, length, reached,
            achievements=None) -> None:
    if achievements is not None:
        result.achievements.append(list(achievements))
    result.success.append(float(success))
    result.return_env.append(float(return_env))
    result.return_rm.append(float(return_rm))
    result.length.append(int(length))
    result.reached.append([u for u in result.states if u in reached])


def _episodes(pol, env, result: TaskResult, seed: int, episodes: int,
              max_steps: int | None) -> None:
    rng = np.random.default_rng(seed)
    for episode in range(episodes):
        obs, info = env.reset(seed=seed * 100_003 + episode)
        if hasattr(pol, "reset"):  # a recurrent policy forgets; ReAct notices step 0 itself
            pol.reset()
        reached = {info.get("larm_state", result.states[0])}
        totals, success, length = [0.0, 0.0], False, 0
        while True:
            action = pol.act({k: v[None] for k, v in obs.items()}, rng)[0]
            obs, _, terminated, truncated, info = env.step(action)
            length += 1
            totals[0] += float(info.get("reward_env", 0.0))
            totals[1] += float(info.get("reward_rm", 0.0))
            success = success or bool(info.get("success", False))
            reached.add(info.get("larm_state"))
            if terminated or truncated or (max_steps and length >= max_steps):
                break
        _record(result, success, *totals, length, reached)
    env.close()


def _vector_episodes(pol, env, results: list[TaskResult], seed: int,
                     max_steps: int | None) -> None:
    """The first episode of every sub-env; sub-env ``b`` runs ``results[b % len(results)]``'s
    task (vector_train_env deals the tasks in turn)."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    obs, infos = env.reset(seed=seed)
    names = [results[b % len(results)].states for b in range(n)]
    reached = [{names[b][int(u)]} for b, u in enumerate(infos["larm_state"])]
    totals, success = np.zeros((2, n)), np.zeros(n, bool)
    length, open_ = np.zeros(n, int), np.ones(n, bool)
    names_of = getattr(env.unwrapped, "achievement_names", ())
    achieved = np.zeros((n, len(names_of)), bool)
    while open_.any() and not (max_steps and length.max() >= max_steps):
        obs, _, terminated, truncated, infos = env.step(pol.act(obs, rng))
        if names_of:
            achieved[open_] |= infos["achievements"][open_]
        totals[0, open_] += infos["reward_env"][open_]
        totals[1, open_] += infos["reward_rm"][open_]
        success[open_] |= infos["success"][open_].astype(bool)
        length[open_] += 1
        for b in np.flatnonzero(open_):
            reached[b].add(names[b][int(infos["larm_state"][b])])
        open_ &= ~(terminated | truncated)
    for b in range(n):
        _record(results[b % len(results)], success[b], totals[0, b], totals[1, b], length[b],
                reached[b], [a for a, hit in zip(names_of, achieved[b]) if hit]
                if names_of else None)
    env.close()


def _check_embedder(trained_with: str, chosen: str | None, folder: str) -> None:
    """The policy's phi, loaded only as its user asks: a model folder is code and pickles, and
    a policy folder (a submission) is untrusted, so a phi other than the packaged one must be
    named on the command line too."""
    from harness.larm.embeddings import DEFAULT_MODEL, embedder_id

    named = embedder_id(chosen) if chosen else None
    if named is not None and named != trained_with:
        raise EvalError(f"--embedder {chosen}: the policy in {folder} was trained with "
                        f"{trained_with!r}; its instruction embeddings would not be the ones "
                        "it learned on")
    if trained_with != DEFAULT_MODEL and named is None:
        raise EvalError(f"{folder}: the policy was trained with the embedder {trained_with!r}. "
                        "Loading a model runs its files, so one named by a policy is loaded "
                        f"only when you name it too: pass --embedder {trained_with}")


def _drain(pending) -> None:
    """Cancel the other tasks and collect what they ended with, so that Ray prints no
    "Unhandled error" for them after the one error the caller reports."""
    import ray

    for ref in pending:
        ray.cancel(ref, force=True)
    for ref in pending:
        try:
            ray.get(ref, timeout=30)
        except Exception:  # noqa: BLE001 - cancelled or failed alike: nothing to report
            pass


def _with_policy_larms(files, taskset: str, split: str | None, tasks: Sequence[str], note):
    """:func:`split_pairs` with the LARMs the policy was trained with: an FM's artifact folder
    is found relative to the policy folder (where training wrote it); where it is gone (the
    run moved without it) or lacks a task of this set (another task set, zero-shot), the task
    set's reference LARMs stand in, and ``note`` says so."""
    from harness.generation.artifacts import ArtifactMissing
    from harness.rl.policy import spec_larms

    larms = spec_larms(files.spec.larms, files.folder)
    if larms in ("reference", "paper"):
        return split_pairs(taskset, split, larms, tasks)
    why = None if os.path.isdir(larms) else f"{larms} is not there"
    if why is None:
        try:
            return split_pairs(taskset, split, larms, tasks)
        except EvalError as e:
            if not _caused_by(e, ArtifactMissing):  # a broken artifact stays an error
                raise
            why = f"{larms} has no LARM for a task of {taskset} ({e})"
    note(f"the policy's LARMs: {why}; evaluating with the task set's reference LARMs "
         "(--larms names others)")
    return split_pairs(taskset, split, "reference", tasks)


def _caused_by(error: BaseException, kind: type) -> bool:
    """Whether ``error`` or an error it was raised from is a ``kind``."""
    while error is not None:
        if isinstance(error, kind):
            return True
        error = error.__cause__
    return False


def split_pairs(taskset: str, split: str | None, larms: str, tasks: Sequence[str] = ()):
    """(task set, split, [(split, TaskLARM)]) for ``split`` (``all``: train then held-out;
    None: the held-out split where the set has one, else train), only ``tasks`` where given;
    an unknown or empty choice is an :class:`EvalError` that lists the splits there are."""
    from harness.rl.train import TrainError, task_larms
    from tasksets.registry import TaskSetError, load_taskset

    if split is not None and split not in SPLITS:
        raise EvalError(f"--split {split}: use one of {', '.join(SPLITS)}")
    try:
        ts = load_taskset(taskset)
        split = split or ("held-out" if ts.split("held-out") else "train")
        pairs = []
        for s in (["train", "held-out"] if split == "all" else [split]):
            ids = {x.id for x in ts.split(s)}
            if not ids:
                continue
            only = [t for t in tasks if t in ids]
            if tasks and not only:
                continue
            pairs += [(s, triple) for triple in task_larms(ts, larms, only, s)]
    except (TrainError, TaskSetError) as e:
        raise EvalError(str(e)) from e  # chained: _with_policy_larms reads the cause's type
    if not pairs:
        there = [f"{s} ({len(ts.split(s))} task{'s' * (len(ts.split(s)) != 1)})"
                 for s in ("train", "held-out") if ts.split(s)]
        raise EvalError(f"task set {ts.name} has no {split} task"
                        + (f" among {', '.join(tasks)}" if tasks else "")
                        + f"; its splits: {', '.join(there) or 'none'}")
    return ts, split, pairs


def evaluate(policy_dir, taskset: str | None = None, split: str | None = None,
             larms: str | None = None, seeds: Sequence[int] = (0, 1, 2), episodes: int = 10,
             tasks: Sequence[str] = (), max_steps: int | None = None, address: str | None = None,
             progress: bool = True, embedder=None, embedder_model: str | None = None,
             epsilon: float | None = None, on_note=None) -> EvalResult:
    """Evaluate the policy in ``policy_dir`` (``harness train``'s ``<run>/policy``, or its
    :class:`~harness.rl.policy.PolicyFiles` when the caller has read it already) on
    ``split`` of ``taskset`` (default: the one it was trained on; the split: its held-out
    one where it has one, else train), with the LARMs of
    ``larms`` (default: the ones it was trained with), over ``seeds``; one Ray task per
    (task, seed). ``embedder_model``: the user's ``--embedder``, which must name the policy's
    own when that is not the packaged default (a policy file alone never loads a model).
    ``epsilon``: a Q-learner acts uniformly at random with this probability (0: greedy;
    None: the epsilon its training ended at, the field's protocol)."""
    import ray

    from harness.cluster import init_ray
    from harness.larm.embeddings import SentenceTransformerEmbedder
    from harness.progress import progress_bar
    from harness.rl.envs import TableEmbedder
    from harness.rl import algos
    from harness.rl.policy import PolicyError, PolicyFiles, eval_epsilon, read_policy

    if split is not None and split not in SPLITS:
        raise EvalError(f"--split {split}: use one of {', '.join(SPLITS)}")
    if episodes < 1 or not seeds:
        raise EvalError("--episodes must be at least 1 and --seeds not empty")
    files = policy_dir if isinstance(policy_dir, PolicyFiles) else read_policy(policy_dir)
    spec = files.spec
    epsilon = eval_epsilon(spec, epsilon)
    if not spec.algorithm.epsilon_applies(epsilon):  # here, before any Ray task loads it
        raise EvalError(f"--epsilon {epsilon}: a probability in [0, 1], for "
                        f"{' and '.join(algos.where('q_learner'))} policies only; "
                        f"{files.folder} holds a {spec.algo} policy"
                        + ("" if spec.algorithm.q_learner
                           else ", which samples its own distribution"))
    _check_embedder(spec.embedder, embedder_model, files.folder)
    taskset = taskset or spec.taskset
    if not taskset:
        raise EvalError(f"{files.folder}: the policy names no task set; pass --taskset")
    if larms is not None:
        ts, split, pairs = split_pairs(taskset, split, larms, tasks)
    else:
        ts, split, pairs = _with_policy_larms(files, taskset, split, tasks,
                                              on_note or logger.warning)
    table = TableEmbedder.of([larm for _, (_, larm, _) in pairs],
                             embedder or SentenceTransformerEmbedder(spec.embedder))
    try:  # the driver checks the weights once (size, pickles, non-finite values), so a bad
        files.state()  # submission fails here and not in every Ray task
    except PolicyError as e:
        raise EvalError(str(e)) from None
    init_ray(address)
    # A rollout whose worker or node is lost runs again elsewhere (Ray retries a task on a
    # system failure, not on an error of its own): episodes are seeded, so nothing changes.
    remote = ray.remote(num_cpus=1, max_retries=RETRIES)(rollout)
    policy_ref, table_ref = ray.put(files), ray.put(table)
    flat = [(s, task, larm, src) for s, (task, larm, src) in pairs]
    # A vectorized family (XLand): one Ray task per seed (one compiled vector env for every
    # task); else per (task, seed).
    groups = [flat] if ts.tasks[0].kind.vectorized else [[p] for p in flat]
    pending = {remote.remote(policy_ref, group, table_ref, seed, episodes, max_steps, epsilon):
               (", ".join(p[1].id for p in group[:3]), seed)
               for group in groups for seed in seeds}
    order = {(p[1].id, seed): i for i, (p, seed) in
             enumerate((p, seed) for p in flat for seed in seeds)}
    done: list[TaskResult] = []
    with progress_bar(f"evaluate {ts.name}/{split}", len(pending), progress) as bar:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            try:
                done += ray.get(ready[0])
            except ray.exceptions.RayError as e:
                what, seed = pending.pop(ready[0])
                _drain(pending)
                why = e.cause if isinstance(e, ray.exceptions.RayTaskError) else (
                    f"its worker was lost {RETRIES + 1} times ({type(e).__name__})")
                raise EvalError(f"task {what}, seed {seed}: {why}") from None
            del pending[ready[0]]
            bar.advance()
    done.sort(key=lambda r: order[(r.task_id, r.seed)])
    return EvalResult(os.path.abspath(files.folder), ts.name, split, done, float(epsilon))
