"""Training runs as Ray Tune trials (harness.rl.tuning): what each asks for, how an
experiment is named, and a run that fails beside one that trains."""

import json
import os
from dataclasses import replace

import pytest

from harness.rl.config import TrainConfig, TrainError
from harness.rl.tuning import experiment_name, plan_trials, train_trials

PPO_TINY = {"lr": 3e-4, "num_envs": 2, "rollout_steps": 128}  # 256 env steps an iteration


def _cfg(algo: str, seed: int = 0, **kw) -> TrainConfig:
    return TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo=algo, seed=seed,
                       **{"steps": 512, **kw})


def test_trials_ask_for_what_they_need_or_an_even_share():
    # PPO samples in its own process: one CPU, or an even share where CPUs outnumber runs
    assert [t.cpus for t in plan_trials([_cfg("ppo", s) for s in range(4)], 2, 2)] == [1] * 4
    assert [t.cpus for t in plan_trials([_cfg("ppo")], 2, 2)] == [2]
    assert [t.cpus for t in plan_trials([_cfg("ppo", s) for s in range(2)], 8, 4)] == [4, 4]
    # DQN's remote env runner is a bundle of its own, beside the driver's
    (dqn,) = plan_trials([_cfg("dqn", num_env_runners=1)], 2, 2)
    assert dqn.bundles == [{"CPU": 1.0}, {"CPU": 1.0}]
    # by default DQN samples beside its learner on MiniGrid (Python envs), in one process on
    # XLand's compiled vector env (a sampling process there slowed the learner beside it)
    (minigrid,) = plan_trials([_cfg("dqn", seed=0)], 2, 2)
    xland = TrainConfig(taskset="xland-3", algo="rainbow", steps=512)
    assert (len(minigrid.bundles), len(plan_trials([xland], 2, 2)[0].bundles)) == (2, 1)
    (gpu,) = plan_trials([_cfg("ppo", num_gpus=1)], 16, 16)
    assert gpu.bundles == [{"CPU": 16.0, "GPU": 1.0}]
    with pytest.raises(TrainError, match="needs 3 CPUs .* no node has more than 2"):
        plan_trials([_cfg("dqn", num_env_runners=2)], 4, 2)


def test_the_same_runs_name_the_same_experiment():
    a = [_cfg("ppo", 0), _cfg("ppo", 1)]
    assert experiment_name(a) == experiment_name([_cfg("ppo", 0), _cfg("ppo", 1)])
    assert experiment_name(a) != experiment_name(a[:1])
    assert experiment_name(a) != experiment_name([_cfg("ppo", 0), _cfg("ppo", 2)])
    # a resumed run is the same run
    assert experiment_name(a) == experiment_name([replace(c, resume=True) for c in a])


def test_a_bad_hyperparameter_stops_every_run_before_any_starts(tmp_path):
    # refused when the runs' configs are made, before any is handed to Tune
    with pytest.raises(TrainError, match="no hyperparameter 'rollout_stepz'"):
        _cfg("ppo", out=str(tmp_path), overrides={"rollout_stepz": 8})
    assert not any(tmp_path.iterdir())


# 2.5 min under CI's load (35 s alone); CI keeps the 2-node sweep's Tune trials
@pytest.mark.slow
def test_a_run_that_fails_leaves_the_other_to_finish(local_ray, tmp_path):
    """Seed 0's folder holds a state file that is not one; seed 1 trains meanwhile, in a
    process of its own, pinned to a core of its own, with torch's threads set to match.
    The failure is not retried: it would fail the same way on any node."""
    good, bad = (_cfg("ppo", s, out=str(tmp_path / "runs"), steps=256, overrides=PPO_TINY)
                 for s in (1, 0))
    os.makedirs(bad.run_dir)
    with open(os.path.join(bad.run_dir, "state.json"), "w") as f:
        f.write("[1, 2")  # cut short
    with pytest.raises(TrainError) as e:
        train_trials([good, bad], str(tmp_path / "tune"), progress=False)
    assert bad.run_dir in str(e.value) and "is not a training state" in str(e.value)
    assert "the other runs finished" in str(e.value)
    state = json.loads(open(os.path.join(good.run_dir, "state.json")).read())
    assert state["curve"][-1]["env_steps"] == 256
    assert state["config"]["overrides"]["torch_threads"] == 1
    assert state["ran_on"]["driver"]["pid"] != os.getpid()
    assert state["resumed_from"] == []
    result = json.loads(open(os.path.join(good.run_dir, "trained.json")).read())
    assert result["curve"] == state["curve"]


@pytest.mark.parametrize("text", ["[1, 2", "[]", '{"curve": [1], "ran_on": {}, "seconds": 1}',
                                  '{"curve": [], "ran_on": [], "seconds": 1}'])
def test_a_damaged_run_record_is_one_message_naming_it(tmp_path, text):
    from harness.rl.tuning import _read_trained, finished

    path = tmp_path / "trained.json"
    path.write_text(text)
    with pytest.raises(TrainError, match="trained.json is not a finished run's record"):
        _read_trained(str(path))
    assert not finished(str(tmp_path), 1)  # and the run is trained again from its state


def test_a_trials_folder_is_named_short_and_plain():
    from types import SimpleNamespace

    from harness.rl.tuning import _trial_name

    trial = SimpleNamespace(config={"trial": {"index": 3, "label": "xland-1 ppo/full seed 0 "
                                                                   "(xland-medium-1)"}})
    assert _trial_name(trial) == "trial-003-xland-1-ppo-full-seed-0-xland-medium-1"
