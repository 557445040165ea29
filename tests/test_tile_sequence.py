"""TileSequence, the harness's MiniGrid room whose task progress no observation shows: the order
is enforced, progress is hidden from the image, bad orders are refused, and the task set's
reference machines track the env's own progress on solved and random episodes."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from harness.envs.minigrid import make_minigrid
from harness.envs.minigrid_solver import solve
from harness.envs.tile_sequence import ENV_ID, TileSequenceEnv
from tasksets.registry import load_taskset

FORWARD, RIGHT = 2, 1


def _face_and_step(env, target: tuple[int, int]):
    """Put the agent on a free cell next to ``target``, facing it, and step onto it."""
    u = env.unwrapped
    x, y = target
    for d, (dx, dy) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
        sx, sy = x - dx, y - dy
        if 0 < sx < u.width - 1 and 0 < sy < u.height - 1 and u.grid.get(sx, sy) is None:
            u.agent_pos, u.agent_dir = (sx, sy), d
            return env.step(FORWARD)
    raise AssertionError(f"no free cell next to {target}")


def _tiles(env) -> dict[str, tuple[int, int]]:
    u = env.unwrapped
    return {u.grid.get(i, j).color: (i, j) for i in range(u.width) for j in range(u.height)
            if u.grid.get(i, j) is not None and u.grid.get(i, j).type == "floor"}


def test_only_the_next_tile_of_the_order_advances_and_the_last_one_succeeds():
    env = make_minigrid(ENV_ID)
    env.reset(seed=3)
    tiles = _tiles(env)
    assert set(tiles) == {"red", "blue", "yellow"}
    _, reward, terminated, _, _ = _face_and_step(env, tiles["blue"])  # out of order
    assert (env.unwrapped.progress, reward, terminated) == (0, 0, False)
    _face_and_step(env, tiles["red"])
    assert env.unwrapped.progress == 1
    _, reward, terminated, _, _ = _face_and_step(env, tiles["yellow"])  # still out of order
    assert (env.unwrapped.progress, terminated) == (1, False)
    _face_and_step(env, tiles["blue"])
    _, reward, terminated, _, _ = _face_and_step(env, tiles["yellow"])
    assert env.unwrapped.progress == 3 and terminated and reward > 0


def test_the_observation_does_not_show_the_progress():
    env = make_minigrid(ENV_ID)
    obs, _ = env.reset(seed=0)
    ahead = copy.deepcopy(env.unwrapped)
    ahead.progress = 2
    assert np.array_equal(env.unwrapped.gen_obs()["image"], ahead.gen_obs()["image"])
    tiles_before = _tiles(env)
    _face_and_step(env, tiles_before["red"])
    assert env.unwrapped.progress == 1 and _tiles(env) == tiles_before, "tiles stay as they were"


def test_the_order_picks_the_mission_and_the_layout_not_the_order():
    a = make_minigrid(ENV_ID, order=["red", "blue", "yellow"])
    b = make_minigrid(ENV_ID, order=["yellow", "red", "blue"])
    a.reset(seed=5), b.reset(seed=5)
    assert a.unwrapped.mission != b.unwrapped.mission
    assert b.unwrapped.mission == "step on the yellow tile, then the red tile, then the blue tile"
    assert _tiles(a) == _tiles(b), "the same seed lays the same colors out whatever the order"


@pytest.mark.parametrize("order", [["red", "red", "blue"], ["red", "blue"],
                                   ["red", "blue", "pink"]])
def test_a_bad_order_is_refused_naming_it(order):
    with pytest.raises(ValueError, match="TileSequence order"):
        TileSequenceEnv(order=order)


@pytest.mark.parametrize("task_id", ["tiles-red-blue-yellow", "tiles-yellow-red-blue"])
def test_the_reference_machine_follows_the_env_progress(task_id, embedder):
    """On a solved episode and on random play, the machine's state index is the env's hidden
    progress at every step, and it is final exactly when the env succeeds."""
    task = load_taskset("minigrid-sequence").task(task_id)
    env = task.make_product_env(embedder)
    for seed in range(3):
        env.reset(seed=seed)
        rng, terminated, truncated = np.random.default_rng(seed), False, False
        # random moves and turns first (none on seed 0), then a plan from wherever they left it
        for phase in ([int(a) for a in rng.integers(0, 3, 40 * seed)], None):
            for action in phase if phase is not None else solve(env):
                _, _, terminated, truncated, info = env.step(action)
                progress = env.unwrapped.progress
                assert info["larm_state"] == f"u{progress}", (seed, info["larm_state"])
                assert info["larm_final"] == info["success"] == (progress == 3)
                if terminated or truncated:
                    break
            if terminated or truncated:
                break
        assert terminated or truncated
