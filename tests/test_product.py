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


def test_machine_values_and_potential_rewards_of_doorkey():
    from conftest import PAPER

    from harness.larm import load_larm
    from harness.larm.runtime import machine_values, potential_rewards

    tables = compile_larm(load_larm(PAPER / "doorkey.rm"))
    g = 0.99
    v = machine_values(tables, g)
    assert v == pytest.approx([0.2 + g * (0.3 + g), 0.3 + g, 1.0, 0.0])
    shaped = potential_rewards(tables, g)
    col = {e: j for j, e in enumerate(tables.events)}
    # the best path pays what the machine pays; dropping the key costs V(u1) - g V(u0)
    assert shaped[0, col["has_key"]] == pytest.approx(0.2)
    assert shaped[1, col["is_door_in_env_open"]] == pytest.approx(0.3)
    assert shaped[2, col["at_goal"]] == pytest.approx(1.0)
    assert shaped[1, col["not_has_key"]] == pytest.approx(v[1] - g * v[0])
    assert shaped[1, tables.else_column] == pytest.approx((1 - g) * v[1])
    with pytest.raises(ValueError, match="a discount is in"):
        machine_values(tables, 1.0)


def test_potential_shaping_telescopes_to_the_initial_value_on_real_episodes(embedder):
    """Whatever the walk (solver halfway, random actions, solver to the goal), the discounted
    shaped R_RM of a terminated episode is V*(u0): no walk, cycle or detour earns more."""
    from harness.envs.minigrid_solver import solve
    from tasksets.registry import load_taskset

    g = 0.99
    env = load_taskset("minigrid-doorkey").task("doorkey-5x5").make_product_env(
        embedder, shaping_gamma=g)
    for seed in range(3):
        env.reset(seed=seed)
        rng, plan = np.random.default_rng(seed), solve(env)
        actions = plan[:len(plan) // 2] + rng.integers(0, 6, 8).tolist()
        ret, t, terminated = 0.0, 0, False
        while not terminated:
            for a in actions:
                _, _, terminated, truncated, info = env.step(int(a))
                ret += g ** t * info["reward_rm"]
                t += 1
                assert not truncated
                if terminated:
                    break
            actions = solve(env) if not terminated else []
        assert info["larm_final"] and ret == pytest.approx(env.values[0], rel=1e-6)
