"""Generation spread over Ray actors, for real: the embedded model in each actor, one actor
killed (SIGKILL) in the middle of a run, and a backend that cannot start."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from harness.generation.artifacts import is_done, read_artifact
from harness.generation.loop import GenerationConfig
from harness.generation.runner import generate
from llm_serving import FMError
from tasksets.registry import load_taskset

ray = pytest.importorskip("ray")
#: One short, truncated answer per task: a few seconds each, the real model all the same.
SHORT = GenerationConfig(rounds=1, repairs=0, max_tokens_rm=64, max_tokens_critic=16,
                         max_tokens_labeling=24, max_tokens_instructions=24, samples=4,
                         rm_grammar_limits=(6, 8, 4, 12))


@pytest.fixture(scope="module")
def local_ray():
    ray.shutdown()  # this module's Ray has JAX on the CPU for its actors
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"JAX_PLATFORMS": "cpu"}})
    yield
    ray.shutdown()


def test_a_killed_actor_loses_no_task_and_duplicates_none(local_ray, tmp_path):
    ts = load_taskset("minigrid-doorkey")
    tasks = ts.tasks[:3]
    killed: list[int] = []

    def kill_one_mid_run(actors):
        pid = ray.get(actors[0].pid.remote())

        def kill():
            time.sleep(1.5)  # both actors are busy with their first task by then
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        threading.Thread(target=kill, daemon=True).start()

    [summary] = generate(ts, ["smollm2-135m"], str(tmp_path), SHORT, workers=2, batch_size=1,
                         tasks=tasks, progress=False, on_start=kill_one_mid_run)
    assert killed, "the fault was never injected"
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)
    ids = [t.id for t in tasks]
    assert sorted(summary.written) == sorted(ids) and summary.failed == {}
    assert summary.retried >= 1  # the dead actor's batch ran again elsewhere
    for task_id in ids:
        assert is_done(str(tmp_path), "smollm2-135m", task_id)
        assert read_artifact(str(tmp_path), "smollm2-135m", task_id).manifest["task_id"] == \
            task_id
    # Nothing half-written is left beside the artifacts.
    assert sorted(os.listdir(tmp_path / "smollm2-135m")) == sorted(ids)


def test_workers_whose_backend_cannot_start_fail_clearly(local_ray, tmp_path):
    registry = tmp_path / "models.yaml"
    registry.write_text("ghost:\n  backend: embedded\n  family: none\n  params_b: 1\n"
                        "  model: no-such-model.gguf\n")
    ts = load_taskset("minigrid-doorkey")
    with pytest.raises(FMError, match=r"ghost: the generation workers did not start.*no GGUF"):
        generate(ts, ["ghost"], str(tmp_path / "out"), SHORT, workers=1, tasks=ts.tasks[:1],
                 models=[str(registry)], progress=False)
