"""Two processes at once on one store, for real: separate Python processes, released together
by a file barrier at the moment that matters (the first open of a store that does not exist
yet; the instant after each has seen that an entry name is free)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from leaderboards.store import Store

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

RACER = r"""
import os, sys, time
from leaderboards.store import BoardError, Record, Store

uri, name, digest, barrier, me, hold = sys.argv[1:7]

def both(tag):
    open(os.path.join(barrier, f"{tag}-{me}"), "w").close()
    deadline = time.time() + 120
    while sum(f.startswith(tag + "-") for f in os.listdir(barrier)) < 2:
        if time.time() > deadline:
            sys.exit(f"barrier {tag}: the other process never came")
        time.sleep(0.005)

both("open")
store = Store(uri)  # both open (and, for a new file, create) the store at once
if hold == "1":  # hold both at the instant the name has been seen free
    real_find, held = Store.find, []

    def find(self, board, entry=None, digest=None, active=False):
        out = real_find(self, board, entry, digest, active)
        if entry is not None and out is None and not held:
            held.append(True)
            both("record")
        return out

    Store.find = find
record = Record(entry=name, board="policy/xland-1", taskset="xland-1", taskset_version="v1",
                digest=digest, source="submission")
try:
    got = store.record(record, {"train.success.iqm": 0.5}, {}, {"train": {}})
    print("LANDED", got.run_id, got.entry)
except BoardError as e:
    print("REFUSED", e)
"""


def _race(tmp_path, uri: str, name: str, hold: bool = True, round_: int = 0) -> list[str]:
    barrier = tmp_path / "barrier"
    barrier.mkdir(exist_ok=True)
    for f in barrier.iterdir():
        f.unlink()
    env = {**os.environ, "PYTHONPATH": ROOT}
    procs = [subprocess.Popen([sys.executable, "-c", RACER, uri, name, f"digest-{round_}-{me}",
                               str(barrier), str(me), "1" if hold else "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env, cwd=ROOT) for me in (0, 1)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
        outs.append(out.strip().splitlines()[-1])
    return outs


@pytest.mark.parametrize("existing_board", [False, True])
def test_two_racing_submissions_for_one_name_land_once(tmp_path, existing_board):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    if existing_board:  # the board and another entry are there already
        from leaderboards.store import Record
        Store(uri).record(Record(entry="earlier", board="policy/xland-1", taskset="xland-1",
                                 taskset_version="v1", digest="d-earlier"), {}, {}, {})
    outs = _race(tmp_path, uri, "my-ppo")
    assert sorted(o.split()[0] for o in outs) == ["LANDED", "REFUSED"], outs
    refused = next(o for o in outs if o.startswith("REFUSED"))
    assert "the entry name 'my-ppo' is taken" in refused
    entries = [r for r in Store(uri).entries("policy/xland-1")
               if r.data.tags.get("entry") == "my-ppo"]
    assert len(entries) == 1 and entries[0].info.status == "FINISHED"
    # Two more submissions under the name, with other checkpoints: both refused.
    again = _race(tmp_path, uri, "my-ppo", hold=False, round_=1)
    assert all(o.startswith("REFUSED") for o in again), again


def test_two_processes_opening_a_new_store_at_once_both_work(tmp_path):
    uri = f"sqlite:///{tmp_path}/fresh/mlflow.db"  # neither the file nor its folder exists
    outs = _race(tmp_path, uri, "a-name", hold=False)
    assert sorted(o.split()[0] for o in outs) == ["LANDED", "REFUSED"], outs
    assert len(Store(uri, read_only=True).entries("policy/xland-1")) == 1


OPENER = r"""
import os, sys, time
from harness.rl.config import TrainConfig
from harness.rl.train import open_experiment

uri, barrier, me = sys.argv[1:4]
open(os.path.join(barrier, f"open-{me}"), "w").close()
while sum(f.startswith("open-") for f in os.listdir(barrier)) < 2:
    time.sleep(0.005)
open_experiment(TrainConfig(taskset="xland-1", tracking_uri=uri), "xland-1")
print("OPENED")
"""


def test_two_trainers_opening_a_new_store_at_once_both_work(tmp_path):
    """Two `harness train` processes on one store that does not exist yet: without the lock
    one of them died in MLflow's schema migration."""
    import mlflow

    uri = f"sqlite:///{tmp_path}/fresh/mlflow.db"
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    procs = [subprocess.Popen([sys.executable, "-c", OPENER, uri, str(barrier), str(me)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": ROOT}, cwd=ROOT)
             for me in (0, 1)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0 and out.strip().endswith("OPENED"), err[-2000:]
    names = [e.name for e in mlflow.MlflowClient(uri).search_experiments()]
    assert names.count("train/xland-1") == 1
