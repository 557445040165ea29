"""Many training runs as Ray Tune trials: placed on any node of the cluster, checkpointed to
one storage, retried from their last checkpoint where a node is lost, and resumed after any
stop of the driver by running the same command again.

Why Tune: each run asks for its resources (a placement group: the driver's bundle, with the
learner's GPUs, and one bundle per remote env runner, which RLlib's actors then take inside
the group), and Tune places it wherever they fit, keeps the experiment's state in the
storage, and restores it (``Tuner.restore``) with finished trials left alone.

A trial is :func:`harness.rl.train.train` in a Tune function trainable. Each time the run
writes its ``state.json`` and RLlib checkpoint (every ``checkpoint_every`` iterations and at
the end), the trial reports them to Tune as a checkpoint, which Tune copies into the storage.
A trial started again (on any node) gets its last checkpoint back from Tune, puts it in its
run folder and resumes from it. The last report also carries the trained policy, so a
driver whose storage is a bucket (``s3://``, ``gs://``) reads the results from there.

Where the storage is a local folder (one machine, or a folder every node mounts), a run's
folder is the one ``harness train`` would write (``cfg.run_dir``): ``harness run``'s outputs
stay where they were, and a run folder with a state is resumed even by a new experiment.

On one machine, trials share the cores as Tune places them: each asks for ``cores // runs``
of them (at least what it needs) and sets torch's threads to its share. Two XLand PPO runs
placed so on 2 cores train 1.46x the env steps a second of the same two one after the other,
as fast as pinning each to a core of its own (benchmarks/sweep_placement.py, two runs:
docs/results/sweep-placement-2-cores.json), so nothing is pinned.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, replace
from typing import Any, Sequence

from ray import tune

from harness.larm.embeddings import DEFAULT_MODEL

from .config import TrainConfig, TrainError

#: How many times a trial whose process or node is lost is started again.
MAX_FAILURES = 3
#: Tune's folder of one set of trials under the storage; its name is a digest of the runs.
EXPERIMENT_PREFIX = "trials-"


def cpus_needed(cfg: TrainConfig) -> int:
    """The cores one run keeps busy: its own process and each remote env runner."""
    from tasksets.registry import load_taskset

    if cfg.num_env_runners is not None:
        return 1 + cfg.num_env_runners
    vectorized = load_taskset(cfg.taskset).tasks[0].kind.vectorized
    return 1 + cfg.algorithm.default_env_runners(vectorized)


def is_uri(storage: str) -> bool:
    """Whether ``storage`` is a pyarrow filesystem URI (``s3://``, ``gs://``, ``file://``)
    rather than a folder of this machine."""
    return "://" in storage


@dataclass(frozen=True)
class Trial:
    """One run as Tune sees it: its config and the resources it asks for."""

    cfg: TrainConfig
    cpus: int  # the driver's share (torch's threads) plus one per remote env runner
    gpus: float
    label: str

    @property
    def bundles(self) -> list[dict[str, float]]:
        runners = cpus_needed(self.cfg) - 1
        head = {"CPU": float(self.cpus - runners)}
        if self.gpus:
            head["GPU"] = float(self.gpus)
        return [head] + [{"CPU": 1.0}] * runners


def plan_trials(cfgs: Sequence[TrainConfig], cpus_total: int, cpus_per_node: int
                ) -> list[Trial]:
    """A :class:`Trial` per run: each asks for what it needs, or for an even share of the
    cluster's CPUs where that is more (one run alone on 2 cores gets both), never more than
    one node has. A run that needs more than any node has is refused by name."""
    trials = []
    for cfg in cfgs:
        need = cpus_needed(cfg)
        if need > cpus_per_node:
            raise TrainError(f"{label_of(cfg)} needs {need} CPUs (its driver and "
                             f"{need - 1} env runners); no node has more than {cpus_per_node}")
        share = max(need, min(cpus_per_node, cpus_total // max(1, len(cfgs))))
        trials.append(Trial(cfg, share, float(cfg.num_gpus), label_of(cfg)))
    return trials


def label_of(cfg: TrainConfig) -> str:
    """A run as a line of the console names it: algorithm, variant, seed, task set."""
    task = f" ({cfg.tasks[0]})" if len(cfg.tasks) == 1 else ""
    return f"{os.path.splitext(os.path.basename(cfg.taskset))[0]} {cfg.algo}/{cfg.variant} " \
           f"seed {cfg.seed}{task}"


def experiment_name(cfgs: Sequence[TrainConfig]) -> str:
    """The same runs always name the same experiment (so the same command resumes it);
    other runs, another (their folders still resume from their own states)."""
    text = json.dumps([asdict(replace(c, resume=False)) for c in cfgs], sort_keys=True,
                      default=str)
    return EXPERIMENT_PREFIX + hashlib.sha256(text.encode()).hexdigest()[:12]


def _with_threads(cfg: TrainConfig, n: int) -> TrainConfig:
    """``cfg`` with torch's threads set to its share, where its preset has the knob (PPO);
    the run records it as the hyperparameter it ran with."""
    from tasksets.registry import load_taskset

    from .presets import PRESETS

    name = load_taskset(cfg.taskset).tasks[0].kind.preset(cfg.algo)
    if "torch_threads" not in PRESETS.get(name, {}) or "torch_threads" in cfg.overrides:
        return cfg
    return replace(cfg, overrides={**cfg.overrides, "torch_threads": n})


def _absolute(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with its paths made absolute: a trial runs in a folder of Tune's."""
    def path(p):
        return os.path.abspath(p) if p and os.path.exists(p) else p

    return replace(cfg, out=os.path.abspath(cfg.out), taskset=path(cfg.taskset),
                   larms=cfg.larms if cfg.larms in ("reference", "paper") else path(cfg.larms),
                   embedder=cfg.embedder if cfg.embedder == DEFAULT_MODEL else path(cfg.embedder))


# --- the trial (runs in a Tune actor, on any node) ---------------------------------------

def _snapshot(run_dir: str, with_policy: bool) -> str:
    """A temporary folder with what resumes the run (its ``state.json`` and the checkpoint
    it names) and, at the end, its policy and result: what a trial reports to Tune."""
    with open(os.path.join(run_dir, "state.json"), encoding="utf-8") as f:
        # relative to the run (a state written before checkpoints were kept so names its
        # checkpoint by an absolute path inside the run)
        checkpoint = os.path.relpath(os.path.join(run_dir, json.load(f)["checkpoint"]), run_dir)
    out = tempfile.mkdtemp(prefix="armfm-trial-")
    shutil.copy2(os.path.join(run_dir, "state.json"), out)
    shutil.copytree(os.path.join(run_dir, checkpoint), os.path.join(out, checkpoint))
    if with_policy:
        shutil.copytree(os.path.join(run_dir, "policy"), os.path.join(out, "policy"))
        shutil.copy2(os.path.join(run_dir, "trained.json"), out)
    return out


def _restore(snapshot: str, run_dir: str) -> None:
    """Put a reported checkpoint in the run folder, unless the folder's own state is as far
    (a run folder of this machine that Tune's copy lags behind)."""
    def steps(folder: str) -> float:
        try:
            with open(os.path.join(folder, "state.json"), encoding="utf-8") as f:
                curve = json.load(f).get("curve") or [{}]
            return float(curve[-1].get("env_steps", 0))
        except (OSError, ValueError, AttributeError, TypeError):
            return -1.0

    if steps(run_dir) >= steps(snapshot):
        return
    os.makedirs(run_dir, exist_ok=True)
    for name in os.listdir(snapshot):
        src, dst = os.path.join(snapshot, name), os.path.join(run_dir, name)
        if os.path.isdir(src):
            shutil.copytree(src, dst, dirs_exist_ok=True)
        else:
            shutil.copy2(src, dst)


def run_trial(config: dict[str, Any]) -> None:
    """Tune's function trainable: one training run, resumed from Tune's last checkpoint of
    it where there is one. A harness error (a bad LARM, a refused setting) is reported as
    the trial's ``error`` and ends it: it would fail the same way on any node, so it is not
    retried; a lost process or node is, by Tune."""
    from .train import train

    config = config["trial"]
    cfg = TrainConfig(**config["cfg"])
    if config["remote_storage"]:  # the run folder lives in the trial's own folder
        cfg = replace(cfg, out=os.path.join(tune.get_context().get_trial_dir(), "train"))
    run_dir = os.path.abspath(cfg.run_dir)
    if finished(run_dir, cfg.steps):  # trained before this experiment (or its state was lost)
        _report_done(run_dir)
        return
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as folder:
            _restore(folder, run_dir)
    cfg = replace(cfg, resume=os.path.isfile(os.path.join(run_dir, "state.json")))
    pending: list[str] = []

    def on_checkpoint(folder: str) -> None:
        pending.append(_snapshot(folder, with_policy=False))

    def on_iteration(metrics: dict) -> None:
        report = {k: v for k, v in metrics.items() if isinstance(v, (int, float))}
        if pending:
            folder = pending.pop()
            tune.report(report, checkpoint=tune.Checkpoint.from_directory(folder))
            shutil.rmtree(folder, ignore_errors=True)
        else:
            tune.report(report)

    from harness.errors import HarnessError

    try:
        result = train(cfg, progress=False, on_iteration=on_iteration,
                       on_checkpoint=on_checkpoint)
    except HarnessError as e:  # a clear message, not a remote traceback
        tune.report({"error": f"{type(e).__name__}: {e}"})
        return
    result = {**result, "run_dir": os.path.relpath(run_dir, cfg.out),
              "policy": os.path.relpath(result["policy"], cfg.out)}
    tmp = os.path.join(run_dir, "trained.json.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(result, f, default=str)
    os.replace(tmp, os.path.join(run_dir, "trained.json"))
    _report_done(run_dir)


def finished(run_dir: str, steps: int) -> bool:
    """Whether the run folder holds a finished run's result (its steps reached)."""
    try:
        with open(os.path.join(run_dir, "trained.json"), encoding="utf-8") as f:
            curve = json.load(f).get("curve") or [{}]
        return float(curve[-1].get("env_steps", 0)) >= steps
    except (OSError, ValueError, AttributeError, TypeError):
        return False


def _report_done(run_dir: str) -> None:
    """The trial's last report: its env steps, and a checkpoint with the policy and result."""
    with open(os.path.join(run_dir, "trained.json"), encoding="utf-8") as f:
        curve = json.load(f)["curve"]
    folder = _snapshot(run_dir, with_policy=True)
    tune.report({"env_steps": float(curve[-1]["env_steps"] if curve else 0.0), "done": 1.0},
                checkpoint=tune.Checkpoint.from_directory(folder))
    shutil.rmtree(folder, ignore_errors=True)


# --- the driver ---------------------------------------------------------------------------

class _Live:
    """What the driver's callback updates while trials train: their progress bars, and the
    most trials that ran at once. A restored experiment brings back its callbacks from the
    storage, without this process's objects: they are found here."""

    bars: list = []
    at_once = 0


class TrialLines(tune.Callback):
    """A Tune callback on the driver: one progress line per trial, in the harness's console
    (Tune's own reporter is off)."""

    def _update(self, trial, steps: float, note: str | None) -> None:
        if _Live.bars:
            _Live.bars[trial.config["trial"]["index"]].update(steps, note=note)

    def on_trial_result(self, iteration, trials, trial, result, **info):
        _Live.at_once = max(_Live.at_once, sum(t.status == "RUNNING" for t in trials))
        rate = result.get("env_steps_per_s")
        self._update(trial, result.get("env_steps", 0), f"{rate:,.0f}/s" if rate else None)

    def on_trial_complete(self, iteration, trials, trial, **info):
        last = trial.last_result or {}
        self._update(trial, last.get("env_steps", 0), "failed" if "error" in last else "done")

    def on_trial_recover(self, iteration, trials, trial, **info):
        self._update(trial, 0, "lost: restarts from its last checkpoint")

    def on_trial_error(self, iteration, trials, trial, **info):
        self._update(trial, 0, "failed")


def _trial_name(trial) -> str:
    """``trial-003-xland-1-ppo-full-seed-0``: short, and a file name on every filesystem
    (Tune's default spells the whole config)."""
    spec = trial.config["trial"]
    slug = "".join(c if c.isalnum() else "-" for c in spec["label"]).strip("-")
    while "--" in slug:
        slug = slug.replace("--", "-")
    return f"trial-{spec['index']:03d}-{slug[:80]}"


def _cluster_cpus() -> tuple[int, int]:
    """(CPUs of the cluster, CPUs of its largest node) of the Ray this process is on."""
    import ray

    per_node = [int(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n.get("Alive")]
    return sum(per_node), max(per_node, default=0)


def train_trials(cfgs: Sequence[TrainConfig], storage: str, progress: bool = True,
) -> list[dict[str, Any]]:
    """Train every run of ``cfgs`` as a Tune trial under ``storage`` (a folder or a URI);
    returns their results (:func:`harness.rl.train.train`'s dicts, with ``ran_on`` and the
    trial's name) in order. Run again with the same runs, it resumes the same experiment:
    finished trials are read back, not trained. Each result also says how many trials ran
    at once at most (``at_once``). A bucket's results are
    downloaded into the runs' own folders. A run that failed does
    not stop the others; once every run that can finish has, the first failure is raised,
    naming its run folder."""
    from harness.cluster import init_ray
    from harness.progress import progress_bars
    from tasksets.registry import load_taskset

    from .presets import preset

    cfgs = list(cfgs)
    for c in cfgs:  # a bad hyperparameter: an error before any run starts
        preset(load_taskset(c.taskset).tasks[0].kind.preset(c.algo), c.overrides)
    init_ray(cfgs[0].address if cfgs else None)
    total, per_node = _cluster_cpus()
    trials = plan_trials(cfgs, total, per_node)
    remote_storage = is_uri(storage)
    storage = storage if remote_storage else os.path.abspath(storage)
    name = experiment_name(cfgs)
    space = []
    for i, t in enumerate(trials):
        threads = t.cpus - cpus_needed(t.cfg) + 1  # the driver's share of the trial's CPUs
        space.append({"index": i, "label": t.label, "bundles": t.bundles,
                      "remote_storage": remote_storage,
                      "cfg": asdict(replace(_with_threads(_absolute(t.cfg), threads),
                                            resume=False, address=None))})
    trainable = tune.with_resources(run_trial, lambda config: tune.PlacementGroupFactory(
        config["trial"]["bundles"]))
    path = f"{storage.rstrip('/')}/{name}"
    # Tune's own console output off (its reporter prints a table per trial and a banner even
    # at verbose=0 in its newer engine): the bars below are the progress.
    os.environ["RAY_AIR_NEW_OUTPUT"] = "0"
    with progress_bars([(t.label, t.cfg.steps) for t in trials], progress, "steps") as bars:
        run_config = tune.RunConfig(
            name=name, storage_path=storage, verbose=0, progress_reporter=None,
            failure_config=tune.FailureConfig(max_failures=MAX_FAILURES),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            callbacks=[TrialLines()])
        if tune.Tuner.can_restore(path):
            tuner = tune.Tuner.restore(path, trainable, resume_errored=True,
                                       param_space={"trial": tune.grid_search(space)})
        else:
            tuner = tune.Tuner(trainable, param_space={"trial": tune.grid_search(space)},
                               tune_config=tune.TuneConfig(
                                   reuse_actors=False, trial_name_creator=_trial_name,
                                   trial_dirname_creator=_trial_name),
                               run_config=run_config)
        for bar, c in zip(bars, cfgs):  # read back, not trained
            if finished(os.path.abspath(c.run_dir), c.steps):
                bar.update(c.steps, note="done before")
        _Live.bars, _Live.at_once = bars, 0
        try:
            grid = tuner.fit()
        finally:
            _Live.bars = []
    return [{**r, "at_once": _Live.at_once} for r in _collect(grid, cfgs, remote_storage)]


def _collect(grid, cfgs: list[TrainConfig], remote_storage: bool) -> list[dict[str, Any]]:
    results: list[dict | None] = [None] * len(cfgs)
    failed = []
    for r in grid:
        i = r.config["trial"]["index"]
        cfg = cfgs[i]
        where = os.path.abspath(cfg.run_dir)
        if r.error is not None or (r.metrics or {}).get("error"):
            failed.append((where, str((r.metrics or {}).get("error") or r.error)))
            continue
        if remote_storage:  # the run's folder here, from the trial's last checkpoint
            r.checkpoint.to_directory(where)
        result = _read_trained(os.path.join(where, "trained.json"))
        result.update(run_dir=where, policy=os.path.join(where, "policy"), trial=r.path)
        results[i] = result
    if failed:
        others = f" ({len(failed) - 1} more failed)" if len(failed) > 1 else ""
        raise TrainError(f"training run {failed[0][0]}: {failed[0][1]}{others}; the other "
                         "runs finished, and the same command again resumes where each "
                         "stopped")
    return results  # type: ignore[return-value]


def _read_trained(path: str) -> dict[str, Any]:
    """A finished run's record, checked as untrusted input (a run folder may have been
    edited or damaged): one :class:`TrainError` naming the file."""
    try:
        with open(path, encoding="utf-8") as f:
            result = json.load(f)
    except (OSError, ValueError, RecursionError) as e:
        result, why = None, f"{type(e).__name__}: {str(e)[:200]}"
    else:
        why = "not an object with a curve list, a ran_on object and seconds"
    if not (isinstance(result, dict) and isinstance(result.get("curve"), list)
            and all(isinstance(m, dict) and "env_steps" in m for m in result["curve"])
            and isinstance(result.get("ran_on"), dict)
            and isinstance(result.get("seconds"), (int, float))):
        raise TrainError(f"{path} is not a finished run's record ({why}); move it away and "
                         "run the same command again to train the run from its state")
    return result


__all__ = ["MAX_FAILURES", "Trial", "cpus_needed", "experiment_name", "finished", "plan_trials",
           "run_trial", "train_trials"]
