"""The stages ``harness run`` strings together, each returning a dataclass, and those the
other commands run alone: generate and verify (``harness generate``), LARM correctness
(``harness correctness``), train, evaluate and record a variant, the FM itself as the agent
(ReAct, for ``run`` and ``evaluate --agent react``), a submission's evaluate-and-record
(``harness submit``), and the plots. :mod:`harness.pipeline` plans a run and carries it out
with these.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

from rich.markup import escape

from harness.generation.loop import GenerationConfig
from harness.larm.embeddings import DEFAULT_MODEL

#: A run's checkpoint period in iterations: what a lost node or a stop costs at most.
CHECKPOINT_EVERY = 50

if TYPE_CHECKING:
    from harness.pipeline import Budget


def _digest(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


@dataclass
class Generated:
    """Stages 1-2: the FM's artifacts for the task set, and which of them verified."""

    folder: str  # harness generate's --out
    info: Any  # harness.eval.correctness.FMInfo
    statuses: dict[str, str]

    @property
    def verified(self) -> list[str]:
        return [t for t, s in self.statuses.items() if s == "verified"]


@dataclass
class Correctness:
    """Stage 3: execution verdicts per FM, the judge's agreement, and the board entries."""

    taskset: Any
    verdicts: dict[str, list]
    infos: dict[str, Any]
    agreement: dict[str, dict | None]
    recorded: dict[str, Any]  # fm -> leaderboards.store.Recorded (when recorded)

    def rates(self, fm: str) -> dict[str, dict[str, float]]:
        from harness.eval.correctness import rates

        return rates(self.verdicts[fm])


@dataclass
class SplitResult:
    """One split's evaluation of a variant, as the summary shows it."""

    # the board entry's IQM and 95% interval: point, low, high, and what it is over ("over":
    # training-seeds or evaluation, "runs": how many; harness.eval.stats)
    success: dict[str, Any]
    return_env: float
    return_rm: float
    progress: dict[str, float]  # task -> mean share of its LARM's states reached
    # task -> {achievement: share of episodes that reached it}, where the env reports them
    achievements: dict[str, dict[str, float]] = field(default_factory=dict)
    # success over training seeds, as the paper prints it: mean, sd, n
    success_mean_sd: dict[str, float] = field(default_factory=dict)
    # task -> each training seed's success on it (its policy's mean over eval seeds, episodes)
    task_success: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class VariantResult:
    """Stages 4-6 for one variant: trained, evaluated, recorded."""

    entry: str
    run_id: str
    train_seconds: float
    splits: dict[str, SplitResult]
    train_return_rm: tuple[float | None, float | None]  # first and last tenth of the curve
    train_success: tuple[float | None, float | None]

    def to_json(self) -> dict[str, Any]:
        return {
            "entry": self.entry,
            "run_id": self.run_id,
            "train_seconds": self.train_seconds,
            **{split: asdict(r) for split, r in self.splits.items()},
            **{
                name: {"first_tenth": first, "last_tenth": last}
                for name, (first, last) in (
                    ("train_return_rm", self.train_return_rm),
                    ("train_success", self.train_success),
                )
            },
        }


def generate_stage(
    ts,
    fm: str,
    out: str,
    models: Sequence[str] = (),
    console=None,
    cfg: GenerationConfig = GenerationConfig(),
) -> Generated:
    from harness.eval.correctness import fm_info
    from harness.generation.artifacts import ArtifactError, read_artifact
    from harness.generation.runner import generate

    generate(ts, [fm], out, cfg, models=list(models), progress=True)
    statuses = {}
    for t in ts.tasks:
        try:
            statuses[t.id] = read_artifact(out, fm, t.id).status
        except ArtifactError as e:
            if console is not None:
                console.print(f"[red]{escape(str(e))}[/]", highlight=False)
    return Generated(out, fm_info(out, fm, [t.id for t in ts.tasks]), statuses)


def correctness_stage(
    ts,
    fms: Sequence[str],
    artifacts_out: str,
    tasks: Sequence[str] = (),
    samples: int = 48,
    solved: int = 3,
    judge: str | None = None,
    models: Sequence[str] = (),
    store=None,
    rename: bool = False,
) -> Correctness:
    """Verdicts of every FM's artifacts against the reference LARMs, the judge's agreement
    with them (``judge``: a registered FM of another family), and, with a ``store``, one
    ``larm-correctness/<taskset>`` entry per FM."""
    from harness.eval.correctness import assess, fm_info
    from harness.eval.judge import judge_fms
    from leaderboards.records import record_correctness

    verdicts = assess(ts, fms, artifacts_out, tasks, samples, solved)
    agreement: dict[str, dict | None] = {name: None for name in fms}
    if judge:
        agreement.update(judge_fms(ts, fms, artifacts_out, verdicts, judge, models))
    infos = {
        name: fm_info(artifacts_out, name, [v.task_id for v in verdicts[name]]) for name in fms
    }
    recorded = {}
    if store is not None:
        for name in fms:
            recorded[name] = record_correctness(
                store,
                ts,
                name,
                infos[name].family,
                infos[name].params_b,
                verdicts[name],
                agreement[name],
                judge or "",
                rename=rename,
            )
    return Correctness(ts, verdicts, infos, agreement, recorded)


def uses_crm(crm: bool, algo: str, variant: str) -> bool:
    """Whether a run asked for counterfactual experience gets it: only where it applies."""
    from harness.rl import algos
    from harness.rl.crm import CRM_VARIANTS

    return crm and algos.get(algo).replays and variant in CRM_VARIANTS


def run_configs(
    taskset: str,
    larms: str,
    algo: str,
    variant: str,
    seeds: Sequence[int],
    steps: int,
    hp: dict,
    out: str,
    tasks: Sequence[str],
    uri: str,
    crm: bool = False,
    embedder: str = DEFAULT_MODEL,
    intrinsic: str | None = None,
) -> list:
    """One training run per training seed; a run with a state in its folder resumes."""
    from harness.rl.train import TrainConfig

    return [
        TrainConfig(
            taskset=taskset,
            larms=larms,
            algo=algo,
            variant=variant,
            steps=steps,
            seed=seed,
            out=os.path.join(out, "train"),
            tasks=list(tasks),
            overrides=hp,
            tracking_uri=uri,
            checkpoint_every=CHECKPOINT_EVERY,
            crm=crm,
            embedder=embedder,
            intrinsic=intrinsic,
        )
        for seed in seeds
    ]


def train_stage(cfgs: Sequence[Any], storage: str, progress: bool = True) -> list[dict]:
    """Every run of ``cfgs`` as a Ray Tune trial under ``storage`` (harness.rl.tuning), on
    whatever nodes and cores fit them; a finished run is read back, not redone."""
    from harness.rl.tuning import train_trials

    return train_trials(cfgs, storage, progress=progress)


def evaluate_stage(
    taskset: str,
    runs: list[dict],
    larms: str,
    budget: Budget,
    splits: dict[str, list[str]],
    embedder: str | None = None,
    epsilon: float | None = None,
) -> dict[str, Any]:
    """{split: EvalResult} over every training seed's policy (rows: train seed, eval seed);
    ``epsilon``: a Q-learner's evaluation epsilon (None: each policy's final one)."""
    from harness.eval.rollout import EvalResult, evaluate

    return {
        split: EvalResult.merge(
            [
                evaluate(
                    r["policy"],
                    taskset,
                    split,
                    larms,
                    budget.eval_seeds,
                    budget.episodes,
                    tasks=ids,
                    max_steps=budget.eval_max_steps,
                    embedder_model=embedder,
                    epsilon=epsilon,
                )
                for r in runs
            ]
        )
        for split, ids in splits.items()
        if ids
    }


def record_stage(
    store, ts, entry: str, runs: list[dict], evals: dict[str, Any], info, budget_name: str
):
    """The variant's ``policy/<taskset>`` entry (the same policies again: the entry there)."""
    from harness.rl.policy import read_policy
    from leaderboards.records import record_policy

    policies = [read_policy(r["policy"]) for r in runs]  # each folder read once
    training = [
        last for last in (_ends([r["curve"]], "success")[1] for r in runs) if last is not None
    ]
    members = {} if len(policies) == 1 else {POLICY_DIGESTS: ",".join(p.digest for p in policies)}
    return record_policy(
        store,
        ts,
        entry,
        evals,
        policies[0].spec,
        entry_digest(policies),
        fm=info.name,
        family=info.family,
        size_b=info.params_b,
        rename=True,
        extra={"budget": budget_name, **members},
        training_success=training,
    )


#: The tag of an entry over several training seeds that lists each policy's digest, so that a
#: submission of one of them is found there (one checkpoint, one entry).
POLICY_DIGESTS = "policy_digests"


def entry_digest(policies) -> str:
    """A board entry's identity: its one policy's digest (the same as a ``harness submit`` of
    that folder), or a digest over the digests of its training seeds' policies."""
    if len(policies) == 1:
        return policies[0].digest
    return _digest(*(p.digest for p in policies))


def entry_holding(store, board: str, digest: str):
    """The entry whose policy, or one of whose training seeds' policies, has ``digest``."""
    same = store.find(board, digest=digest)
    if same is not None:
        return same
    for run in store.entries(board):
        if (
            digest in run.data.tags.get(f"extra.{POLICY_DIGESTS}", "").split(",")
            and run.info.status == "FINISHED"
        ):
            return run
    return None


def variant_result(recorded, runs: list[dict], evals: dict[str, Any]) -> VariantResult:
    import numpy as np

    from harness.eval.stats import Estimate, mean_sd
    from leaderboards import metrics as names

    curves = [r["curve"] for r in runs]
    splits = {}
    for split, ev in evals.items():
        # The entry's own interval: the bootstrap ran once, when it was recorded.
        point, low, high = names.success_interval(recorded.metrics, split)
        over, n = names.interval_over(recorded.metrics, split)
        splits[split] = SplitResult(
            Estimate(point, low, high, over, n).to_json(),
            float(np.mean(ev.matrix("return_env"))),
            float(np.mean(ev.matrix("return_rm"))),
            _mean_progress(ev),
            _achievements(ev),
            mean_sd(ev.per_train_seed("success")).to_json(),
            {t: column.tolist() for t, column in zip(ev.tasks, ev.matrix("success").T)},
        )
    return VariantResult(
        recorded.entry,
        recorded.run_id,
        sum(r["seconds"] for r in runs),
        splits,
        _ends(curves, "return_rm"),
        _ends(curves, "success"),
    )


def compare_variants(evals_by_arm: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{"full > baseline": {split: P(X > Y) with its interval over training seeds}} for the
    full variant against each other one; with fewer than two training seeds on either side,
    a ``note`` in its place: a comparison of methods needs independent training runs, and one
    policy each is not that (harness.eval.stats.method_comparison)."""
    from harness.eval.stats import (
        TRAINING_SEEDS,
        StatsError,
        method_comparison,
        probability_of_improvement,
    )

    out: dict[str, dict[str, Any]] = {}
    full = evals_by_arm.get("full")
    for arm, evals in evals_by_arm.items():
        if full is None or arm == "full":
            continue
        for split in full.keys() & evals.keys():
            x, y = full[split], evals[split]
            why = method_comparison(x.train_seeds, y.train_seeds)
            if why is None:
                try:
                    p = probability_of_improvement(x.matrix(), y.matrix())
                    entry = {
                        **p.to_json(),
                        "over": TRAINING_SEEDS,
                        "runs": [x.train_seeds, y.train_seeds],
                    }
                except StatsError as e:  # the two were evaluated on different tasks
                    entry = {"note": str(e)}
            else:
                entry = {"note": why, "train_seeds": [x.train_seeds, y.train_seeds]}
            out.setdefault(f"full > {arm}", {})[split] = entry
    return out


def react_stage(
    ts,
    fm: str,
    models: Sequence[str],
    splits: dict[str | None, Sequence[str]],
    larms: str,
    seeds: Sequence[int],
    episodes: int,
    max_steps: int | None,
    store=None,
) -> tuple[dict[str, Any], Any, Any]:
    """The FM ``fm`` itself as the agent (ReAct) on each split's tasks (``{None: ()}``: the
    set's default split, every task), recorded as ``react/<fm>`` on ``policy/<taskset>`` when
    a ``store`` is given: the one place ReAct is evaluated and recorded, for ``harness run``
    and ``harness evaluate --agent react``. Returns ({split: EvalResult}, the joined
    ReActStats, the Recorded entry or None)."""
    from harness.eval.react import ReActStats, evaluate_react
    from leaderboards.records import record_react
    from llm_serving.registry import get_model

    evals, stats = {}, ReActStats()
    for split, ids in splits.items():
        ev, part = evaluate_react(
            fm, ts.name, split, larms, seeds, episodes, ids, max_steps, models
        )
        evals[ev.split] = ev
        for key in ("prompt_tokens", "completion_tokens", "seconds", "steps"):
            getattr(stats, key).extend(getattr(part, key))
        stats.invalid += part.invalid
    recorded = (
        None
        if store is None
        else record_react(store, ts, get_model(fm, models), evals, stats, larms)
    )
    return evals, stats, recorded


def submit_stage(
    policy: str,
    taskset_name: str,
    name: str,
    tracking_uri: str | None = None,
    larms: str = "reference",
    seeds: Sequence[int] = (0, 1, 2),
    episodes: int = 10,
    progress: bool = True,
    embedder: str | None = None,
    epsilon: float | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Evaluate a submitted policy folder with the harness and record it on
    ``policy/<taskset>``, as the run's own policies are (:func:`evaluate_stage`,
    :func:`record_stage`). The submitter's numbers are never read: only the spec and weights,
    loaded without executing anything (see :mod:`harness.rl.policy`); an embedder other than
    the packaged one is loaded only when the board's keeper names it (``embedder``); a
    Q-learner acts epsilon-greedily with ``epsilon`` (0: greedy; None: the epsilon its
    training ended at). A policy already on the board (as its own entry, or as one training
    seed of a run's entry) is not evaluated again. Returns (the Recorded entry: the new one,
    or with ``created`` False the one that holds this policy; {split: EvalResult}, empty when
    nothing was evaluated)."""
    from harness.eval.rollout import evaluate
    from harness.rl.policy import read_policy
    from leaderboards.records import record_policy
    from leaderboards.store import BoardError, Recorded, Store, board_name
    from tasksets.registry import load_taskset

    folder = policy
    if os.path.isdir(os.path.join(policy, "policy")):
        folder = os.path.join(policy, "policy")  # a `harness train` run folder
    files = read_policy(folder)  # the folder, read once: everything below uses these bytes
    files.state()  # refuse a hostile file before anything else
    taskset = load_taskset(taskset_name)
    store = Store(tracking_uri)
    board = board_name("policy", taskset.name)
    existing = entry_holding(store, board, files.digest)
    if existing is not None:
        return Recorded(
            existing.info.run_id,
            False,
            existing.data.tags.get("entry", ""),
            dict(existing.data.metrics),
        ), {}
    if store.find(board, entry=name) is not None:
        raise BoardError(f"{board}: the entry name {name!r} is taken; choose another --name")
    evals = {
        s: evaluate(
            files,
            taskset_name,
            s,
            larms,
            seeds,
            episodes,
            progress=progress,
            embedder_model=embedder,
            epsilon=epsilon,
        )
        for s in ("train", "held-out")
        if taskset.split(s)
    }
    return record_policy(
        store, taskset, name, evals, files.spec, files.digest, source="submission", fm=larms
    ), evals


def plots_stage(
    store,
    ts,
    fm: str,
    algo: str,
    budget: str,
    curves: dict[str, list],
    larms: list,
    folder: str,
    embedder: str = DEFAULT_MODEL,
) -> list[str]:
    """Learning curves per metric, the paper's success-against-tasks bars (over every task
    set this store has run with this FM, algorithm and budget), the instructions' PCA."""
    from harness.eval import plots
    from harness.larm.embeddings import SentenceTransformerEmbedder
    from leaderboards.records import success_by_tasks

    os.makedirs(folder, exist_ok=True)
    out = [
        plots.learning_curves(
            curves,
            os.path.join(folder, f"learning-{metric}.png"),
            metric,
            f"{ts.name}, {algo}, LARMs from {fm}",
        )
        for metric in ("success", "return_rm", "return_env")
    ]
    by_tasks = success_by_tasks(store, fm=fm, algo=algo, **{"extra.budget": budget})
    out.append(
        plots.success_vs_tasks(
            by_tasks,
            os.path.join(folder, "success-vs-tasks.png"),
            f"{fm}, {algo}, budget {budget}: success against training tasks",
        )
    )
    out.append(
        plots.embedding_pca(
            larms,
            SentenceTransformerEmbedder(embedder),
            os.path.join(folder, "instruction-pca.png"),
            f"{ts.name}: state instructions",
        )
    )
    return out


def _mean_progress(ev) -> dict[str, float]:
    """Per task, the mean share of its LARM's states an episode reached."""
    out = {}
    for task in ev.tasks:
        rs = [r for r in ev.results if r.task_id == task]
        out[task] = float(
            sum(len(e) / len(r.states) for r in rs for e in r.reached)
            / max(1, sum(len(r.reached) for r in rs))
        )
    return out


def _achievements(ev) -> dict[str, dict[str, float]]:
    """Per task, the share of its episodes (over seeds) that reached each env achievement."""
    from harness.eval.rollout import achievement_shares

    out = {}
    for task in ev.tasks:
        episodes = [e for r in ev.results if r.task_id == task for e in r.achievements]
        if episodes:
            out[task] = achievement_shares(episodes)
    return out


def _ends(curves: list, metric: str) -> tuple[float | None, float | None]:
    """Mean of ``metric`` over the first and the last tenth of the iterations that have it,
    across seeds: a curve that rises has learned something."""
    import numpy as np

    firsts, lasts = [], []
    for c in curves:
        ys = [p[metric] for p in c if metric in p]
        if ys:
            k = max(1, len(ys) // 10)
            firsts.append(np.mean(ys[:k]))
            lasts.append(np.mean(ys[-k:]))
    return (float(np.mean(firsts)) if firsts else None, float(np.mean(lasts)) if lasts else None)
