"""Training runs side by side (harness.rl.side_by_side): how the cores are shared out, and
a run that fails while another trains."""

from __future__ import annotations

import json

import pytest

from harness.rl.config import TrainConfig, TrainError
from harness.rl.side_by_side import plan_slots, train_side_by_side

PPO_TINY = {"lr": 3e-4, "num_envs": 2, "rollout_steps": 128}  # 256 env steps an iteration


def _cfgs(algo: str, n: int, **kw) -> list[TrainConfig]:
    return [TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo=algo, seed=s,
                        **kw) for s in range(n)]


def test_runs_share_the_cores_only_where_each_fits_its_share():
    # PPO samples in its own process: one core a run, as many at once as there are cores
    assert plan_slots(_cfgs("ppo", 4), [0, 1]) == [[0], [1]]
    assert plan_slots(_cfgs("ppo", 2), list(range(5))) == [[0, 1], [2, 3]]
    # one run, or one core: nothing to share
    assert plan_slots(_cfgs("ppo", 1), [0, 1]) == [[0, 1]]
    assert plan_slots(_cfgs("ppo", 3), [3]) == [[3]]
    # DQN keeps a remote env runner on 2+ cores: two cores a run
    assert plan_slots(_cfgs("dqn", 3), [0, 1]) == [[0, 1]]
    assert plan_slots(_cfgs("dqn", 3), list(range(8))) == [[0, 1], [2, 3], [4, 5]]
    # ... unless it samples in its own process (learning_check.py --num-env-runners 0)
    assert plan_slots(_cfgs("dqn", 3, num_env_runners=0), [0, 1]) == [[0], [1]]
    # on a cluster, runs stay one after the other (their folders would be on other nodes)
    assert plan_slots(_cfgs("ppo", 4, address="10.0.0.1:6379"), [0, 1]) == [[0, 1]]


def test_a_bad_hyperparameter_stops_every_run_before_any_starts(tmp_path):
    # refused when the runs' configs are made, before any is handed to train_side_by_side
    with pytest.raises(TrainError, match="no hyperparameter 'rollout_stepz'"):
        _cfgs("ppo", 2, out=str(tmp_path), overrides={"rollout_stepz": 8})
    assert not any(tmp_path.iterdir())


def test_a_run_that_fails_leaves_the_other_to_finish(local_ray, tmp_path):
    """Seed 0 resumes from a state file that is not one; seed 1 trains meanwhile, in a
    process of its own, on a core of its own, with torch's threads set to match."""
    import os

    good, bad = _cfgs("ppo", 2, out=str(tmp_path), steps=256, overrides=PPO_TINY)[::-1]
    os.makedirs(bad.run_dir)
    with open(os.path.join(bad.run_dir, "state.json"), "w") as f:
        f.write("[1, 2")  # cut short
    from dataclasses import replace

    with pytest.raises(TrainError) as e:
        train_side_by_side([good, replace(bad, resume=True)], progress=False)
    assert bad.run_dir in str(e.value) and "is not a training state" in str(e.value)
    assert "the other runs finished" in str(e.value)
    state = json.loads(open(os.path.join(good.run_dir, "state.json")).read())
    assert state["curve"][-1]["env_steps"] == 256
    assert state["config"]["overrides"]["torch_threads"] == 1
    assert state["ran_on"]["driver"]["pid"] != os.getpid()
