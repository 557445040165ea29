"""Hostile input around a run: artifacts edited after verification, two writers of one
generation folder, state files that point a resume elsewhere, options that would name
folders or poison training, YAML that explodes when walked, ruleset files that claim GBs.
Each is refused with one message naming the place, and nothing is left behind."""

from __future__ import annotations

import io
import json
import os
import pickle
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from harness import safe_yaml
from harness.cli import app
from harness.envs.xland_rules import RulesetError, Tile, benchmark_arrays
from harness.generation.artifacts import (ArtifactError, read_artifact, task_dir,
                                          write_result, writer_lock)
from harness.generation.runner import generate, reference_result
from harness.rl.config import TrainConfig, TrainError
from harness.rl.train import read_state, task_larms
from tasksets.registry import load_taskset

DOORKEY = load_taskset("minigrid-doorkey")
TASK = DOORKEY.tasks[0]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


# ---- artifacts: what was verified is what is used --------------------------------------------

def test_a_labeling_file_edited_after_verification_is_refused_where_it_is_used(tmp_path):
    out = str(tmp_path / "gen")
    write_result(out, "reference", reference_result(TASK), {"taskset": DOORKEY.name})
    assert read_artifact(out, "reference", TASK.id).status == "verified"
    labeling = os.path.join(task_dir(out, "reference", TASK.id), "labeling.py")
    with open(labeling, "a") as f:
        f.write("\ndef extra(env):\n    return True\n")
    with pytest.raises(ArtifactError, match="labeling.py: changed after it was verified"):
        read_artifact(out, "reference", TASK.id)
    # training reads it through the same check, and names the folder
    with pytest.raises(TrainError, match="--larms .*labeling.py: changed after it was verified"):
        task_larms(DOORKEY, os.path.join(out, "reference"), only=[TASK.id])


def test_an_artifact_without_digests_is_not_taken_as_verified(tmp_path):
    out = str(tmp_path / "gen")
    folder = write_result(out, "reference", reference_result(TASK), {})
    manifest = json.loads(open(os.path.join(folder, "manifest.json")).read())
    del manifest["digests"]  # as written before digests existed, or by hand
    with open(os.path.join(folder, "manifest.json"), "w") as f:
        json.dump(manifest, f)
    assert read_artifact(out, "reference", TASK.id).status == "unverified"
    with pytest.raises(TrainError, match="LARM is unverified"):
        task_larms(DOORKEY, os.path.join(out, "reference"), only=[TASK.id])


# ---- one writer per generation folder ----------------------------------------------------------

def test_a_second_writer_of_a_generation_folder_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "gen"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom harness.generation.artifacts import "
         "writer_lock\nwith writer_lock(sys.argv[1]):\n    print('held', flush=True)\n"
         "    time.sleep(60)\n", str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ArtifactError, match=f"another harness process .*pid {holder.pid}"):
            generate(DOORKEY, ["reference"], str(out), progress=False)
        res = invoke("generate", "--taskset", "minigrid-doorkey", "--fm", "reference",
                     "--out", out)
        assert res.exit_code == 2 and f"pid {holder.pid}" in res.output, res.output
        assert not any(p.name == "reference" for p in out.iterdir())  # nothing written
    finally:
        holder.kill()
        holder.wait()
    [summary] = generate(DOORKEY, ["reference"], str(out), progress=False)  # free again
    assert len(summary.written) == len(DOORKEY.tasks)


def test_temporary_folders_of_dead_writers_are_removed_when_the_lock_is_taken(tmp_path):
    out = tmp_path / "gen"
    stale = out / "reference" / f".{TASK.id}.tmp-999999-{time.time_ns()}"
    stale.mkdir(parents=True)
    (stale / "larm.rm").write_text("half")
    keep = out / "reference" / "notes.txt"
    keep.write_text("mine")
    with writer_lock(str(out)):
        assert not stale.exists() and keep.exists()


# ---- resume: only from the run's own checkpoints -------------------------------------------------

@pytest.mark.parametrize("content, words", [
    ('{"checkpoint": "/etc"}', "outside"),
    ('{"checkpoint": "checkpoints/../../elsewhere"}', "outside"),
    ('{"checkpoint": "checkpoints/iter000099"}', "does not exist"),
    ('{"checkpoint": 7}', "not a path"),
    ('{"curve": [{"env_steps": "many"}]}', "finite env_steps"),
    ('{"curve": {}}', "finite env_steps"),
    ('{"seconds": -1}', "non-negative"),
    ('{"run_id": "../../x"}', "MLflow run id"),
    ('{"ran_on": []}', "env runners"),
    ("[1, 2]", "not an object"),
    ('{"checkpoint": ', "JSONDecodeError"),
    ("[" * 100_000 + "]" * 100_000, "RecursionError"),
])
def test_a_state_file_that_is_not_the_runs_own_is_one_message(tmp_path, content, words):
    run = tmp_path / "run"
    (run / "checkpoints" / "iter000001").mkdir(parents=True)
    (run / "state.json").write_text(content)
    with pytest.raises(TrainError, match=f"--resume: .*state.json is not a training state "
                                         f"\\(.*{words}"):
        read_state(str(run / "state.json"), str(run))


def test_resume_through_the_cli_refuses_a_checkpoint_outside_the_run(tmp_path):
    cfg = TrainConfig(taskset="minigrid-doorkey", out=str(tmp_path), steps=10)
    os.makedirs(cfg.run_dir)
    with open(os.path.join(cfg.run_dir, "state.json"), "w") as f:
        json.dump({"checkpoint": str(tmp_path)}, f)
    res = invoke("train", "--taskset", "minigrid-doorkey", "--algo", "dqn", "--out", tmp_path,
                 "--steps", 10, "--resume")
    assert res.exit_code == 2 and "is outside" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1


# ---- options: checked before any folder is named or made -----------------------------------------

@pytest.mark.parametrize("hp, words", [
    ("intrinsic_reward=../../../escape", "intrinsic_reward must be one of"),
    ("lr=nan", "lr must be a finite number"),
    ("lr=-0.001", "lr = -0.001 is out of bounds"),
    ("batch_size=1e400", "batch_size must be a finite whole number"),
    ("gamma=2", "gamma = 2.0 is out of bounds"),
])
def test_a_bad_hyperparameter_is_refused_before_anything_is_written(tmp_path, hp, words):
    res = invoke("train", "--taskset", "minigrid-doorkey", "--algo", "dqn", "--out",
                 tmp_path / "runs", "--steps", 10, "--hp", hp)
    assert res.exit_code == 2 and words in res.output, res.output
    assert not (tmp_path / "runs").exists()  # no empty run folder left behind


def test_a_run_folder_part_cannot_climb_out_of_the_output_folder(tmp_path):
    with pytest.raises(TrainError, match="cannot name a run folder"):
        TrainConfig(taskset="minigrid-doorkey", larms="..", out=str(tmp_path))


# ---- YAML bounded by what it expands to ---------------------------------------------------------

def _laughs(levels: int = 9, width: int = 9) -> str:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join(f"*{prev}" for _ in range(width)) + "]")
    return "\n".join(lines) + "\n"


def test_a_billion_laughs_under_any_alias_count_is_refused_by_its_expanded_size(tmp_path):
    bomb = _laughs()  # 9 levels, 72 aliases, about 600 bytes: 9**9 strings once walked
    assert bomb.count("*") < 100 and len(bomb) < 700
    start = time.perf_counter()
    with pytest.raises(yaml.YAMLError, match="expands to more than"):
        safe_yaml.load(bomb)
    assert time.perf_counter() - start < 5
    assert safe_yaml.load(_laughs(levels=2))["b"][0] == ["lol"] * 9  # small sharing is fine
    with pytest.raises(yaml.YAMLError, match="refers to itself"):
        safe_yaml.load("a: &a [*a]\n")
    path = tmp_path / "bomb.yaml"
    path.write_text(bomb)
    for command in (("tasksets", "show", path),
                    ("train", "--taskset", "minigrid-doorkey", "--config", path),
                    ("run", "--taskset", "xland-1", "--config", path)):
        res = invoke(*command)
        assert res.exit_code == 2 and "expands to more than" in res.output, (command,
                                                                             res.output)


# ---- ruleset files that claim more than they hold ----------------------------------------------

def _npz_claiming(tmp_path, shape) -> str:
    """An .npz whose goals member's header declares ``shape`` over a few bytes of data."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<i8", "fortran_order": False,
                                                  "shape": shape})
    path = str(tmp_path / "claims.npz")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("goals.npy", header.getvalue() + b"\0" * 64)
    return path


def test_an_npz_is_bounded_by_its_declared_shapes_before_decompressing(tmp_path):
    path = _npz_claiming(tmp_path, (1 << 40,))
    with pytest.raises(RulesetError, match="declare more than"):
        benchmark_arrays(path)


def test_a_pickled_array_constructor_is_bounded_before_it_allocates(tmp_path):
    import bz2

    class Huge:
        def __reduce__(self):
            return (np.ndarray, ((1 << 36,), "u1"))

    path = tmp_path / "bench.pkl.bz2"
    path.write_bytes(bz2.compress(pickle.dumps({"goals": Huge()}, protocol=2)))
    with pytest.raises(RulesetError, match="past the .*-byte bound"):
        benchmark_arrays(str(path))


@pytest.mark.parametrize("kind, color", [(256, 1), (-1, 1), (1, 10**30), ("3", 1)])
def test_a_tile_code_out_of_range_is_a_message(kind, color):
    with pytest.raises(RulesetError, match="is not a tile code"):
        Tile(kind, color)


# ---- config files: typed by the options' own types, before any stage ---------------------------

@pytest.mark.parametrize("command, text, words", [
    (("generate", "--taskset", "minigrid-doorkey", "--fm", "reference"), "rounds: -3\n",
     "rounds: Input should be greater than or equal to 1"),
    (("generate", "--taskset", "minigrid-doorkey", "--fm", "reference"), "temperature: hot\n",
     "temperature: Input should be a valid number"),
    (("generate", "--taskset", "minigrid-doorkey", "--fm", "reference"), "rounds: true\n",
     "rounds: True is not a value"),
    (("generate", "--taskset", "minigrid-doorkey", "--fm", "reference"), "human: maybe\n",
     "human: Input should be a valid boolean"),
    (("run", "--taskset", "xland-1"), "steps: -5\n", "steps: Input should be greater"),
    (("run", "--taskset", "xland-1"), "algo: a2c\n", "--algo a2c: XLand-MiniGrid trains with"),
    (("run", "--taskset", "xland-1"), "variant: [nonsense]\n", "nonsense"),
    # train's --config holds its options, as run's and generate's do; its preset overrides
    # have --hp-file
    (("train", "--taskset", "minigrid-doorkey"), "algo: a2c\n",
     "--algo a2c: use one of dqn, rainbow, ppo, sac"),
    (("train", "--taskset", "minigrid-doorkey"), "lr: 0.001\n",
     "lr: not an option of harness train"),
    (("train",), "taskset: minigrid-doorkey\nsteps: 0\n", "steps: Input should be greater"),
    (("train", "--taskset", "minigrid-doorkey", "--hp-file", "{config}"), "lr: -1\n",
     "lr = -1.0 is out of bounds"),
    # with no --algo, a family's own default: PPO on XLand (its preset has no batch_size)
    (("train", "--taskset", "xland-1", "--hp", "batch_size=3"), "",
     "--hp: preset ppo: no hyperparameter 'batch_size'"),
])
def test_a_bad_config_value_is_refused_before_anything_runs(tmp_path, command, text, words):
    config = tmp_path / "config.yaml"
    config.write_text(text)
    if "{config}" in command:  # the file is the command's own argument, not --config
        command = tuple(str(config) if c == "{config}" else c for c in command)
        res = invoke(*command, "--out", tmp_path / "out")
    else:
        res = invoke(*command, "--config", config, "--out", tmp_path / "out")
    assert res.exit_code == 2 and words in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1, res.output
    assert not (tmp_path / "out").exists()


# ---- embedders and transcripts: one message, not a traceback -----------------------------------

def _broken_embedders(tmp_path):
    import shutil

    from harness.larm.embeddings import DEFAULT_MODEL, resolve_model_path

    empty = tmp_path / "empty"
    empty.mkdir()
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "config.json").write_text("{not json")
    (garbage / "modules.json").write_text("[1, 2, 3]")
    truncated = tmp_path / "truncated"
    shutil.copytree(resolve_model_path(DEFAULT_MODEL), truncated)
    for weights in truncated.rglob("*.safetensors"):
        weights.write_bytes(weights.read_bytes()[:1000])
    return [empty, garbage, truncated]


def test_a_broken_embedder_folder_is_one_message(tmp_path):
    from harness.larm.embeddings import EmbedderError, SentenceTransformerEmbedder

    for folder in _broken_embedders(tmp_path):
        with pytest.raises(EmbedderError, match=f"embedding model {folder}: not a "
                                                "sentence-transformers model folder"):
            SentenceTransformerEmbedder(str(folder))


@pytest.mark.parametrize("content, words", [
    ('[1, 2]\n', "not a transcript record"),
    ('{"kind": "answer"}\n', "an answer record without its text"),
    ('{"kind": "answer", "text": 3}\n', "an answer record without its text"),
    ("[" * 100_000 + "\n", "not JSON"),
    ('{"kind": \n', "line 1: not JSON"),
])
def test_a_broken_replay_transcript_is_one_message(tmp_path, content, words):
    from llm_serving import FMError, ReplayBackend

    path = tmp_path / "transcript.jsonl"
    path.write_text(content)
    with pytest.raises(FMError, match=f"replay {path}.*{words}"):
        ReplayBackend.from_file(str(path))


def test_goal_and_tile_codes_out_of_range_in_a_benchmark_file_are_one_message(tmp_path):
    from harness.envs.xland_rules import GOAL_LEN, RULE_LEN

    goals = np.zeros((3, GOAL_LEN), np.float64)
    goals[:, 0] = 1  # hold a tile
    goals[0, 1:3] = (1e12, 1)  # a tile kind past uint8
    goals[1, 1:3] = (np.inf, 1)  # not a whole number at all
    goals[2, 0] = 5  # tile_on_position, and a position past the grid's codes
    goals[2, 1:5] = (1, 1, 300, 2)
    np.savez(tmp_path / "bench.npz", goals=goals, rules=np.zeros((3, 1, RULE_LEN)),
             init_tiles=np.zeros((3, 1, 2)), num_rules=np.zeros(3, np.int64))
    for index in range(3):
        text = (f"family: xland\nbenchmark: bench.npz\n"
                f"tasks: [{{id: t, ruleset: {index}}}]\n")
        (tmp_path / "ts.yaml").write_text(text)
        res = invoke("tasksets", "show", tmp_path / "ts.yaml")
        assert res.exit_code == 2 and "bench.npz" in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1, res.output
