"""The product-MDP wrapper: observation, reward and info contract, and the ablation modes."""

import gymnasium as gym
import numpy as np
import pytest

from harness.envs.minigrid import make_minigrid
from harness.envs.product import VARIANTS, LARMLabelingError, LARMWrapper
from harness.larm.labeling import load_labeling
from harness.larm.runtime import compile_larm
from harness.larm.text import parse_larm

TURN = parse_larm("""REWARD_MACHINE:
STATES: u0, u1, u2
INITIAL_STATE: u0
TRANSITION_FUNCTION:
(u0, faces_down) -> u1
(u0, else) -> u0
(u1, faces_left) -> u2
(u1, else) -> u1
(u2, else) -> u2
REWARD_FUNCTION:
(u0, faces_down, u1) -> 0.25
(u1, faces_left, u2) -> 1.0
""")
LABELS = """def faces_down(env):
    return env.agent_dir == 1

def faces_left(env):
    return env.agent_dir == 2
"""
EMB = np.arange(9, dtype=np.float32).reshape(3, 3) + 1


def _env(variant="full", labels=LABELS, **kw):
    lab = load_labeling(labels, TURN.events)
    return LARMWrapper(make_minigrid("MiniGrid-Empty-5x5-v0"), TURN, lab, EMB, task_id="turns",
                       variant=variant, **kw)


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_mode_keeps_the_observation_space_and_drops_its_part(variant):
    env = _env(variant)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs["larm"].shape == (3,)
    assert info["larm_state"] == "u0" and info["task_id"] == "turns"
    rewards = []
    for _ in range(2):  # agent_dir 0 -> 1 -> 2: both events fire in order
        obs, reward, terminated, truncated, info = env.step(1)
        rewards.append((reward, info["reward_env"], info["reward_rm"]))
        assert reward == pytest.approx(info["reward_env"] + info["reward_rm"])
    assert info["larm_state"] == "u2" and info["larm_final"] and info["larm_event"] == "faces_left"
    keeps_rm, keeps_emb = variant in ("full", "no-embedding"), variant in ("full", "no-rm-reward")
    assert [r[2] for r in rewards] == ([0.25, 1.0] if keeps_rm else [0.0, 0.0])
    np.testing.assert_array_equal(obs["larm"], EMB[2] if keeps_emb else np.zeros(3))


def test_else_is_reported_and_the_env_reward_and_success_pass_through():
    env = _env()
    env.reset(seed=0)
    _, reward, *_, info = env.step(2)  # forward: direction unchanged
    assert info["larm_event"] == "else" and info["larm_state"] == "u0" and reward == 0.0
    # Empty-5x5: right, right from the start position leads to the goal at (3, 3)
    env.reset(seed=0)
    for a in (2, 2, 1, 2, 2):
        *_, terminated, _, info = env.step(a)
    assert terminated and info["success"] and info["reward_env"] > 0


def test_terminate_on_final_ends_the_episode_only_when_asked():
    for flag in (False, True):
        env = _env(terminate_on_final=flag)
        env.reset(seed=0)
        env.step(1)
        *_, terminated, _, info = env.step(1)
        assert info["larm_final"] and terminated == flag


def test_a_failing_labeling_function_names_the_task_state_and_function():
    env = _env(labels=LABELS.replace("return env.agent_dir == 1", "return 1 / 0"))
    env.reset(seed=0)
    with pytest.raises(LARMLabelingError, match="task 'turns', LARM state u0: labeling function "
                                                "faces_down raised ZeroDivisionError"):
        env.step(1)


def test_bad_arguments_are_named():
    lab = load_labeling(LABELS, TURN.events)
    with pytest.raises(ValueError, match="task 'turns': embeddings must be \\[3, dim\\]"):
        LARMWrapper(make_minigrid("MiniGrid-Empty-5x5-v0"), TURN, lab, EMB[:2], task_id="turns")
    with pytest.raises(ValueError, match="variant 'no-rm' is not one of"):
        LARMWrapper(make_minigrid("MiniGrid-Empty-5x5-v0"), TURN, lab, EMB, task_id="turns",
                    variant="no-rm")


def test_wrapper_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    check_env(_env(), skip_render_check=True)
    assert len(compile_larm(TURN).states) == 3
    assert isinstance(_env().observation_space, gym.spaces.Dict)
