"""The harness on a real 2-node Ray cluster (two ``ray start`` processes on this machine, see
``ray_cluster.py``): ``harness generate``, ``train`` and ``evaluate`` with ``--address``, where
their work ran, and a node killed (SIGKILL of its raylet and workers) in the middle of each.

Every command runs as a user runs it, a ``harness`` process that connects to the cluster.
Each node has one CPU, so two workers, env runners or rollouts take one node each."""

from __future__ import annotations

import calendar
import json
import os
import shutil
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


# CI's 2-node test is the sweep's below; a lost generation worker is test_generation_pool's
@pytest.mark.slow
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


# Slow: RLlib's own restart of a lost env runner. CI keeps the harness's recovery from a lost
# node (the sweep tests below: a trial resumes on the other node from its checkpoint).
@pytest.mark.slow
def test_training_on_two_nodes_goes_on_when_one_node_dies(two_nodes, tmp_path):
    """DQN with two remote env runners (the lean step samples on them while it learns). Node
    b is lost mid-training and a new node c joins, as an autoscaler would add one: RLlib
    restarts the lost runner there and training reaches its budget."""
    nodes = two_nodes.alive()
    steps = 12_000
    proc = harness(two_nodes, "train", "--taskset", "minigrid-doorkey", "--task",
                   "doorkey-5x5", "--algo", "dqn", "--steps", str(steps),
                   "--num-env-runners", "2", "--checkpoint-every", "1", "--out",
                   str(tmp_path), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db",
                   wait=False)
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
                       "rollout_steps=128", "--out", str(out), "--tracking-uri",
                       f"sqlite:///{out}/mlflow.db")
    assert rc == 0, text[-3000:]
    return str(next(out.rglob("policy")))


EVAL = ["--split", "train", "--task", "doorkey-5x5", "--seeds", "0,1,2,3", "--episodes", "4"]


def _episodes(path: Path) -> dict:
    results = json.loads(path.read_text())["results"]
    return {(r["task_id"], r["seed"]): {k: r[k] for k in ("success", "return_env",
                                                          "return_rm", "length", "reached")}
            for r in results}


@pytest.mark.slow  # 2.5 min; CI's 2-node test is the sweep's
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


# --- harness sweep: trials placed over both nodes, a lost node, a lost driver -------------

def _grid(tmp_path) -> str:
    """Four short PPO trials (two arms x two seeds, 2,048 env steps, a checkpoint every
    iteration of 256 steps) on a one-task DoorKey set."""
    from tasksets import registry

    ref = tmp_path / "reference" / "minigrid"
    ref.mkdir(parents=True)
    for name in ("doorkey.rm", "doorkey_labels.py"):
        shutil.copy(f"{registry.HERE}/reference/minigrid/{name}", ref / name)
    taskset = tmp_path / "dk5.yaml"
    taskset.write_text(
        "name: dk5\ndescription: one DoorKey task\nfamily: minigrid\ntasks:\n"
        "  - id: dk5\n    env: MiniGrid-DoorKey-5x5-v0\n"
        "    mission: use the key to open the door and then get to the goal\n"
        "    spec: {family: doorkey, size: 5}\n    larm: reference/minigrid/doorkey.rm\n"
        "    labels: reference/minigrid/doorkey_labels.py\n    split: train\n")
    grid = tmp_path / "four.yaml"
    grid.write_text(f"tasksets: [{taskset}]\nvariants: [full, baseline]\ntrain_seeds: [0, 1]\n"
                    "budget: smoke\nsteps: 2048\ncheckpoint_every: 1\neval_seeds: [0]\n"
                    "episodes: 1\nsplits: [train]\n")
    return str(grid)


def _states(folder: Path) -> list[dict]:
    out = []
    for path in folder.rglob("state.json"):
        try:
            out.append(json.loads(path.read_text()))
        except ValueError:  # being replaced this instant
            pass
    return out


def _wait(proc, condition, what: str):
    deadline = time.monotonic() + COMMAND_TIMEOUT_S
    while not (found := condition()):
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended before {what}:\n{proc.stdout.read()[-3000:]}")
        assert time.monotonic() < deadline, f"no {what} within {COMMAND_TIMEOUT_S} s"
        time.sleep(0.2)
    return found


def test_a_sweep_spreads_over_both_nodes_and_a_lost_nodes_trial_resumes_on_the_other(
        two_nodes, tmp_path):
    nodes = two_nodes.alive()
    storage = tmp_path / "storage"  # one folder both nodes reach, as NFS would be
    args = ["sweep", _grid(tmp_path), "--storage", str(storage),
            "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]
    proc = harness(two_nodes, *args, wait=False)

    def on_b():  # a trial of node b with two checkpoints on record
        return [s for s in _states(storage / "four" / "dk5")
                if s["ran_on"]["drivers"][-1] == nodes["node_b"]
                and len(s["curve"]) >= 2]

    (seen,) = _wait(proc, on_b, "trial training on node b")[:1]
    killed = time.monotonic()
    two_nodes.kill_node("b")
    rc, out = finish(proc)
    assert rc == 0, out[-3000:]
    results = json.loads((storage / "four" / "results.json").read_text())
    trials = results["trials"]
    assert len(trials) == 4 and all(t["env_steps"] >= 2048 for t in trials)
    assert {n for t in trials for n in t["ran_on"]} == {nodes["node_a"], nodes["node_b"]}
    # the trial b was training went on on a, from its last checkpoint, not from the start
    [lost] = [t for t in trials if (t["seed"], t["arm"]) == (seen["config"]["seed"],
                                                            seen["config"]["variant"])]
    assert lost["ran_on"] == [nodes["node_b"], nodes["node_a"]]
    assert len(lost["resumed_from"]) == 1
    assert seen["curve"][-1]["env_steps"] <= lost["resumed_from"][0] < 2048
    assert {(a["arm"], a["split"]) for a in results["arms"]} == {("full", "train"),
                                                                ("baseline", "train")}
    print(f"node b lost {time.monotonic() - killed:.0f} s before the sweep ended; "
          f"resumed from {lost['resumed_from'][0]:.0f} steps")
    # CI's real sweep is this one (test_sweep's on one machine is slow): its report, plot and
    # provenance, a thread per trial, and the same command again training nothing
    four = storage / "four"
    assert "training episodes' success (last tenth)" in (four / "results.md").read_text()
    assert (four / "dk5-success.png").read_bytes()[:4] == b"\x89PNG"
    assert results["command"].startswith("harness sweep ") and results["provenance"]
    assert "training seeds" in results["protocol"]
    # two seeds an arm: intervals and P(full > baseline) over training seeds
    assert {(a["success_iqm"]["over"], a["success_iqm"]["runs"]) for a in results["arms"]} \
        == {("training-seeds", 2)}
    [compared] = results["comparisons"]
    assert compared["pair"] == "full > baseline" and compared["runs"] == [2, 2]
    assert "P(X > Y)" in (four / "results.md").read_text()
    assert {s["config"]["overrides"]["torch_threads"] for s in _states(four / "dk5")} == {1}
    rc, out = harness(two_nodes, *args)
    assert rc == 0 and "every trial is done (4): nothing to train" in out, out[-3000:]
    assert json.loads((four / "results.json").read_text())["trained_now"] == 0


# 2.5 min; CI keeps the 2-node sweep above: a lost node, and a rerun that trains nothing
@pytest.mark.slow
def test_a_sweep_whose_driver_is_killed_resumes_and_retrains_nothing_that_finished(
        two_nodes, tmp_path):
    storage = tmp_path / "storage"
    args = ["sweep", _grid(tmp_path), "--storage", str(storage),
            "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]
    proc = harness(two_nodes, *args, wait=False)
    runs = storage / "four" / "dk5"  # the run folders (Tune's copies are under trials-*)

    def two_done_one_going():  # more states than results: a trial is training
        done = list(runs.rglob("trained.json"))
        return done if len(done) >= 2 and len(_states(runs)) > len(done) else None

    _wait(proc, two_done_one_going, "two finished trials and one training")
    proc.kill()  # SIGKILL: no handler runs, as after a preemption
    proc.communicate()
    done = {str(p.parent): json.loads(p.read_text()) for p in runs.rglob("trained.json")}
    rc, out = harness(two_nodes, *args)
    assert rc == 0, out[-3000:]
    assert f"{len(done)} of 4 trials are done" in out
    results = json.loads((storage / "four" / "results.json").read_text())
    assert len(results["trials"]) == 4 and all(t["env_steps"] >= 2048
                                               for t in results["trials"])
    assert results["trained_now"] == 4 - len(done)
    by_dir = {t["run_dir"]: t for t in results["trials"]}
    for run_dir, before in done.items():  # read back, not trained again
        after = by_dir[run_dir]
        assert after["iterations"] == len(before["curve"])
        assert after["wall_s"] == round(before["seconds_total"], 1)
