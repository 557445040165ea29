"""``harness generate``: the loop over a task set for one or more FMs, spread over Ray actors.

One actor per model replica hosts the backend (a vLLM engine with its GPUs, a client of an
OpenAI-compatible server, or the embedded model) and runs the loop for a batch of tasks at a
time, in lockstep, so a vLLM engine sees the requests of the whole batch together. The driver
hands batches to idle actors and writes each finished task's artifacts itself, once; a batch
whose actor died (or whose backend failed) goes back to the queue for another actor, up to
``max_tries``. So no task is lost and none is written twice. Finished tasks (a manifest on disk)
are skipped, which is also how an interrupted run resumes.

``workers=0`` and ``--human`` run in this process (a person needs this terminal); the
``reference`` FM writes the reference compiler's LARMs without any model.
"""

from __future__ import annotations

import collections
import os
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

from harness.cluster import init_ray, usable_cores, where
from harness.larm.diagnostics import has_errors
from harness.larm.verifier import verify
from llm_serving.base import FMError
from llm_serving.registry import ModelSpec, get_model, make_backend

from .artifacts import is_done, write_result, writer_lock
from .checks import function_names
from .loop import GenerationConfig, HumanReview, GenerationResult, generate_tasks


#: How long the run waits for a replacement worker when no other worker is left to run
#: batches (a lost node whose CPUs the cluster cannot make up).
REPLACEMENT_WAIT_S = 300.0


@dataclass
class RunSummary:
    fm: str
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # task -> why (nothing written)
    retried: int = 0  # batches run again after their worker died or their backend failed
    statuses: collections.Counter = field(default_factory=collections.Counter)
    fm_seconds: float = 0.0
    harness_seconds: float = 0.0
    wall_seconds: float = 0.0


def reference_result(task) -> GenerationResult:
    """The reference compiler's LARM for ``task`` as a generation result (a baseline row)."""
    ref = task.reference()
    diags = verify(ref.larm, function_names(ref.labeling_source))
    transcript = [{"kind": "reference", "phase": "rm", "round": 0, "t": round(time.time(), 3),
                   "text": "compiled from the task's formal specification"}]
    return GenerationResult(task.id, "invalid" if has_errors(diags) else "verified", ref.larm,
                      ref.labeling_source, diags, transcript, {"rm": True, "labeling": True})


class GenerationWorker:
    """What each Ray actor runs: one backend, the loop over the batches it is given."""

    def __init__(self, spec: ModelSpec, cfg: GenerationConfig, threads: int | None = None):
        os.environ.setdefault("OMP_NUM_THREADS", str(threads or 1))
        self.spec, self.cfg = spec, cfg
        self.backend = make_backend(spec, cfg.seed, threads=threads)

    def pid(self) -> int:
        return os.getpid()

    def run(self, tasks: Sequence) -> list[GenerationResult]:
        results = list(generate_tasks(tasks, self.backend, self.cfg).values())
        for result in results:
            result.ran_on = where()
        return results


def _init_ray(address: str | None) -> None:
    init_ray(address, runtime_env={"env_vars": {
        "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")}} if address is None else None)


def run_pool(spec: ModelSpec, tasks: Sequence, cfg: GenerationConfig, workers: int,
             on_done: Callable[[GenerationResult], None], batch_size: int = 4, max_tries: int = 3,
             address: str | None = None, on_start: Callable[[list], None] | None = None
             ) -> tuple[dict[str, str], int]:
    """Run ``tasks`` on ``workers`` actors; returns ({task id: why} for the batches given up
    on, how many batches were retried). ``on_start(actors)`` is called once the actors are up
    (a test kills one)."""
    import ray
    from ray.exceptions import RayActorError, RayTaskError

    _init_ray(address)
    local = address is None
    gpus = spec.num_gpus if spec.backend == "vllm" and spec.tensor_parallel_size == 1 else 0
    threads = max(1, len(usable_cores()) // max(1, workers)) if local else None
    actor_cls = ray.remote(GenerationWorker).options(num_cpus=1 if not local else 0,
                                                     num_gpus=gpus, max_restarts=0)

    def new_actor():
        return actor_cls.remote(spec, cfg, threads)

    actors = [new_actor() for _ in range(max(1, workers))]
    # Fail early and clearly when the backend cannot start (missing model, no vLLM, ...).
    try:
        ray.get([a.pid.remote() for a in actors])
    except (RayTaskError, RayActorError) as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        raise FMError(f"{spec.name}: the generation workers did not start: "
                      f"{lines[-1] if lines else type(e).__name__}") from None
    if on_start:
        on_start(actors)
    queue = collections.deque((tuple(tasks[i:i + batch_size]), 1)
                              for i in range(0, len(tasks), batch_size))
    # A replacement actor waits for a free CPU: with a node lost, that may be the end of
    # another actor's batch, so it is only handed work once it has started.
    idle, inflight, starting, failed, retried = list(actors), {}, {}, {}, 0

    def give_up_on_the_rest(why: str) -> None:
        failed.update({t.id: why for batch, _ in queue for t in batch})
        queue.clear()

    while queue or inflight:
        while queue and idle:
            batch, tries = queue.popleft()
            actor = idle.pop()
            inflight[actor.run.remote(batch)] = (actor, batch, tries)
        if not inflight and not idle and starting:
            ready, _ = ray.wait(list(starting), num_returns=1, timeout=REPLACEMENT_WAIT_S)
            if not ready:
                give_up_on_the_rest(f"no replacement worker started within "
                                    f"{REPLACEMENT_WAIT_S:.0f} s (the cluster has no free CPU "
                                    "left for one)")
                break
        [ref], _ = ray.wait(list(inflight) + list(starting), num_returns=1)
        if ref in starting:
            actor = starting.pop(ref)
            try:
                ray.get(ref)
                idle.append(actor)
            except (RayActorError, RayTaskError) as e:
                if not (idle or inflight or starting):  # no worker is left to run the rest
                    give_up_on_the_rest(f"every worker was lost; the last replacement "
                                        f"failed: {e}")
            continue
        actor, batch, tries = inflight.pop(ref)
        try:
            results = ray.get(ref)
        except (RayActorError, RayTaskError) as e:
            died = isinstance(e, RayActorError)
            why = "its worker died" if died else f"{type(e.cause or e).__name__}: {e.cause or e}"
            if died:
                actor = new_actor()  # the replacement takes the dead one's place
                starting[actor.pid.remote()] = actor
            else:
                idle.append(actor)
            if tries < max_tries:
                queue.append((batch, tries + 1))
                retried += 1
            else:
                failed.update({t.id: f"gave up after {tries} tries: {why}" for t in batch})
            continue
        idle.append(actor)
        for result in results:
            on_done(result)
    for actor in actors + idle + list(starting.values()):
        ray.kill(actor, no_restart=True)
    return failed, retried


def generate(taskset, fms: Sequence[str], out: str, cfg: GenerationConfig = GenerationConfig(),
             workers: int = 1, address: str | None = None, batch_size: int = 4,
             human: Callable[[HumanReview], str] | None = None, tasks: Sequence | None = None,
             models: Sequence[str] = (), progress: bool = True,
             on_start: Callable[[list], None] | None = None) -> list[RunSummary]:
    """Generate artifacts for ``tasks`` (default: all tasks of ``taskset``) with each FM,
    holding ``out``'s one-writer lock throughout."""
    tasks = list(taskset.tasks if tasks is None else tasks)
    with writer_lock(out):
        return _generate(taskset, fms, out, cfg, workers, address, batch_size, human, tasks,
                         models, progress, on_start)


def _generate(taskset, fms, out, cfg, workers, address, batch_size, human, tasks, models,
              progress, on_start) -> list[RunSummary]:
    from harness.progress import progress_bar

    summaries = []
    for fm in fms:
        spec = get_model(fm, models)
        summary = RunSummary(fm)
        start = time.perf_counter()
        todo = []
        for t in tasks:
            (summary.skipped if is_done(out, fm, t.id) else todo).append(t.id)
        todo_tasks = [t for t in tasks if t.id in set(todo)]
        manifest = {"taskset": taskset.name, "taskset_path": taskset.path, "fm": spec.record(),
                    "config": cfg.record(), "seed": cfg.seed,
                    "mode": "human" if human else "fm"}
        # no bar for an FM whose every task is already written (a re-run): not a "0/0"
        with progress_bar(fm, len(todo_tasks), progress and bool(todo_tasks)) as bar:

            def on_done(result: GenerationResult) -> None:
                write_result(out, fm, result, manifest)
                summary.written.append(result.task_id)
                summary.statuses[result.status] += 1
                summary.fm_seconds += result.fm_seconds
                summary.harness_seconds += result.harness_seconds
                bar.advance(note=f"{result.task_id}: {result.status}")

            if spec.backend == "reference":
                for t in todo_tasks:
                    started = time.perf_counter()
                    result = reference_result(t)
                    result.harness_seconds = time.perf_counter() - started
                    on_done(result)
            elif human is not None or workers == 0:
                backend = make_backend(spec, cfg.seed)
                try:
                    for i in range(0, len(todo_tasks), batch_size):
                        generate_tasks(todo_tasks[i:i + batch_size], backend, cfg, human,
                                       on_done)
                finally:
                    backend.close()
            elif todo_tasks:
                summary.failed, summary.retried = run_pool(
                    spec, todo_tasks, cfg, workers, on_done, batch_size, address=address,
                    on_start=on_start)
        summary.wall_seconds = time.perf_counter() - start
        summaries.append(summary)
    return summaries
