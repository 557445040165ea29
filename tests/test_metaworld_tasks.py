"""Meta-World: the five reference LARMs (tasksets/reference/metaworld), their labeling functions
and the sparse-reward env of harness.envs.metaworld, run on real episodes."""

import ast
import functools
from decimal import Decimal
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import PAPER

from harness.envs.metaworld import (
    METAWORLD_API,
    METAWORLD_TASKS,
    MISSIONS,
    SparseSuccessReward,
    make_metaworld,
    scripted_policy,
)
from harness.envs.product import LARMWrapper, info_success, obs_and_info
from harness.families import label_samples
from harness.larm.labeling import METAWORLD, load_labeling
from harness.larm.runtime import compile_larm
from harness.larm.text import load_larm
from harness.larm.verifier import verify

REFERENCE = Path(__file__).resolve().parents[1] / "tasksets" / "reference" / "metaworld"
FILES = {task: task.removesuffix("-v3").replace("-", "_") for task in METAWORLD_TASKS}
# The repair of the paper's machine: rewards between non-final states are potential-based,
# R(u, e, u') = PHI[u'] - PHI[u], so every cycle sums to exactly zero.
PHI = {"u0": Decimal(0), "u1": Decimal("0.2"), "u2": Decimal("0.6"), "u3": Decimal("1.4")}
# What the expert does: approach, grasp, carry, place; no regress, 0.2 + 0.4 + 0.8 + 1.5.
EXPERT_PATH = ["u0", "u1", "u2", "u3", "u4"]
EXPERT_RM_RETURN = 2.9


def reference(task):
    stem = FILES[task]
    return load_larm(REFERENCE / f"{stem}.rm"), (REFERENCE / f"{stem}_labels.py").read_text()


def function_names(source):
    return [n.name for n in ast.parse(source).body if isinstance(n, ast.FunctionDef)]


@functools.cache
def admitted(task):
    larm, source = reference(task)
    lab = load_labeling(source, larm.events, policy=METAWORLD)  # static gate only
    assert lab.diagnostics == [], lab.diagnostics
    return lab


def wrapped(task, seed):
    larm, _ = reference(task)
    states = len(compile_larm(larm).states)
    return LARMWrapper(make_metaworld(task, seed=seed), larm, admitted(task),
                       np.zeros((states, 4), np.float32), task_id=task,
                       label_args=obs_and_info, success=info_success)


@functools.cache
def expert_episode(task, seed=0, max_steps=500):
    """The scripted policy through the product env until env success: ((obs, info), ...).
    A fresh env per episode: a reused one draws its goal from its own history, not the seed."""
    env, policy = wrapped(task, seed), scripted_policy(task)
    obs, info = env.reset(seed=seed)
    steps = []
    for _ in range(max_steps):
        obs, _, terminated, truncated, info = env.step(policy.get_action(obs["obs"]))
        steps.append((obs["obs"].copy(), dict(info)))
        if info["success"] or terminated or truncated:
            break
    env.close()
    return tuple(steps)


def visited(infos):
    """The LARM states an episode went through, from the initial one, repeats collapsed."""
    path = ["u0"]
    for info in infos:
        if info["larm_state"] != path[-1]:
            path.append(info["larm_state"])
    return path


def test_module_constants_cover_the_five_tasks():
    assert set(MISSIONS) == set(METAWORLD_TASKS) == set(FILES)
    assert all(m and "\n" not in m for m in MISSIONS.values())
    for key in ("success", "near_object", "grasp_success", "grasp_reward", "in_place_reward",
                "obj_to_target", "unscaled_reward", "obs[36:39]", "obs[18:36]", "obs[11:14]"):
        assert key in METAWORLD_API


def test_observation_layout_matches_the_api_text():
    """The offsets the API text and the labels rely on, read from the simulator."""
    env = make_metaworld("pick-place-v3", seed=0)
    obs, _ = env.reset(seed=0)
    sim = env.unwrapped
    assert obs.shape == (39,)
    prev = obs.copy()
    obs, *_ = env.step(np.array([0.5, 0.5, -0.5, 1.0]))
    assert np.allclose(obs[18:36], prev[:18])  # previous frame
    assert np.allclose(obs[36:39], sim._target_pos)  # goal
    assert np.allclose(obs[4:7], sim.get_body_com("obj"))  # object 1
    assert np.allclose(sim.tcp_center, obs[:3] - [0, 0, 0.045], atol=0.005)  # fingertips
    env.close()


def test_paper_machine_has_the_positive_cycle_the_references_fix():
    codes = [d.code for d in verify(load_larm(PAPER / "metaworld.rm"))]
    assert "positive-reward-cycle" in codes


@pytest.mark.parametrize("task", METAWORLD_TASKS)
def test_reference_verifies_clean(task):
    larm, source = reference(task)
    assert verify(larm, labeling_functions=function_names(source)) == []
    assert larm.final_states == ("u4",)
    assert set(larm.instructions) == set(larm.states)
    finals = set(larm.final_states)
    for (source_state, event, target), reward in larm.reward_table().items():
        if target in finals:
            assert reward > max(PHI.values()), (event, reward)  # terminal dominance
        else:
            assert reward == PHI[target] - PHI[source_state], (source_state, event, target)
    for t in larm.transitions:  # unrewarded moves between non-final states are level ones
        if t.target not in finals and (t.source, t.event, t.target) not in larm.reward_table():
            assert PHI[t.source] == PHI[t.target], t


@pytest.mark.parametrize("task", METAWORLD_TASKS)
def test_labeling_probes_clean(task):
    """The probe on random-walk states plus states of an expert episode (a random walk alone
    never nears the object, so every function would be reported constant there)."""
    larm, source = reference(task)
    steps = expert_episode(task)
    expert = [steps[i] for i in range(0, len(steps), 6)] + [steps[-1]]
    samples = label_samples(f"Meta-World/{task}", 16, 0) + expert
    lab = load_labeling(source, larm.events, policy=METAWORLD, samples=samples)
    assert lab.diagnostics == []
    assert set(lab.names) == set(larm.events)


@pytest.mark.parametrize("task", METAWORLD_TASKS)
def test_scripted_episode_reaches_success_and_final(task):
    infos = [info for _, info in expert_episode(task)]
    assert len(infos) < 500
    assert infos[-1]["success"] and infos[-1]["larm_final"]
    assert not any(i["larm_final"] for i in infos[:-1])  # final exactly at success, not before
    assert visited(infos) == EXPERT_PATH
    assert sum(i["reward_rm"] for i in infos) == pytest.approx(EXPERT_RM_RETURN)
    # SparseSuccessReward under the product env: 0 until success, 1 at success.
    assert [i["reward_env"] for i in infos[:-1]] == [0.0] * (len(infos) - 1)
    assert infos[-1]["reward_env"] == 1.0
    assert any(i["dense_reward"] > 0 for i in infos)


@pytest.mark.parametrize("task", METAWORLD_TASKS)
def test_random_actions_never_reach_final(task):
    env = wrapped(task, 0)
    for seed in range(3):
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(30):
            *_, info = env.step(env.action_space.sample())
            assert not info["larm_final"], (seed, info["larm_state"])
            assert info["reward_env"] == 0.0
    env.close()


class _Scripted(gym.Env):
    """Pays dense reward 5.0 and reports the given success flags in turn."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Discrete(1)

    def __init__(self, flags):
        self.flags, self.t = flags, 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, np.float32), 5.0, False, False, {"success": self.flags[self.t - 1]}


def test_sparse_success_reward_pays_only_on_success():
    env = SparseSuccessReward(_Scripted([0.0, 0.0, 1.0, 0.0]))
    env.reset()
    steps = [env.step(0) for _ in range(4)]
    assert [s[1] for s in steps] == [0.0, 0.0, 1.0, 0.0]
    assert [s[4]["dense_reward"] for s in steps] == [5.0] * 4


def test_make_metaworld_dense_when_not_sparse():
    env = make_metaworld("pick-place-v3", seed=0, sparse=False)
    assert not isinstance(env, SparseSuccessReward)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(4))
    assert "dense_reward" not in info
    assert reward == pytest.approx(info["unscaled_reward"]) and 0 < reward < 1
    env.close()


@pytest.mark.parametrize("make", [make_metaworld, scripted_policy])
def test_unknown_task_is_named(make):
    with pytest.raises(ValueError, match="'pick-plase-v3'"):
        make("pick-plase-v3")


@pytest.mark.slow
@pytest.mark.parametrize("task", METAWORLD_TASKS)
def test_scripted_episodes_across_goals(task):
    """Seeds 1-9 draw other goals: the expert still walks the machine u0 -> ... -> u4."""
    for seed in range(1, 10):
        infos = [info for _, info in expert_episode(task, seed)]
        assert infos[-1]["success"] and infos[-1]["larm_final"], seed
        assert visited(infos) == EXPERT_PATH, seed
