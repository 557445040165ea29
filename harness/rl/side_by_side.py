"""Several training runs at once on one machine, one pinned share of its cores each.

Why: on 2 cores one XLand PPO run is bound by its learner, and a second core makes it only
1.31x faster than one core does; two runs pinned to one core each train 1.45x as many env
steps per second as the same two one after the other (README, "Where the recurrent
module's time goes"). ``harness run`` trains a variant per arm and seed, so it has several
runs to give the cores.

How: each slot is a Ray actor that holds ``cores // slots`` of the cores this process may
use, pins itself to them (``os.sched_setaffinity``, before JAX or torch start their thread
pools) and trains one run after another with :func:`harness.rl.train.train`, torch's threads
set to its share. The parent shows one progress bar per run. A run that fails does not stop
the others: every run that can finish does (and a re-run resumes the rest), then the first
failure is raised, naming its run folder.

Where it applies: runs that sample in their own process (no remote env runners: PPO and
SAC; DQN and Rainbow keep one remote runner on 2+ cores, so a run needs two cores and on 2
cores they train one after the other), on a local Ray. On a cluster (``--address``) runs
stay one after the other: an actor on another node would write its run folder there.
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any, Sequence

from .config import TrainConfig

#: How often the parent asks the slots how far their runs are.
POLL_S = 1.0


def usable_cores() -> list[int]:
    """The cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux: no affinity masks, every core
        return list(range(os.cpu_count() or 1))


def cpus_per_run(cfg: TrainConfig) -> int:
    """The cores one run keeps busy: its own process and each remote env runner."""
    from .train import default_env_runners

    runners = (default_env_runners(cfg.algo) if cfg.num_env_runners is None
               else cfg.num_env_runners)
    return 1 + runners


def plan_slots(cfgs: Sequence[TrainConfig], cores: Sequence[int]) -> list[list[int]]:
    """The core set of each slot: as many slots as fit (at most one per run), the cores
    split evenly among them; one slot (no pinning) where runs cannot share the machine:
    fewer than two runs, a remote runner that needs more cores, or a cluster address."""
    if len(cfgs) < 2 or any(c.address for c in cfgs):
        return [list(cores)]
    slots = min(len(cfgs), len(cores) // max(cpus_per_run(c) for c in cfgs))
    if slots < 2:
        return [list(cores)]
    share = len(cores) // slots
    return [list(cores[i * share:(i + 1) * share]) for i in range(slots)]


def _threads(cfg: TrainConfig, preset_name: str, n: int) -> TrainConfig:
    """``cfg`` with torch's threads set to its slot's ``n`` cores, where its preset has the
    knob (the PPO presets); the run records it as the hyperparameter it ran with."""
    from .presets import PRESETS

    if "torch_threads" not in PRESETS.get(preset_name, {}):
        return cfg
    return replace(cfg, overrides={**cfg.overrides, "torch_threads": n})


class _Slot:
    """A Ray actor: a pinned share of the cores that trains one run at a time. Threaded
    (``max_concurrency=2``) so that the parent can ask how far a run is while it trains."""

    def __init__(self, cores: list[int]):
        if cores and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, cores)
        self.seen: dict[str, tuple[float, float]] = {}  # run folder -> (steps, steps/s)

    def train(self, cfg: TrainConfig) -> dict[str, Any]:
        from harness.errors import HarnessError

        from .train import train

        def seen(metrics: dict) -> None:
            self.seen[cfg.run_dir] = (metrics["env_steps"], metrics.get("env_steps_per_s", 0.0))

        try:
            return train(cfg, progress=False, on_iteration=seen)
        except HarnessError as e:  # a clear message, not a remote traceback
            return {"error": f"{type(e).__name__}: {e}", "run_dir": cfg.run_dir}
        except Exception as e:  # noqa: BLE001 - the other slots' runs go on all the same
            import traceback

            where = traceback.extract_tb(e.__traceback__)[-1]
            return {"error": f"{type(e).__name__}: {e} (at {where.filename}:{where.lineno})",
                    "run_dir": cfg.run_dir}

    def progress(self) -> dict[str, tuple[float, float]]:
        return dict(self.seen)


def train_side_by_side(cfgs: Sequence[TrainConfig], progress: bool = True
                       ) -> list[dict[str, Any]]:
    """Train every run of ``cfgs``; returns their results (:func:`train`'s dicts) in order.
    Runs go side by side where :func:`plan_slots` finds room, else one after the other,
    each with its own progress bar."""
    from tasksets.registry import load_taskset

    from .presets import preset
    from .train import open_experiment, train

    cfgs = list(cfgs)
    tasksets = {c.taskset: load_taskset(c.taskset) for c in cfgs}  # each set's YAML once
    presets = [tasksets[c.taskset].tasks[0].kind.preset(c.algo) for c in cfgs]
    for c, name in zip(cfgs, presets):  # a bad hyperparameter: an error before any run starts
        preset(name, c.overrides)
    slots = plan_slots(cfgs, usable_cores())
    if len(slots) < 2:
        return [train(c, progress=progress) for c in cfgs]
    for c in {(c.tracking_uri, c.out, c.taskset): c for c in cfgs}.values():
        open_experiment(c, tasksets[c.taskset].name)
    # each slot's share of the cores: torch's threads and the actor's Ray CPUs
    return _pool([_threads(c, name, len(slots[0])) for c, name in zip(cfgs, presets)], slots,
                 progress)


def _pool(cfgs: list[TrainConfig], slots: list[list[int]], progress: bool) -> list[dict]:
    import ray

    from harness.cluster import init_ray
    from harness.progress import progress_bars

    from .config import TrainError

    init_ray()
    actor = ray.remote(_Slot)
    # a run's remote env runners reserve their own Ray CPUs, out of its slot's share
    runners = max(cpus_per_run(c) for c in cfgs) - 1
    workers = [actor.options(num_cpus=len(cores) - runners, max_concurrency=2).remote(cores)
               for cores in slots]
    results: list[dict | None] = [None] * len(cfgs)
    todo = list(range(len(cfgs)))
    running: dict[Any, tuple[int, int]] = {}  # object ref -> (run index, slot index)
    labels = [f"{c.algo}/{c.variant} seed {c.seed}" + (f" ({c.tasks[0]})" if len(c.tasks) == 1
                                                        else "") for c in cfgs]
    try:
        with progress_bars([(label, c.steps) for label, c in zip(labels, cfgs)], progress,
                           "steps") as bars:
            free = list(range(len(workers)))
            while todo or running:
                while todo and free:
                    i, w = todo.pop(0), free.pop(0)
                    running[workers[w].train.remote(cfgs[i])] = (i, w)
                done, _ = ray.wait(list(running), num_returns=1, timeout=POLL_S)
                for ref in done:
                    i, w = running.pop(ref)
                    results[i] = ray.get(ref)
                    free.append(w)
                    if "error" not in results[i]:
                        bars[i].update(results[i]["curve"][-1]["env_steps"]
                                       if results[i]["curve"] else 0, note="done")
                    else:
                        bars[i].update(0, note="failed")
                for seen in ray.get([w.progress.remote() for w in workers]):
                    for i, c in enumerate(cfgs):
                        if c.run_dir in seen and results[i] is None:
                            steps, rate = seen[c.run_dir]
                            bars[i].update(steps, note=f"{rate:,.0f}/s")
    finally:
        for w in workers:
            ray.kill(w)
    failed = [r for r in results if r is not None and "error" in r]
    if failed:
        others = f" ({len(failed) - 1} more failed)" if len(failed) > 1 else ""
        raise TrainError(f"training run {failed[0]['run_dir']}: {failed[0]['error']}{others}; "
                         "the other runs finished, and a re-run resumes where each stopped")
    return results  # type: ignore[return-value]


__all__ = ["cpus_per_run", "plan_slots", "train_side_by_side", "usable_cores"]
