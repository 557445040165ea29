"""`harness train` for real: short RLlib runs on DoorKey, resume from a checkpoint, curves in
MLflow, what each variant optimises, and the errors."""

from __future__ import annotations

import json
import math
import os

import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.rl.train import TrainConfig, TrainError, train

PPO_SMALL = {"lr": 3e-4, "num_envs": 2, "rollout_steps": 128}  # 256 env steps an iteration


def test_train_then_resume_from_the_checkpoint(local_ray, tmp_path, monkeypatch):
    """`harness train` in an empty folder, with its defaults: the run, the default store
    (runs/mlflow.db) and the store's artifacts all land under runs/, and no ./mlruns."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    runner = CliRunner()
    args = ["train", "--taskset", "minigrid-doorkey", "--task", "doorkey-5x5", "--algo", "ppo",
            "--checkpoint-every", "1", "--hp", "lr=3e-4", "--hp", "num_envs=2", "--hp",
            "rollout_steps=128"]
    first = runner.invoke(app, args + ["--steps", "512"])
    assert first.exit_code == 0, first.output
    assert [p.name for p in tmp_path.iterdir()] == ["runs"]
    assert (tmp_path / "runs" / "mlflow.db").is_file()
    run_dir = tmp_path / "runs" / "train" / "minigrid-doorkey" / "reference" / "ppo" / "full" \
        / "seed0"
    state = json.loads((run_dir / "state.json").read_text())
    assert [c["env_steps"] for c in state["curve"]] == [256, 512]
    # relative to the run folder, so that the folder can move (a sweep's storage)
    assert not os.path.isabs(state["checkpoint"]) and (run_dir / state["checkpoint"]).is_dir()
    assert state["resumed_from"] == []
    again = runner.invoke(app, args + ["--steps", "1024", "--resume"])
    assert again.exit_code == 0, again.output
    state2 = json.loads((run_dir / "state.json").read_text())
    # The run went on from 512 steps (the restored counters), in the same MLflow run.
    assert [c["env_steps"] for c in state2["curve"]] == [256, 512, 768, 1024]
    assert state2["run_id"] == state["run_id"]
    assert state2["resumed_from"] == [512]
    import mlflow
    client = mlflow.tracking.MlflowClient(f"sqlite:///{tmp_path}/runs/mlflow.db")
    experiment = client.get_experiment(client.get_run(state["run_id"]).info.experiment_id)
    assert experiment.artifact_location.startswith(f"file://{tmp_path}/runs/mlartifacts/")
    history = client.get_metric_history(state["run_id"], "env_steps")
    assert [m.value for m in history] == [256, 512, 768, 1024]
    params = client.get_run(state["run_id"]).data.params
    assert params["algo"] == "ppo" and params["variant"] == "full" and params["hp.lr"] == "0.0003"
    # $MLFLOW_TRACKING_URI, where it is set, is the default store instead
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path}/elsewhere/mlflow.db")
    (tmp_path / "elsewhere").mkdir()
    other = runner.invoke(app, args + ["--steps", "256", "--seed", "1"])
    assert other.exit_code == 0, other.output
    there = mlflow.tracking.MlflowClient(f"sqlite:///{tmp_path}/elsewhere/mlflow.db")
    [recorded] = there.search_runs([e.experiment_id for e in there.search_experiments()])
    assert recorded.data.params["seed"] == "1"
    assert not client.search_runs([experiment.experiment_id], "params.seed = '1'")


@pytest.mark.parametrize("variant, rm_in_reward", [("full", True), ("no-rm-reward", False),
                                                    ("baseline", False)])
def test_each_variant_optimises_its_own_reward(local_ray, tmp_path, variant, rm_in_reward):
    seen = []
    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="ppo",
                      variant=variant, steps=2048, out=str(tmp_path), checkpoint_every=100,
                      overrides=PPO_SMALL)
    train(cfg, progress=False, on_iteration=seen.append)
    ended = [m for m in seen if "return_rm" in m]
    # The machine pays only in the variants that optimise its reward (info reports what was
    # paid) ...
    assert any(m["return_rm"] != 0 for m in ended) == rm_in_reward
    # ... and what RLlib optimised is the env's reward plus, only there, the machine's.
    for m in ended:
        optimised = m["return_env"] + (m["return_rm"] if rm_in_reward else 0.0)
        assert math.isclose(m["episode_return_mean"], optimised, rel_tol=1e-4, abs_tol=1e-6)


def test_train_errors_name_the_problem(tmp_path):
    with pytest.raises(TrainError, match="not a train task of minigrid-doorkey"):
        train(TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-16x16"], steps=10,
                          out=str(tmp_path)), progress=False)
    with pytest.raises(TrainError, match="--resume: no earlier run"):
        train(TrainConfig(taskset="minigrid-doorkey", resume=True, out=str(tmp_path)),
              progress=False)
    res = CliRunner().invoke(app, ["train", "--taskset", "minigrid-doorkey", "--algo", "a2c",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--algo a2c" in res.output
    res = CliRunner().invoke(app, ["train", "--taskset", "minigrid-doorkey", "--hp", "nstep",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 2 and "expected NAME=VALUE" in res.output
    res = CliRunner().invoke(app, ["train", "--taskset", "minigrid-doorkey", "--larms",
                                   str(tmp_path / "nofm"), "--out", str(tmp_path)])
    assert res.exit_code == 2 and "no finished artifact" in res.output


def test_ppo_with_the_reference_larm_learns_doorkey_5x5(local_ray, tmp_path):
    """The short real learning run CI keeps: the full variant solves DoorKey-5x5 within 20k
    steps (about 30 s here; benchmarks/learning_check.py runs the longer comparison). A random
    policy also stumbles on the goal of so small a room now and then, so learning is read in
    the env's own return, which pays less the longer an episode takes."""
    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="ppo",
                      variant="full", steps=20_000, seed=0, out=str(tmp_path),
                      checkpoint_every=1000, overrides={"lr": 3e-4, "num_envs": 8,
                                                        "rollout_steps": 64,
                                                        "anneal_lr": False})
    curve = [m for m in train(cfg, progress=False)["curve"] if "success" in m]
    first, last = curve[:3], curve[-3:]
    mean = lambda rows, key: sum(m[key] for m in rows) / len(rows)  # noqa: E731
    assert mean(first, "return_env") < 0.5, first
    assert mean(last, "success") >= 0.9 and mean(last, "return_env") >= 0.7, last


def test_ppo_trains_on_the_xland_vector_env_with_per_task_curves(local_ray, tmp_path):
    seen = []
    cfg = TrainConfig(taskset="xland-3", algo="ppo", steps=3 * 1024, out=str(tmp_path),
                      checkpoint_every=100, overrides={"num_envs": 4, "rollout_steps": 256})
    train(cfg, progress=False, on_iteration=seen.append)
    # 4 envs rounded up to 6: every one of the 3 tasks gets two sub-envs.
    assert [m["env_steps"] for m in seen] == [1536, 3072]
    ended = [m for m in seen if "return_env" in m]
    assert ended, seen
    tasks = {k.split(".", 1)[1] for m in ended for k in m if k.startswith("success.")}
    assert tasks == {"xland-medium-1", "xland-medium-3", "xland-medium-6"}


def test_sac_trains_on_meta_world_and_only_there(local_ray, tmp_path):
    cfg = TrainConfig(taskset="metaworld-5", tasks=[_first_train_task("metaworld-5")],
                      algo="sac", steps=150, out=str(tmp_path), checkpoint_every=100,
                      overrides={"learning_starts": 100, "batch_size": 32})
    seen = []
    train(cfg, progress=False, on_iteration=seen.append)
    assert seen[-1]["env_steps"] >= 150
    assert any("learner.qf_loss" in m and math.isfinite(m["learner.qf_loss"]) for m in seen), seen
    with pytest.raises(TrainError, match="MiniGrid trains with dqn or rainbow or ppo"):
        train(TrainConfig(taskset="minigrid-doorkey", algo="sac", steps=10, out=str(tmp_path)),
              progress=False)
    with pytest.raises(TrainError, match="Meta-World trains with sac"):
        train(TrainConfig(taskset="metaworld-5", algo="ppo", steps=10, out=str(tmp_path)),
              progress=False)


def _first_train_task(name: str) -> str:
    from tasksets.registry import load_taskset
    return load_taskset(name).split("train")[0].id


@pytest.fixture(scope="module")
def embedder_32d(tmp_path_factory) -> str:
    """Another phi: the packaged MiniLM with a seeded 384 -> 32 dense layer on top, saved as a
    sentence-transformers folder (what a user's local model is)."""
    import torch
    from sentence_transformers import SentenceTransformer
    from sentence_transformers.sentence_transformer.modules import Dense

    from harness.larm.embeddings import DEFAULT_MODEL, resolve_model_path

    torch.manual_seed(0)
    base = SentenceTransformer(resolve_model_path(DEFAULT_MODEL), device="cpu",
                               local_files_only=True)
    dense = Dense(384, 32, activation_function=torch.nn.Tanh())
    model = SentenceTransformer(modules=[*base, dense])
    folder = tmp_path_factory.mktemp("phi") / "minilm-32d"
    model.save(str(folder))
    return str(folder)


@pytest.mark.slow  # 1 min: a second embedder loaded and trained
def test_another_embedder_trains_is_recorded_and_is_loaded_only_when_named(local_ray, tmp_path,
                                                                        embedder_32d):
    from harness.eval.rollout import EvalError, evaluate
    from harness.larm.embeddings import SentenceTransformerEmbedder
    from harness.rl.policy import read_policy

    assert SentenceTransformerEmbedder(embedder_32d).dim == 32
    result = CliRunner().invoke(app, [
        "train", "--taskset", "minigrid-doorkey", "--task", "doorkey-5x5", "--algo", "ppo",
        "--steps", "256", "--hp", "num_envs=2", "--hp", "rollout_steps=128",
        "--embedder", embedder_32d, "--out", str(tmp_path), "--tracking-uri",
        f"sqlite:///{tmp_path}/mlflow.db"])
    assert result.exit_code == 0, result.output
    # Its own run folder (another phi is another run), and the spec names the folder.
    [policy] = list(tmp_path.rglob("policy"))
    assert "ppo-minilm-32d" in str(policy)
    files = read_policy(str(policy))
    assert files.spec.embedder == embedder_32d
    z = [v for k, v in files.state().items() if k.endswith("weight") and 32 in v.shape]
    assert z, "no layer of the policy reads a 32-d embedding"
    # A policy alone does not get a model loaded: the user names it.
    with pytest.raises(EvalError, match=f"pass --embedder {embedder_32d}"):
        evaluate(str(policy), split="train", seeds=(0,), episodes=1, progress=False)
    with pytest.raises(EvalError, match="trained with"):
        evaluate(str(policy), split="train", seeds=(0,), episodes=1, progress=False,
                 embedder_model="all-MiniLM-L6-v2")
    ev = evaluate(str(policy), split="train", seeds=(0,), episodes=2, progress=False,
                  embedder_model=embedder_32d)
    assert [len(r.success) for r in ev.results] == [2] * len(ev.tasks) and len(ev.tasks) == 4


def test_an_embedder_that_is_not_there_is_an_error_before_anything_is_written(tmp_path):
    result = CliRunner().invoke(app, ["train", "--taskset", "minigrid-doorkey", "--embedder",
                                      str(tmp_path / "no-such-model"), "--out",
                                      str(tmp_path / "out")])
    assert result.exit_code != 0 and "nothing is downloaded" in result.output, result.output
    assert not (tmp_path / "out").exists()
