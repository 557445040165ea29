"""``harness sweep`` on one machine: a grid's errors before anything runs, its plan, and a
short sweep trained as Tune trials, whose second run trains nothing. (The same on a 2-node
cluster, with a node and the driver killed: test_multinode.py.)"""

from __future__ import annotations

import json
import os
import re

import pytest
from typer.testing import CliRunner

from harness.cli import app

GOOD = "tasksets: [xland-1]\nvariants: [full, baseline]\ntrain_seeds: [0, 1]\nbudget: smoke\n"


def _sweep(tmp_path, text: str, *args: str):
    grid = tmp_path / "grid.yaml"
    grid.write_text(text)
    return CliRunner().invoke(app, ["sweep", str(grid), "--storage", str(tmp_path / "runs"),
                                    *args])


@pytest.mark.parametrize("text, message", [
    ("tasksets: [xland-1]\nseeds: [0]\n", "seeds: not a key of a sweep"),
    ("tasksets: [xland-99]\n", "xland-99"),
    ("tasksets: [xland-1]\nvariants: [full, fast]\n", "--variant fast: use a variant"),
    ("tasksets: [xland-1]\nalgos: [sac]\n", "--algo sac: XLand-MiniGrid trains with"),
    ("tasksets: [xland-1]\nvariants: []\n", "variants is an empty list"),
    ("variants: [full]\n", "tasksets: give the task sets"),
    ("tasksets: [xland-1]\nsplits: [test]\n", "splits ['test']"),
    ("tasksets: [xland-1]\ntrain_seeds: [0, 0]\n", "--train-seeds 0,0: give distinct"),
    ("tasksets: [xland-1]\nhp: [{lr: fast}]\n", "lr"),
    ("tasksets: [xland-1]\nlearner_gpus: 1\n", "asks for 1 GPUs; no node has more than 0"),
    ("- xland-1\n", "expected a mapping"),
])
def test_a_bad_grid_is_one_message_and_exit_2_before_anything_runs(tmp_path, text, message):
    result = _sweep(tmp_path, text, "--plan")
    assert result.exit_code == 2, result.output
    assert message in result.output and "grid.yaml" in result.output, result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*.json"))


def test_the_plan_lists_every_trial_with_its_resources_and_runs_nothing(tmp_path):
    result = _sweep(tmp_path, GOOD, "--plan")
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if "xland-1" in line and "ppo" in line]
    assert len(rows) == 4  # 2 variants x 2 seeds
    assert all("4,096" in row for row in rows)  # the smoke budget's steps
    assert re.search(r"on this cluster's \d+ CPUs", result.output)
    assert "nothing was run" in result.output
    assert not any((tmp_path / "runs").rglob("state.json"))


# 3.5 min under CI's load; CI's real sweep is the 2-node one (test_multinode.py), which
# checks the same report and rerun
@pytest.mark.slow
def test_a_sweep_trains_its_trials_and_the_same_command_again_trains_nothing(tmp_path):
    text = ("tasksets: [xland-1]\nvariants: [full, baseline]\ntrain_seeds: [0]\n"
            "budget: smoke\nsteps: 2048\neval_seeds: [0]\nepisodes: 2\nsplits: [train]\n")
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    first = _sweep(tmp_path, text, "--tracking-uri", uri)
    assert first.exit_code == 0, first.output
    out = tmp_path / "runs" / "grid"
    results = json.loads((out / "results.json").read_text())
    assert {(a["arm"], a["split"]) for a in results["arms"]} == {("full", "train"),
                                                                ("baseline", "train")}
    assert len(results["trials"]) == 2 and results["trained_now"] == 2
    for t in results["trials"]:
        assert t["env_steps"] >= 2048 and t["iterations"] >= 1 and t["ran_on"]
        assert os.path.isdir(os.path.join(t["run_dir"], "policy"))
    assert results["provenance"]["harness_git_sha"] and "training seeds" in results["protocol"]
    # the training episodes' success, labelled apart from the evaluation (None where no
    # training episode ended)
    lived = [a["training_episodes_success_last_tenth"] for a in results["arms"]]
    assert len(lived) == 2 and all(x is None or 0 <= x <= 1 for x in lived), lived
    assert "training episodes' success (last tenth)" in (out / "results.md").read_text()
    assert results["command"].startswith("harness sweep ")
    assert (out / "results.md").read_text().count("| xland-1 ") == 4  # 2 arms, 2 trials
    assert (out / "xland-1-success.png").read_bytes()[:4] == b"\x89PNG"
    assert any(p.name.startswith("trials-") for p in out.iterdir())  # Tune's experiment
    # each trial in its own process with one CPU and one thread: the two ran at once
    states = [json.loads(p.read_text()) for p in (out / "xland-1").rglob("state.json")]
    assert {s["config"]["overrides"]["torch_threads"] for s in states} == {1}
    assert results["trials_at_once"] == 2

    again = _sweep(tmp_path, text, "--tracking-uri", uri)
    assert again.exit_code == 0, again.output
    assert "every trial is done (2): nothing to train" in again.output
    second = json.loads((out / "results.json").read_text())
    assert second["trained_now"] == 0
    assert [(t["iterations"], t["wall_s"]) for t in second["trials"]] == \
        [(t["iterations"], t["wall_s"]) for t in results["trials"]]


def test_the_plans_hours_share_the_trials_among_the_cpus(tmp_path):
    from harness.sweep import PlannedTrial, estimate_hours

    def trial(hours, cpus=1):
        return PlannedTrial(None, None, cpus, 0.0, hours)

    assert estimate_hours([trial(1.0)] * 4, 2) == 2.0  # two at a time
    assert estimate_hours([trial(1.0)] * 4, 64) == 1.0  # all at once: the longest
    assert estimate_hours([trial(1.0, cpus=2)] * 4, 2) == 4.0  # one at a time
    assert estimate_hours([trial(3.0), trial(1.0)], 2) == 3.0


def test_harness_run_refuses_bad_training_seeds_before_any_stage(tmp_path):
    for seeds, message in (("0,0", "give distinct"), ("a,b", "expected integers")):
        result = CliRunner().invoke(app, ["run", "--taskset", "xland-1", "--train-seeds", seeds,
                                          "--out", str(tmp_path / "out")])
        assert result.exit_code == 2 and "--train-seeds" in result.output and \
            message in result.output, result.output
        assert not (tmp_path / "out").exists()


# a real sweep; CI's is the 2-node one (test_multinode.py), into a shared storage folder
@pytest.mark.slow
def test_a_sweep_into_a_uri_storage_brings_its_policies_back_here(tmp_path, monkeypatch):
    """Storage as a pyarrow URI (``file://`` here; ``s3://`` and ``gs://`` take the same
    path): the trials keep their folders in Tune's, and the results come back from their last
    checkpoint into runs/sweep/<name>/ of the current folder."""
    monkeypatch.chdir(tmp_path)
    grid = tmp_path / "one.yaml"
    grid.write_text("tasksets: [xland-1]\nvariants: [full]\ntrain_seeds: [0]\nbudget: smoke\n"
                    "steps: 1024\neval_seeds: [0]\nepisodes: 1\nsplits: [train]\n")
    bucket = tmp_path / "bucket"
    result = CliRunner().invoke(app, ["sweep", str(grid), "--storage", f"file://{bucket}",
                                      "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"])
    assert result.exit_code == 0, result.output
    results = json.loads((tmp_path / "runs" / "sweep" / "one" / "results.json").read_text())
    (trial,) = results["trials"]
    assert trial["run_dir"].startswith(str(tmp_path / "runs" / "sweep" / "one"))
    assert os.path.isfile(os.path.join(trial["run_dir"], "policy", "policy.json"))
    assert any((bucket / "one").glob("trials-*/*/checkpoint_*"))  # Tune's copies
