"""The evaluation epsilon of Q-learners: an untrained RLlib DQN policy acts greedily at 0,
uniformly at 1, and in between replaces the share of greedy actions the probability says; by
default it is the epsilon the policy's training ended at (the field's protocol), --greedy
one flag away; a PPO policy, a ReAct agent or a value outside [0, 1] is refused by name; a
submission records the epsilon it was evaluated with."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from harness.cli import app
from harness.eval.rollout import EvalError, EvalResult, evaluate
from harness.rl.policy import (SPEC_FILE, Policy, PolicyError, PolicySpec, export_policy,
                               load_policy)
from harness.stages import submit_stage
from leaderboards.records import _epsilon
from leaderboards.store import BoardError, Store, ranked

from test_leaderboards import TASKSET


@pytest.fixture(scope="module")
def dqn(tmp_path_factory, local_ray):
    """An exported DQN policy (RLlib's module, untrained) and its greedy actions on a batch."""
    import torch

    from harness.rl.train import TrainConfig, build_algorithm, trained_module

    root = tmp_path_factory.mktemp("dqn")
    path = root / "doorkey-tiny.yaml"
    path.write_text(TASKSET.replace("{ref}", os.path.abspath("tasksets/reference/minigrid")))
    algo, _ = build_algorithm(TrainConfig(taskset=str(path), algo="dqn", steps=100,
                                          num_env_runners=0))
    module = trained_module(algo)
    algo.stop()
    folder = export_policy(module, PolicySpec(algo="dqn", taskset=str(path)),
                           str(root / "policy"))
    spaces = (module.observation_space, module.action_space)
    obs = {k: np.stack([spaces[0][k].sample() for _ in range(400)]) for k in spaces[0]}
    with torch.no_grad():
        q = module.forward_inference({"obs": {k: torch.from_numpy(v) for k, v in obs.items()}})
    return {"taskset": str(path), "policy": folder, "spaces": spaces, "obs": obs,
            "greedy": q["actions"].numpy(), "n": spaces[1].n}


def test_epsilon_zero_is_greedy_and_one_is_uniform(dqn):
    greedy = load_policy(dqn["policy"], *dqn["spaces"])
    assert greedy.act(dqn["obs"], np.random.default_rng(0)).tolist() == dqn["greedy"].tolist()
    uniform = load_policy(dqn["policy"], *dqn["spaces"], epsilon=1.0)
    actions = np.concatenate([uniform.act(dqn["obs"], np.random.default_rng(s))
                              for s in range(5)])
    counts = np.bincount(actions, minlength=dqn["n"])
    # 2,000 uniform draws over n actions: each share within 0.05 of 1/n (about 6 sd)
    assert np.abs(counts / counts.sum() - 1 / dqn["n"]).max() < 0.05, counts


def test_epsilon_replaces_its_share_of_greedy_actions_reproducibly(dqn):
    pol = load_policy(dqn["policy"], *dqn["spaces"], epsilon=0.3)
    runs = [pol.act(dqn["obs"], np.random.default_rng(7)) for _ in range(2)]
    assert runs[0].tolist() == runs[1].tolist()  # the rollout's seeded rng decides
    changed = np.mean(np.concatenate([pol.act(dqn["obs"], np.random.default_rng(s))
                                      for s in range(5)]) != np.tile(dqn["greedy"], 5))
    expected = 0.3 * (1 - 1 / dqn["n"])  # a random action may be the greedy one
    assert abs(changed - expected) < 0.04, changed


@pytest.mark.parametrize("epsilon", [-0.1, 1.5])
def test_an_epsilon_outside_zero_to_one_is_refused(dqn, epsilon):
    with pytest.raises(PolicyError, match=f"epsilon {epsilon}: .*probability in \\[0, 1\\]"):
        load_policy(dqn["policy"], *dqn["spaces"], epsilon=epsilon)
    with pytest.raises(EvalError, match=f"--epsilon {epsilon}: a probability in \\[0, 1\\]"):
        evaluate(dqn["policy"], epsilon=epsilon, progress=False)


def test_a_ppo_policy_or_a_react_agent_takes_no_epsilon(dqn, tmp_path):
    ppo = PolicySpec(algo="ppo", taskset=dqn["taskset"])
    with pytest.raises(PolicyError, match="a ppo policy samples its own distribution"):
        Policy(ppo, None, epsilon=0.1)
    # a folder whose spec says PPO is refused before its weights, an env or a Ray task load
    folder = tmp_path / "ppo"
    shutil.copytree(dqn["policy"], folder)
    spec = json.loads((folder / SPEC_FILE).read_text())
    (folder / SPEC_FILE).write_text(json.dumps({**spec, "algo": "ppo", "preset": None}))
    with pytest.raises(EvalError, match="holds a ppo policy, which samples its own"):
        evaluate(str(folder), epsilon=0.05, progress=False)
    result = CliRunner().invoke(app, ["evaluate", "--agent", "react", "--fm", "x",
                                      "--taskset", dqn["taskset"], "--epsilon", "0.1"])
    assert result.exit_code != 0 and "--epsilon and --greedy are a DQN / Rainbow policy's" \
        in result.output


def test_a_submission_records_the_epsilon_it_was_evaluated_with(dqn, tmp_path):
    uri = f"sqlite:///{tmp_path}/m.db"
    rec, evals = submit_stage(dqn["policy"], dqn["taskset"], "untrained-dqn", uri,
                              seeds=(0,), episodes=1, progress=False, epsilon=0.05)
    rid, created = rec.run_id, rec.created
    assert created and {ev.epsilon for ev in evals.values()} == {0.05}
    assert Store(uri).client.get_run(rid).data.tags["extra.eval_epsilon"] == "0.05"
    cols, rows = ranked(Store(uri), "policy/doorkey-tiny")
    assert rows[0][cols.index("eval epsilon")] == "0.05"  # the board says how it was evaluated
    mixed = {"train": EvalResult("p", "t", "train", [], 0.0),
             "held-out": EvalResult("p", "t", "held-out", [], 0.05)}
    with pytest.raises(BoardError, match="several epsilons"):
        _epsilon(mixed)


def test_a_q_learner_is_evaluated_at_the_epsilon_its_training_ended_at(dqn, tmp_path):
    """No --epsilon: the preset's epsilon_end with the run's overrides (DQN's table ends at
    0.01, Rainbow's at 0.05); --greedy is 0; --greedy with another --epsilon is refused."""
    assert PolicySpec(algo="rainbow").final_epsilon == 0.05
    assert PolicySpec(algo="ppo").final_epsilon == 0.0
    ev = evaluate(dqn["policy"], split="train", seeds=(0,), episodes=1, progress=False)
    assert ev.epsilon == 0.01
    folder = tmp_path / "explores"
    shutil.copytree(dqn["policy"], folder)
    spec = json.loads((folder / SPEC_FILE).read_text())
    spec["overrides"] = {**spec.get("overrides", {}), "epsilon_end": 0.2}
    (folder / SPEC_FILE).write_text(json.dumps(spec))
    assert evaluate(str(folder), split="train", seeds=(0,), episodes=1,
                    progress=False).epsilon == 0.2
    run = CliRunner()
    base = ["evaluate", str(folder), "--split", "train", "--seeds", "0", "--episodes", "1"]
    shown = run.invoke(app, base)
    assert shown.exit_code == 0 and "(epsilon 0.2)" in shown.output, shown.output
    greedy = run.invoke(app, base + ["--greedy"])
    assert greedy.exit_code == 0 and "(epsilon" not in greedy.output, greedy.output
    both = run.invoke(app, base + ["--greedy", "--epsilon", "0.1"])
    assert both.exit_code == 2 and "--greedy and --epsilon 0.1: give one of them" in both.output


def test_evaluate_defaults_to_the_held_out_split_where_there_is_one_and_names_it(dqn, tmp_path):
    run = CliRunner()
    base = ["evaluate", dqn["policy"], "--seeds", "0", "--episodes", "1", "--max-steps", "5"]
    held = run.invoke(app, base)
    assert held.exit_code == 0 and "1 task of doorkey-tiny/held-out)" in held.output, held.output
    # the same policy on a set with no held-out task: its train split, and --split held-out
    # is refused with the splits the set has
    train_only = tmp_path / "train-only.yaml"
    text = Path(dqn["taskset"]).read_text()
    train_only.write_text(text[:text.index("  - id: doorkey-6x6")])
    train = run.invoke(app, base + ["--taskset", str(train_only)])
    assert train.exit_code == 0 and "1 task of doorkey-tiny/train)" in train.output, train.output
    refused = run.invoke(app, base + ["--taskset", str(train_only), "--split", "held-out"])
    assert refused.exit_code == 2, refused.output
    assert "no held-out task; its splits: train (1 task)" in " ".join(refused.output.split())
