"""The harness on a real 2-node Ray cluster (two ``ray start`` processes on this machine, see
``ray_cluster.py``): ``harness generate``, ``train`` and ``evaluate`` with ``--address``, where
their work ran, and a node killed (SIGKILL of its raylet and workers) in the middle of each.

Every command runs as a user runs it, a ``harness`` process that connects to the cluster.
Each node has one CPU, so two workers, env runners or rollouts take one node each."""

from __future__ import annotations

import calendar
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ray_cluster import start_cluster

HARNESS = str(Path(sys.executable).parent / "harness")
#: Bounds each command: a hang fails the test instead of stalling CI.
COMMAND_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def cluster():
    c = start_cluster(("a", "b"))
    yield c
    c.shutdown()


@pytest.fixture
def two_nodes(cluster):
    """The cluster with nodes a and b up and no other (a test before may have killed b, or
    failed before it took away a node it added)."""
    alive = cluster.alive()
    for resource in alive:
        if resource not in ("node_a", "node_b"):
            cluster.kill_node(resource.removeprefix("node_"))
    if "node_b" not in alive:
        cluster.add_node("b")
    return cluster


def harness(cluster, *args, wait: bool = True):
    """``harness ARGS --address <cluster>``; a finished process's (rc, output) or, with
    ``wait=False``, the running process."""
    cmd = [HARNESS, *args] + (["--address", cluster.address] if cluster else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**(cluster.environ() if cluster else os.environ),
                                 "COLUMNS": "200"})  # tables wide enough to read back
    return finish(proc) if wait else proc


def finish(proc) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=COMMAND_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"timed out after {COMMAND_TIMEOUT_S} s:\n{out[-3000:]}")
    assert "Traceback" not in out, out[-3000:]
    return proc.returncode, out


def test_generation_on_two_nodes_loses_no_task_when_one_node_dies(two_nodes, tmp_path):
    nodes = two_nodes.alive()
    proc = harness(two_nodes, "generate", "--taskset", "minigrid-doorkey", "--fm",
                   "smollm2-135m", "--rounds", "1", "--repairs", "0", "--max-tokens", "24",
                   "--workers", "2", "--batch", "1", "--out", str(tmp_path), wait=False)
    two_nodes.wait_running("b", "GenerationWorker.run")  # node b is in the middle of a task
    killed_at = time.time()
    two_nodes.kill_node("b")
    rc, out = finish(proc)
    assert rc == 0, out[-3000:]
    tasks = ["doorkey-5x5", "doorkey-6x6", "doorkey-8x8", "doorkey-8x8-fixed", "doorkey-16x16"]
    # Each task once: no second copy (.prev-*) and no half-written folder beside them.
    assert sorted(os.listdir(tmp_path / "smollm2-135m")) == sorted(tasks)
    manifests = [json.loads((tmp_path / "smollm2-135m" / t / "manifest.json").read_text())
                 for t in tasks]
    ran_on = {m["ran_on"]["ray_node"] for m in manifests}
    assert ran_on <= {nodes["node_a"], nodes["node_b"]}
    # What was written after the kill was generated on the node that is left.
    late = [m for m in manifests if calendar.timegm(time.strptime(
        m["written"], "%Y-%m-%dT%H:%M:%SZ")) > killed_at + 1]
    assert late and all(m["ran_on"]["ray_node"] == nodes["node_a"] for m in late)
    # The batch node b was running went back to the queue ("retried" column).
    [row] = [line for line in out.splitlines() if line.startswith("│") and "smollm2" in line]
    assert row.split("│")[8].strip() not in ("", "0"), out[-2000:]


def test_training_on_two_nodes_goes_on_when_one_node_dies(two_nodes, tmp_path):
    """DQN with two remote env runners (the lean step samples on them while it learns). Node
    b is lost mid-training and a new node c joins, as an autoscaler would add one: RLlib
    restarts the lost runner there and training reaches its budget."""
    nodes = two_nodes.alive()
    steps = 12_000
    proc = harness(two_nodes, "train", "--taskset", "minigrid-doorkey", "--task",
                   "doorkey-5x5", "--algo", "dqn", "--steps", str(steps),
                   "--num-env-runners", "2", "--checkpoint-every", "1", "--out",
                   str(tmp_path), wait=False)
    # state.json is written after the first iteration: kill b only once that one is on record
    # (a fixed wait was too short on a slower machine, and its first iteration saw the loss).
    deadline = time.monotonic() + COMMAND_TIMEOUT_S
    while not any(tmp_path.rglob("state.json")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read()
        time.sleep(0.2)
    two_nodes.kill_node("b")
    two_nodes.add_node("c")
    rc, out = finish(proc)
    assert rc == 0, out[-3000:]
    state = json.loads(next(tmp_path.rglob("state.json")).read_text())
    curve = state["curve"]
    assert curve[-1]["env_steps"] >= steps
    # Lost and brought back: a restart, and two healthy runners at the end. (Whether an
    # iteration saw one runner only depends on when Ray restarted it: not asserted.)
    assert curve[-1]["env_runner_restarts"] >= 1 and curve[-1]["env_runners_healthy"] == 2
    assert curve[0]["env_runner_restarts"] == 0
    # The runners ran on a and b, then on a and the new node c.
    alive = two_nodes.alive()
    assert set(state["ran_on"]["env_runners"]) == {nodes["node_a"], nodes["node_b"],
                                                  alive["node_c"]}
    assert state["ran_on"]["driver"]["ray_node"] == nodes["node_a"]  # the head


@pytest.fixture(scope="module")
def ppo_policy(tmp_path_factory) -> str:
    """A briefly trained PPO policy: it samples its actions, so episodes differ by seed and
    the comparison below compares something."""
    out = tmp_path_factory.mktemp("ppo")
    rc, text = harness(None, "train", "--taskset", "minigrid-doorkey", "--task", "doorkey-5x5",
                       "--algo", "ppo", "--steps", "512", "--hp", "num_envs=2", "--hp",
                       "rollout_steps=128", "--out", str(out))
    assert rc == 0, text[-3000:]
    return str(next(out.rglob("policy")))


EVAL = ["--split", "train", "--task", "doorkey-5x5", "--seeds", "0,1,2,3", "--episodes", "4"]


def _episodes(path: Path) -> dict:
    results = json.loads(path.read_text())["results"]
    return {(r["task_id"], r["seed"]): {k: r[k] for k in ("success", "return_env",
                                                          "return_rm", "length", "reached")}
            for r in results}


def test_evaluation_on_two_nodes_equals_one_node_and_reruns_a_lost_nodes_rollouts(
        two_nodes, ppo_policy, tmp_path):
    nodes = two_nodes.alive()
    rc, out = harness(None, "evaluate", ppo_policy, *EVAL, "--json", str(tmp_path / "one.json"))
    assert rc == 0, out[-3000:]
    rc, out = harness(two_nodes, "evaluate", ppo_policy, *EVAL, "--json",
                      str(tmp_path / "two.json"))
    assert rc == 0, out[-3000:]
    one, two = _episodes(tmp_path / "one.json"), _episodes(tmp_path / "two.json")
    assert len(one) == 4 and all(len(r["length"]) == 4 for r in one.values())
    assert len({json.dumps(r) for r in one.values()}) > 1, "the seeds' episodes do not differ"
    assert two == one  # seeded rollouts: the same episodes wherever they ran
    spread = {r["ran_on"]["ray_node"] for r in
              json.loads((tmp_path / "two.json").read_text())["results"]}
    assert spread == {nodes["node_a"], nodes["node_b"]}

    proc = harness(two_nodes, "evaluate", ppo_policy, *EVAL, "--json",
                   str(tmp_path / "lost.json"), wait=False)
    two_nodes.wait_running("b", "rollout")  # node b is rolling a seed out
    two_nodes.kill_node("b")
    rc, out = finish(proc)
    assert rc == 0, out[-3000:]
    assert _episodes(tmp_path / "lost.json") == one  # nothing lost, nothing changed
    ran = {r["ran_on"]["ray_node"] for r in
           json.loads((tmp_path / "lost.json").read_text())["results"]}
    assert ran == {nodes["node_a"]}  # b's rollout ran again on a
