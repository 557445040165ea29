"""Policies as data, submissions and the MLflow boards: a round trip with a real (untrained)
RLlib policy, a hostile checkpoint refused, entries never overwritten, a real mlflow server."""

import csv
import io
import json
import os
import pickle
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.rl.policy import (SAFETENSORS, SPEC_FILE, PolicyError, PolicySpec, digest,
                               export_policy, load_policy, read_spec, read_weights)
from harness.stages import submit_stage
from leaderboards.records import record_correctness
from leaderboards.store import BoardError, Store, ranked, render
from ports import free_port

TASKSET = """name: doorkey-tiny
description: DoorKey 5x5 to train on, 6x6 held out (a test set)
family: minigrid
tasks:
  - id: doorkey-5x5
    env: MiniGrid-DoorKey-5x5-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 5}
    larm: {ref}/doorkey.rm
    labels: {ref}/doorkey_labels.py
    split: train
  - id: doorkey-6x6
    env: MiniGrid-DoorKey-6x6-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 6}
    larm: {ref}/doorkey.rm
    labels: {ref}/doorkey_labels.py
    split: held-out
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A two-task set and an exported PPO policy for it (RLlib's module, untrained)."""
    import ray

    from harness.rl.train import TrainConfig, build_algorithm, trained_module

    root = tmp_path_factory.mktemp("tiny")
    ref = os.path.abspath("tasksets/reference/minigrid")
    path = root / "doorkey-tiny.yaml"
    path.write_text(TASKSET.replace("{ref}", ref))
    ray.init(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
             logging_level="ERROR")
    algo, _ = build_algorithm(TrainConfig(taskset=str(path), algo="ppo", steps=100,
                                          num_env_runners=0))
    module = trained_module(algo)
    folder = export_policy(module, PolicySpec(algo="ppo", taskset=str(path)),
                           str(root / "policy"))
    spaces = (module.observation_space, module.action_space)
    obs = {k: np.stack([v] * 3) for k, v in spaces[0].sample().items()}
    expected = module.forward_inference({"obs": {k: __import__("torch").from_numpy(v)
                                                 for k, v in obs.items()}})
    algo.stop()
    return {"taskset": str(path), "policy": folder, "spaces": spaces, "obs": obs,
            "logits": expected["action_dist_inputs"].detach().numpy(), "root": root}


def test_an_exported_policy_acts_like_the_module_it_came_from(tiny):
    pol = load_policy(tiny["policy"], *tiny["spaces"], greedy=True)
    assert pol.act(tiny["obs"]).tolist() == tiny["logits"].argmax(-1).tolist()
    assert set(os.listdir(tiny["policy"])) == {SPEC_FILE, SAFETENSORS}


def test_weights_for_other_spaces_are_refused_naming_the_tensors(tiny):
    import gymnasium as gym

    obs_space = gym.spaces.Dict(obs=gym.spaces.Box(0, 255, (5, 5, 2), np.uint8),
                                larm=gym.spaces.Box(-1, 1, (384,), np.float32))
    with pytest.raises(PolicyError, match="do not fit a ppo module"):
        load_policy(tiny["policy"], obs_space, tiny["spaces"][1])


def _copy_policy(tiny, name, spec=None):
    import shutil

    dst = tiny["root"] / name
    shutil.copytree(tiny["policy"], dst)
    if spec is not None:
        (dst / SPEC_FILE).write_text(json.dumps(spec))
    return dst


@pytest.mark.parametrize("change,match", [
    ({"algo": "a2c"}, "algo = 'a2c'"),
    ({"format": "pickle"}, "format"),
    ({"embedder": "evil\nmodel"}, "embedder"),
    ({"embedder": ""}, "embedder = ''"),
    ({"overrides": {"lr": [1, 2]}}, "overrides"),
    ({"extra": 1}, "unknown keys"),
    ({"preset": "rainbow"}, "preset = 'rainbow'"),
])
def test_a_bad_policy_spec_is_an_error_naming_the_file_and_key(tiny, change, match):
    spec = {**read_spec(tiny["policy"]).to_json(), **change}
    folder = _copy_policy(tiny, f"bad-{abs(hash(match))}", spec)
    with pytest.raises(PolicyError, match=match) as e:
        read_spec(str(folder))
    assert SPEC_FILE in str(e.value)


def test_a_submission_naming_its_own_embedder_is_refused_before_anything_loads(tiny, tmp_path):
    """A spec may name an embedder folder, but a model folder is code and pickles: the board
    evaluates it only when its keeper names the same embedder, and otherwise opens nothing."""
    from harness.eval.rollout import EvalError

    evil = tmp_path / "evil-model"  # a folder that fails in its own way if anything opens it
    evil.mkdir()
    (evil / "modules.json").write_text("not json")
    spec = {**read_spec(tiny["policy"]).to_json(), "embedder": str(evil)}
    folder = _copy_policy(tiny, "own-embedder", spec)
    assert read_spec(str(folder)).embedder == str(evil)  # a name is only a name
    with pytest.raises(EvalError, match="pass --embedder"):
        submit_stage(str(folder), tiny["taskset"], "own-embedder", f"sqlite:///{tmp_path}/m.db",
               progress=False)


def test_a_hostile_pickle_checkpoint_is_refused_without_running(tiny, tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    folder = _copy_policy(tiny, "hostile")
    os.remove(folder / SAFETENSORS)
    import torch

    with open(folder / "weights.pt", "wb") as f:  # what torch.save of a module would give
        pickle.dump({"model": Exploit()}, f)
    torch.save({"w": torch.zeros(2)}, tmp_path / "benign.pt")
    uri = f"sqlite:///{tmp_path}/m.db"
    with pytest.raises(PolicyError, match="refused"):
        submit_stage(str(folder), tiny["taskset"], "evil", uri, progress=False)
    assert not marker.exists()
    assert Store(uri).entries("policy/doorkey-tiny") == []
    result = CliRunner().invoke(app, ["submit", str(folder), "--taskset", tiny["taskset"],
                                      "--name", "evil", "--tracking-uri", uri])
    assert result.exit_code == 2 and "refused" in result.output and not marker.exists()


def test_a_truncated_safetensors_file_is_refused(tiny):
    folder = _copy_policy(tiny, "truncated")
    data = (folder / SAFETENSORS).read_bytes()
    (folder / SAFETENSORS).write_bytes(data[:100])
    with pytest.raises(PolicyError, match="not a safetensors file"):
        read_weights(str(folder))


def test_a_policy_finds_its_larms_beside_it_and_else_says_it_uses_the_reference(tiny, tmp_path):
    """policy.json keeps an FM's artifact folder relative to the policy folder, so a run moves
    with its LARMs; where they are gone, evaluation says so and uses the reference LARMs."""
    from harness.eval.rollout import evaluate
    from harness.rl.policy import larms_for_spec, spec_larms

    run = tmp_path / "run"
    larms, folder = run / "generation" / "fm", run / "train" / "seed0" / "policy"
    assert larms_for_spec(str(larms), str(folder)) == "../../../generation/fm"
    moved = tmp_path / "moved" / "train" / "seed0" / "policy"
    assert spec_larms("../../../generation/fm", str(moved)) == str(
        tmp_path / "moved" / "generation" / "fm")
    assert larms_for_spec("reference", str(folder)) == "reference"
    gone = _copy_policy(tiny, "gone-larms")
    spec = json.loads((gone / SPEC_FILE).read_text())
    (gone / SPEC_FILE).write_text(json.dumps({**spec, "larms": "../generation/fm"}))
    notes: list[str] = []
    ev = evaluate(str(gone), tiny["taskset"], "train", seeds=(0,), episodes=1, progress=False,
                  on_note=notes.append)
    assert len(ev.results) == 1 and len(notes) == 1, notes
    assert f"{tiny['root'] / 'generation' / 'fm'} is not there" in notes[0]
    assert "the task set's reference LARMs" in notes[0]


def test_a_missing_larm_falls_back_to_the_reference_and_a_broken_one_is_an_error(tiny):
    """A policy's LARM folder that lacks a task's artifact gives a note and the reference
    LARMs; one whose artifact is there but broken stays an error that names the file, even
    in a folder whose name has "artifact" in it (the fallback goes by the error's type)."""
    from harness.eval.rollout import EvalError, evaluate

    larms = tiny["root"] / "artifacts" / "fm"
    larms.mkdir(parents=True)
    policy = _copy_policy(tiny, "artifact-larms")
    spec = json.loads((policy / SPEC_FILE).read_text())
    (policy / SPEC_FILE).write_text(json.dumps({**spec, "larms": "../artifacts/fm"}))
    notes: list[str] = []
    ev = evaluate(str(policy), tiny["taskset"], "train", seeds=(0,), episodes=1,
                  progress=False, on_note=notes.append)
    assert len(ev.results) == 1 and len(notes) == 1, notes
    assert "has no LARM for a task of" in notes[0] and "no finished artifact" in notes[0]
    (larms / "doorkey-5x5").mkdir()
    (larms / "doorkey-5x5" / "manifest.json").write_text("{not json")
    with pytest.raises(EvalError, match="doorkey-5x5/manifest.json: unreadable manifest"):
        evaluate(str(policy), tiny["taskset"], "train", seeds=(0,), episodes=1,
                 progress=False, on_note=notes.append)
    assert len(notes) == 1


def test_one_checkpoint_is_one_entry_across_run_and_submit(tiny, tmp_path):
    """A run's entry of one training seed has its policy's own digest, and a run's entry over
    several seeds lists theirs: submitting any of those policies finds the entry, by name,
    and evaluates nothing."""
    from harness.stages import POLICY_DIGESTS, entry_digest
    from harness.rl.policy import read_policy
    from leaderboards.records import record_policy
    from tasksets.registry import load_taskset

    files = read_policy(tiny["policy"])
    assert entry_digest([files]) == files.digest
    other = _copy_policy(tiny, "seed9")
    (other / SPEC_FILE).write_text(json.dumps({**files.spec.to_json(), "seed": 9}))
    pair = [files, read_policy(str(other))]
    assert entry_digest(pair) not in {p.digest for p in pair}
    first, evals = submit_stage(tiny["policy"], tiny["taskset"], "probe",
                                f"sqlite:///{tmp_path}/probe.db", seeds=(0,), episodes=1,
                                progress=False)
    uri = f"sqlite:///{tmp_path}/m.db"
    store = Store(uri)
    run_entry = record_policy(store, load_taskset(tiny["taskset"]), "reference/ppo/full", evals,
                              files.spec, entry_digest(pair), extra={
                                  POLICY_DIGESTS: ",".join(p.digest for p in pair)})
    for policy in (tiny["policy"], str(other)):
        rec, evaluated = submit_stage(policy, tiny["taskset"], "mine", uri, progress=False)
        assert (rec.created, rec.entry, rec.run_id, evaluated) == (
            False, "reference/ppo/full", run_entry.run_id, {})
    assert len(store.entries("policy/doorkey-tiny")) == 1
    result = CliRunner().invoke(app, ["submit", tiny["policy"], "--taskset", tiny["taskset"],
                                      "--name", "mine", "--tracking-uri", uri])
    assert result.exit_code == 0 and "already on policy/doorkey-tiny as 'reference/ppo/full'" \
        in " ".join(result.output.split()), result.output


def test_a_submission_round_trip_is_evaluated_recorded_ranked_and_idempotent(tiny, tmp_path):
    uri = f"sqlite:///{tmp_path}/m.db"
    rec, evals = submit_stage(tiny["policy"], tiny["taskset"], "untrained-ppo", uri,
                              seeds=(0, 1), episodes=2, progress=False)
    rid, created = rec.run_id, rec.created
    assert created and set(evals) == {"train", "held-out"}
    # one policy: its 2 evaluation seeds x the held-out task, one training seed's row
    assert evals["held-out"].evaluation_matrix("success").shape == (2, 1)
    assert evals["held-out"].matrix("success").shape == (1, 1)
    store = Store(uri)
    run = store.client.get_run(rid)
    tags = run.data.tags
    assert tags["entry"] == "untrained-ppo" and tags["source"] == "submission"
    assert tags["digest"] == digest(tiny["policy"]) and tags["algo"] == "ppo"
    assert len(tags["taskset_version"]) == 12
    assert "held-out.success.iqm" in run.data.metrics
    scores = store.scores(run)
    assert scores["held-out"]["tasks"] == ["doorkey-6x6"] and scores["held-out"]["seeds"] == [0, 1]
    # The same checkpoint again: the same entry, nothing new.
    again, evaluated = submit_stage(tiny["policy"], tiny["taskset"], "another-name", uri,
                                    progress=False)
    assert (again.run_id, again.created, again.entry, evaluated) == (rid, False,
                                                                     "untrained-ppo", {})
    # Another checkpoint under a taken name: refused, and the entry is untouched.
    other = _copy_policy(tiny, "other")
    spec = read_spec(str(other)).to_json()
    (other / SPEC_FILE).write_text(json.dumps({**spec, "seed": 9}))
    with pytest.raises(BoardError, match="taken"):
        submit_stage(str(other), tiny["taskset"], "untrained-ppo", uri, progress=False)
    assert len(store.entries("policy/doorkey-tiny")) == 1
    # Ranked and rendered in every format.
    result = CliRunner().invoke(app, ["leaderboard", "show", "policy/doorkey-tiny",
                                      "--format", "csv", "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    rows = list(csv.reader(io.StringIO(result.output)))
    assert rows[0][:2] == ["rank", "entry"] and rows[1][1] == "untrained-ppo"
    assert rows[0][6] == "held-out success IQM"
    # the interval and the mean ± sd as numbers, a column each, not "[0.000, 0.000]"
    head = rows[0]
    assert head[7:9] == ["CI low", "CI high"] and {"mean", "sd", "n"} <= set(head)
    low, high = (float(rows[1][head.index(c)]) for c in ("CI low", "CI high"))
    assert 0 <= low <= float(rows[1][6]) <= high <= 1 and rows[1][head.index("n")] == "1"
    shown = CliRunner().invoke(app, ["leaderboard", "show", "policy/doorkey-tiny", "--format",
                                     "json", "--tracking-uri", uri])
    (entry,) = json.loads(shown.output)["rows"]
    assert entry["entry"] == "untrained-ppo" and entry["CI low"] == low and entry["n"] == 1
    for fmt, needle in (("md", "| 1 | untrained-ppo |"), ("html", "<td>untrained-ppo</td>"),
                        ("html", "<!doctype html>"), ("table", "untrained-ppo")):
        r = CliRunner().invoke(app, ["leaderboard", "show", "policy/doorkey-tiny", "--format",
                                     fmt, "--tracking-uri", uri])
        assert r.exit_code == 0 and needle in r.output, r.output
    # a terminal of 80 columns: the table fits it and the entry's name is whole
    narrow = render(*ranked(store, "policy/doorkey-tiny"), "table", width=80)
    assert max(map(len, narrow.splitlines())) <= 80 and "untrained-ppo" in narrow, narrow


def test_an_unknown_board_names_the_boards_there(tmp_path):
    uri = f"sqlite:///{tmp_path}/m.db"
    Store(uri)  # a store exists (made by a recording command); the board does not
    result = CliRunner().invoke(app, ["leaderboard", "show", "policy/nope",
                                      "--tracking-uri", uri])
    assert result.exit_code == 2 and "has no entries" in result.output


def test_render_escapes_cells():
    md = render(["a", "b"], [["x|y", "<b>"]], "md")
    assert "x\\|y" in md
    assert "&lt;b&gt;" in render(["a", "b"], [["x|y", "<b>"]], "html")
    with pytest.raises(BoardError, match="--format"):
        render(["a"], [], "pdf")


def _verdicts(n_correct: int, n: int):
    from harness.eval.correctness import Verdict

    return [Verdict("fm", "fam", f"t{i}", parses=True, verifies=True, structure=True,
                    labeling=i < n_correct) for i in range(n)]


def test_correctness_boards_on_a_real_mlflow_server(tmp_path):
    from tasksets.registry import load_taskset

    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port),
         "--backend-store-uri", f"sqlite:///{tmp_path}/server.db",
         "--artifacts-destination", str(tmp_path / "artifacts"), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        uri = f"http://127.0.0.1:{port}"
        import urllib.request
        deadline = time.time() + 120
        while True:
            try:
                urllib.request.urlopen(f"{uri}/health", timeout=2)
                break
            except OSError:
                if time.time() > deadline or server.poll() is not None:
                    raise RuntimeError("mlflow server did not start")
                time.sleep(1)
        ts = load_taskset("xland-1")
        store = Store(uri)
        record_correctness(store, ts, "small-fm", "fam", 0.1, _verdicts(1, 4))
        rec = record_correctness(store, ts, "big-fm", "fam", 7.0, _verdicts(3, 4))
        big = rec.run_id
        assert rec.created and rec.entry == "big-fm" and rec.metrics["fully_correct.rate"] == 0.75
        cols, rows = ranked(store, "larm-correctness/xland-1")
        assert [r[1] for r in rows] == ["big-fm", "small-fm"]
        assert rows[0][cols.index("fully correct")] == "0.75"
        scores = store.scores(store.client.get_run(big))
        assert len(scores["verdicts"]) == 4 and scores["verdicts"][0]["fully_correct"]
        # The same verdicts again are the same entry; other verdicts under the name: refused.
        again = record_correctness(store, ts, "big-fm", "fam", 7.0, _verdicts(3, 4))
        assert (again.run_id, again.created, again.metrics) == (big, False, rec.metrics)
        with pytest.raises(BoardError, match="taken"):
            record_correctness(store, ts, "big-fm", "fam", 7.0, _verdicts(2, 4))
    finally:
        server.terminate()
        server.wait(30)


def test_the_harness_own_runs_take_the_next_free_name(tmp_path):
    from tasksets.registry import load_taskset

    store = Store(f"sqlite:///{tmp_path}/m.db")
    ts = load_taskset("xland-1")
    first = record_correctness(store, ts, "fm", "fam", None, _verdicts(1, 2), rename=True).run_id
    rec = record_correctness(store, ts, "fm", "fam", None, _verdicts(2, 2), rename=True)
    second = rec.run_id
    assert rec.created and second != first and rec.entry == "fm-2"
    assert store.client.get_run(second).data.tags["entry"] == "fm-2"
    assert store.client.get_run(first).data.metrics["fully_correct.rate"] == 0.5  # untouched


def test_success_against_tasks_reads_the_policy_boards_and_charts_them(tmp_path, tiny):
    from harness.eval.rollout import EvalResult, TaskResult
    from leaderboards.records import record_policy, success_by_tasks
    from tasksets.registry import load_taskset

    uri = f"sqlite:///{tmp_path}/m.db"
    store = Store(uri)
    spec = read_spec(tiny["policy"])
    for name, rate in (("xland-1", 1.0), ("xland-3", 0.5)):
        ts = load_taskset(name)
        results = [TaskResult(t.id, "train", s, success=[rate, rate], return_env=[0, 0],
                              return_rm=[0, 0], length=[5, 5])
                   for s in (0, 1) for t in ts.split("train")]
        ev = EvalResult("p", name, "train", results)
        record_policy(store, ts, "e", {"train": ev}, spec, f"d-{name}", fm="reference",
                      extra={"budget": "small"})
    data = success_by_tasks(store, fm="reference", **{"extra.budget": "small"})
    assert {n: e.point for n, e in data["full"].items()} == {1: 1.0, 3: 0.5}
    assert success_by_tasks(store, fm="someone-else") == {}
    png = tmp_path / "chart.png"
    result = CliRunner().invoke(app, ["leaderboard", "chart", "--png", str(png), "--budget",
                                      "small", "--tracking-uri", uri])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:4] == b"\x89PNG" and "3 tasks 0.500" in result.output


@pytest.mark.parametrize("args", [["leaderboard", "list"], ["leaderboard", "show", "policy/x"],
                                  ["leaderboard", "chart"]])
def test_a_store_that_cannot_be_opened_is_a_message(args):
    result = CliRunner().invoke(app, [*args, "--tracking-uri", "bogus://nowhere"])
    assert result.exit_code == 2 and "cannot open the MLflow store" in result.output
    assert "Traceback" not in result.output


def test_equal_success_iqms_rank_by_the_documented_second_keys_and_exact_ties_share(tmp_path,
                                                                                     tiny):
    """Three entries with success IQM 0: the one that reached more LARM states ranks first,
    two identical ones share rank 2; a higher IQM still beats everything."""
    from harness.eval.rollout import EvalResult, TaskResult
    from leaderboards.records import record_policy
    from tasksets.registry import load_taskset

    store = Store(f"sqlite:///{tmp_path}/m.db")
    spec = read_spec(tiny["policy"])
    ts = load_taskset("xland-1")
    (task,) = ts.split("train")

    def entry(name, success, reached):
        results = [TaskResult(task.id, "train", s, success=list(success),
                              return_env=[0.0] * len(success), return_rm=[0.0] * len(success),
                              length=[5] * len(success), reached=reached,
                              states=["u0", "u1", "u2"]) for s in (0, 1, 2)]
        record_policy(store, ts, name, {"train": EvalResult(name, ts.name, "train", results)},
                      spec, f"d-{name}", fm="reference")

    entry("tied-a", [0, 0], [["u0"], ["u0"]])
    entry("climbs", [0, 0], [["u0", "u1"], ["u0", "u1"]])
    entry("tied-b", [0, 0], [["u0"], ["u0"]])
    entry("solves", [1, 0], [["u0", "u1", "u2"], ["u0"]])
    cols, rows = ranked(store, "policy/xland-1")
    by_entry = {r[cols.index("entry")]: r for r in rows}
    assert [r[cols.index("entry")] for r in rows[:2]] == ["solves", "climbs"]
    assert by_entry["tied-a"][0] == by_entry["tied-b"][0] == 3
    assert by_entry["climbs"][0] == 2 and by_entry["solves"][0] == 1


def test_an_entry_over_three_training_seeds_carries_mean_and_sd_as_the_paper_prints(tmp_path,
                                                                                     tiny):
    """Three training seeds merged into one entry: each seed's mean success (over tasks,
    evaluation seeds and episodes), then their mean and sample sd, on the board and in its
    table; one seed has sd 0 and says n=1."""
    from harness.eval.rollout import EvalResult, TaskResult
    from leaderboards.records import record_policy
    from tasksets.registry import load_taskset

    store = Store(f"sqlite:///{tmp_path}/m.db")
    spec = read_spec(tiny["policy"])
    ts = load_taskset("xland-1")
    (task,) = ts.split("train")

    def policy_eval(successes):  # one training seed's evaluation, two eval seeds
        return EvalResult("p", ts.name, "train", [
            TaskResult(task.id, "train", s, success=list(x), return_env=[0.0] * len(x),
                       return_rm=[0.0] * len(x), length=[5] * len(x), reached=[["u0"]] * len(x),
                       states=["u0"]) for s, x in enumerate(successes)])

    evals = [policy_eval([[1, 1], [1, 0]]), policy_eval([[0, 0], [1, 0]]),
             policy_eval([[1, 1], [1, 1]])]
    merged = EvalResult.merge(evals)
    assert merged.per_train_seed("success") == [0.75, 0.25, 1.0]
    assert sorted({r.seed for r in merged.results}) == [0, 1, 1000, 1001, 2000, 2001]
    recorded = record_policy(store, ts, "three-seeds", {"train": merged}, spec, "d3",
                             fm="reference")
    expected = np.array([0.75, 0.25, 1.0])
    assert recorded.metrics["train.success.mean"] == pytest.approx(expected.mean())
    assert recorded.metrics["train.success.sd"] == pytest.approx(expected.std(ddof=1))
    assert recorded.metrics["train.train_seeds"] == 3
    record_policy(store, ts, "one-seed", {"train": evals[0]}, spec, "d1", fm="reference")
    cols, rows = ranked(store, "policy/xland-1")
    cell = {r[cols.index("entry")]: r[cols.index("mean ± sd (seeds)")] for r in rows}
    assert cell == {"three-seeds": f"{expected.mean():.3f} ± {expected.std(ddof=1):.3f} (3)",
                    "one-seed": "0.750 ± 0.000 (1)"}
    # the interval of three seeds is over them (3 rows), one policy's over its 2 eval seeds
    assert recorded.metrics["train.success.runs"] == 3
    over = {r[cols.index("entry")]: r[cols.index("interval over")] for r in rows}
    assert over == {"three-seeds": "3 train seeds", "one-seed": "1 policy, 2 eval seeds"}
    assert rows[0][cols.index("P(> next)")] == "n/a (seeds differ)"  # a method, a policy


def test_an_entry_recorded_before_intervals_said_their_runs_still_shows_marked(tmp_path,
                                                                              tiny):
    """An entry from before `<split>.success.runs` existed (its interval was over training x
    evaluation seeds) keeps its place on the board, marked with the statistic it has."""
    from harness.eval.rollout import EvalResult, TaskResult
    from leaderboards.records import policy_metrics
    from leaderboards.store import Record, board_name, taskset_version
    from tasksets.registry import load_taskset

    store = Store(f"sqlite:///{tmp_path}/m.db")
    spec = read_spec(tiny["policy"])
    ts = load_taskset("xland-1")
    (task,) = ts.split("train")
    ev = EvalResult("p", ts.name, "train", [TaskResult(
        task.id, "train", s, success=[1, s % 2], return_env=[0.0] * 2, return_rm=[0.0] * 2,
        length=[5, 5], reached=[["u0"]] * 2, states=["u0"]) for s in (0, 1)])
    metrics, scores = policy_metrics({"train": ev}, reps=100)
    old = {k: v for k, v in metrics.items() if not k.endswith(".runs")}  # as recorded then
    store.record(Record(entry="old", board=board_name("policy", ts.name), taskset=ts.name,
                        taskset_version=taskset_version(ts), digest="d-old", algo=spec.algo,
                        variant=spec.variant), old, {}, scores, {})
    cols, rows = ranked(store, "policy/xland-1")
    assert [r[cols.index("entry")] for r in rows] == ["old"]
    assert rows[0][cols.index("interval over")] == \
        "train x eval seeds (old)"
    assert rows[0][cols.index("train success IQM")] == f"{metrics['train.success.iqm']:.3f}"


def test_the_training_episodes_success_stands_labelled_beside_the_evaluation(tmp_path, tiny):
    """A harness run's entry also carries the paper's statistic, the success of its training
    episodes in the last tenth of training (mean ± sd over training seeds), in a column of
    its own; a submission, which the harness did not watch train, shows none."""
    from harness.eval.rollout import EvalResult, TaskResult
    from leaderboards.records import record_policy
    from tasksets.registry import load_taskset

    store = Store(f"sqlite:///{tmp_path}/m.db")
    spec = read_spec(tiny["policy"])
    ts = load_taskset("xland-1")
    (task,) = ts.split("train")
    ev = EvalResult("p", ts.name, "train", [TaskResult(
        task.id, "train", 0, success=[0, 1], return_env=[0.0, 1.0], return_rm=[0.0, 1.0],
        length=[5, 5], reached=[["u0"], ["u0"]], states=["u0"])])
    trained = record_policy(store, ts, "trained", {"train": ev}, spec, "d-t", fm="reference",
                            training_success=[0.5, 0.7])
    assert trained.metrics["training_episodes.success.mean"] == pytest.approx(0.6)
    assert trained.metrics["training_episodes.success.sd"] == pytest.approx(np.std([0.5, 0.7],
                                                                                   ddof=1))
    record_policy(store, ts, "submitted", {"train": ev}, spec, "d-s", source="submission")
    cols, rows = ranked(store, "policy/xland-1")
    column = "training episodes' success (last tenth)"
    cell = {r[cols.index("entry")]: r[cols.index(column)] for r in rows}
    assert cell == {"trained": "0.600 ± 0.141", "submitted": "-"}
    # the evaluation's own columns are unchanged by it: both evaluated alike, greedily (a
    # board where every entry is greedy shows no epsilon column)
    assert len({r[cols.index("train success IQM")] for r in rows}) == 1
    assert "eval epsilon" not in cols


def test_an_export_leaves_a_missing_figure_empty_and_never_writes_nan():
    from leaderboards.store import Figures

    cols = ["entry", "IQM", "95% CI"]
    rows = [["old", "nan", Figures("[nan, nan]", {"CI low": float("nan"), "CI high": 0.5})],
            ["new", "0.250", "-"]]
    data = json.loads(render(cols, rows, "json", "policy/x"))["rows"]
    assert data == [{"entry": "old", "IQM": None, "CI low": None, "CI high": 0.5},
                    {"entry": "new", "IQM": 0.25, "CI low": None, "CI high": None}]
    assert render(cols, rows, "csv").splitlines()[1] == "old,,,0.5"


def test_name_claims_hold_out_of_sight_and_are_released_when_stale_or_failed(tmp_path,
                                                                            monkeypatch):
    """A claim on an entry name is an experiment deleted as soon as it is made: the name stays
    taken (MLflow keeps deleted names) while `mlflow ui`'s list shows only the boards."""
    from mlflow.entities import ViewType

    import leaderboards.store as store_module
    from leaderboards.store import Record

    store = Store(f"sqlite:///{tmp_path}/m.db")

    def record(entry, digest, **kw):
        return store.record(Record(entry=entry, board="policy/xland-1", taskset="xland-1",
                                   taskset_version="v1", digest=digest), {}, {}, {}, **kw)

    record("mine", "d1")
    shown = [e.name for e in store.client.search_experiments()]
    every = [e.name for e in store.client.search_experiments(view_type=ViewType.ALL)]
    assert shown == ["policy/xland-1"] or sorted(shown) == ["Default", "policy/xland-1"]
    assert sum(n.startswith("claims/policy/xland-1/") for n in every) == 1
    with pytest.raises(BoardError, match="the entry name 'mine' is taken"):
        record("mine", "d2")  # the hidden claim and the entry both hold the name
    # a claim whose process died (no entry under the name): held, then released once stale
    assert store._claim("policy/xland-1", "orphan") and \
        not store._claim("policy/xland-1", "orphan")
    monkeypatch.setattr(store_module, "STALE_CLAIM_S", 0)
    assert store._claim("policy/xland-1", "orphan")
    # a record that fails part-way (an artifact that is not there) frees its name at once
    with pytest.raises(Exception):
        record("half", "d3", files={"x.txt": str(tmp_path / "missing.txt")})
    monkeypatch.setattr(store_module, "STALE_CLAIM_S", 600)
    assert record("half", "d3").created
