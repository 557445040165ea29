"""The reference MiniGrid / BabyAI tasks: their machines verify clean, their labeling functions
load and probe clean, a planned solution of the env ends the machine in its final state, random
play does not, plus the env helpers (fixed layouts, env ids) and the planner."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from harness.envs.minigrid import MINIGRID_API, FixedLayout, make_minigrid
from harness.envs.minigrid_solver import NoSolutionError, solve
from harness.envs.product import LARMWrapper
from harness.families import label_samples
from harness.larm.diagnostics import ERROR, WARNING
from harness.larm.labeling import load_labeling
from harness.larm.runtime import compile_larm
from harness.larm.text import load_larm
from harness.larm.verifier import verify

REFERENCE = Path(__file__).resolve().parents[1] / "tasksets" / "reference" / "minigrid"

TASKS = {
    "MiniGrid-DoorKey-5x5-v0": "doorkey",
    "MiniGrid-DoorKey-6x6-v0": "doorkey",
    "MiniGrid-DoorKey-8x8-v0": "doorkey",
    "MiniGrid-DoorKey-16x16-v0": "doorkey",
    "MiniGrid-BlockedUnlockPickup-v0": "blocked_unlock_pickup",
    "BabyAI-UnlockToUnlock-v0": "unlock_to_unlock",
    "MiniGrid-KeyCorridorS3R3-v0": "key_corridor",
    "MiniGrid-TileSequence-7x7-v0": "tile_sequence",  # the harness's own: red, blue, yellow
    "MiniGrid-TileSequence-11x11-v0": "tile_sequence",
}
IDS = list(TASKS)
SOLVED_SEEDS = (0, 1)


# What must be true of the env when a machine enters its final state, written from the envs'
# generators (not from the labeling functions): on the goal; holding the target box; holding
# the ball (the only one, in the ball's room); holding the target ball; all three tiles walked.
FINAL_ORACLE = {
    "doorkey": lambda u: u.grid.get(*u.agent_pos) is not None
    and u.grid.get(*u.agent_pos).type == "goal",
    "blocked_unlock_pickup": lambda u: u.carrying is u.obj,
    "unlock_to_unlock": lambda u: u.carrying is not None and u.carrying.type == "ball",
    "key_corridor": lambda u: u.carrying is u.obj,
    "tile_sequence": lambda u: u.progress == len(u.order),
}


@functools.cache
def machine(name: str):
    return load_larm(str(REFERENCE / f"{name}.rm"))


@functools.cache
def labels_source(name: str) -> str:
    return (REFERENCE / f"{name}_labels.py").read_text()


@functools.cache
def labeling(name: str):
    """Admitted without probing (the probe has its own test)."""
    lab = load_labeling(labels_source(name), machine(name).events)
    assert not lab.diagnostics, [str(d) for d in lab.diagnostics]
    return lab


def wrapped(env_id: str, **kwargs) -> LARMWrapper:
    name = TASKS[env_id]
    larm = machine(name)
    embeddings = np.zeros((len(compile_larm(larm).states), 4), np.float32)
    return LARMWrapper(make_minigrid(env_id, **kwargs), larm, labeling(name), embeddings,
                       task_id=env_id)


@pytest.mark.parametrize("name", sorted(set(TASKS.values())))
def test_reference_machine_verifies_without_errors_or_warnings(name):
    larm = machine(name)
    diags = verify(larm, labeling_functions=labeling(name).names)
    assert not [str(d) for d in diags if d.severity in (ERROR, WARNING)]
    assert larm.final_states, "a final state is inferred"
    assert set(larm.instructions) == set(larm.states), "every state has an instruction"


@pytest.mark.parametrize("env_id", IDS)
def test_reference_labeling_admits_every_event_and_probes_clean_on_real_states(env_id):
    name = TASKS[env_id]
    events = machine(name).events
    lab = load_labeling(labels_source(name), events, samples=label_samples(env_id, 16, 0))
    assert set(lab.names) == set(events)
    # Events that need progress (at the goal, a door open) cannot hold on a short random walk,
    # so "returned the same on every sample" (an info) is the only diagnostic allowed.
    assert not [str(d) for d in lab.diagnostics if d.code != "labeling-probe-constant"]
    assert all(d.severity not in (ERROR, WARNING) for d in lab.diagnostics)


@pytest.mark.parametrize("seed", SOLVED_SEEDS)
@pytest.mark.parametrize("env_id", IDS)
def test_planned_solution_succeeds_in_env_and_ends_machine_final(env_id, seed, record_property):
    env = wrapped(env_id)
    _, info = env.reset(seed=seed)
    actions = solve(env)
    total = env_total = rm_total = 0.0
    visited = [env.tables.states[env.tables.initial]]
    final_before = []  # info["larm_final"] before each step
    for action in actions:
        final_before.append(info["larm_final"])
        _, reward, terminated, truncated, info = env.step(action)
        total, env_total, rm_total = (total + reward, env_total + info["reward_env"],
                                      rm_total + info["reward_rm"])
        if info["larm_state"] != visited[-1]:
            visited.append(info["larm_state"])
            if info["larm_final"]:
                assert FINAL_ORACLE[TASKS[env_id]](env.unwrapped), "final state entered early"
        assert not truncated
    assert terminated and info["success"], "the env's own success"
    assert info["larm_final"], f"the machine ends in {info['larm_state']}, not a final state"
    assert not final_before[-1], "the machine was final on the step before the env's success"
    # The reference machines number their states in task order: a solution only moves forward.
    order = [env.tables.states.index(u) for u in visited]
    assert order == sorted(order), f"the machine went back: {' -> '.join(visited)}"
    assert total == pytest.approx(env_total + rm_total), "the wrapped reward is R_env + R_RM"
    assert env_total > 0 and rm_total > 0
    record_property("reward", {"env": env_total, "rm": rm_total, "total": total,
                               "steps": len(actions)})
    print(f"{env_id} seed {seed}: {len(actions)} steps, R_env {env_total:.3f} + R_RM "
          f"{rm_total:.3f} = {total:.3f}")


@pytest.mark.parametrize("env_id", IDS)
def test_random_short_episodes_never_reach_the_final_state(env_id):
    env = wrapped(env_id)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        for _ in range(15):
            *_, terminated, truncated, info = env.step(int(rng.integers(0, 6)))
            assert not info["larm_final"], f"seed {seed}: final after random play"
            if terminated or truncated:
                break


@pytest.mark.parametrize("env_id", ["MiniGrid-DoorKey-8x8-v0", "BabyAI-UnlockToUnlock-v0",
                                    "MiniGrid-KeyCorridorS3R3-v0"])
def test_fixed_layout_resets_to_the_same_grid_whatever_the_seed(env_id):
    def layout(env, seed):
        env.reset(seed=seed)
        u = env.unwrapped
        return u.grid.encode().tobytes(), tuple(u.agent_pos), u.agent_dir

    fixed = make_minigrid(env_id, layout_seed=7)
    assert isinstance(fixed, FixedLayout) and fixed.layout_seed == 7
    assert layout(fixed, 0) == layout(fixed, 1) == layout(fixed, None)
    free = make_minigrid(env_id)
    assert layout(free, 0) != layout(free, 1), "without the wrapper seeds give other layouts"
    assert layout(fixed, 123) == layout(free, 7)


@pytest.mark.parametrize("env_id", ["MiniGrid-NoSuchTask-v0", "CartPole-v1", "doorkey"])
def test_make_minigrid_rejects_unknown_ids_naming_them(env_id):
    with pytest.raises(ValueError, match=env_id):
        make_minigrid(env_id)


def test_solver_raises_when_no_plan_fits_the_depth_and_leaves_env_unchanged():
    env = make_minigrid("MiniGrid-DoorKey-8x8-v0")
    env.reset(seed=0)
    before = env.unwrapped.grid.encode().tobytes(), tuple(env.unwrapped.agent_pos)
    with pytest.raises(NoSolutionError, match="2 macros"):
        solve(env, max_depth=2)  # key, door, goal: three macros
    assert len(solve(env, max_depth=3)) > 0
    assert (env.unwrapped.grid.encode().tobytes(), tuple(env.unwrapped.agent_pos)) == before
    assert env.unwrapped.step_count == 0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_solver_solves_seeds_0_to_4_within_seconds(env_id):
    import time

    env = make_minigrid(env_id)
    for seed in range(5):
        env.reset(seed=seed)
        start = time.perf_counter()
        actions = solve(env)
        assert time.perf_counter() - start < 10
        for action in actions:
            _, reward, terminated, truncated, _ = env.step(action)
        assert terminated and reward > 0 and not truncated


def test_api_text_names_what_labeling_functions_may_read():
    for name in ("grid.get(x, y)", "agent_pos", "agent_dir", "front_pos", "carrying", "width",
                 "height", ".is_open", ".is_locked", ".type", ".color", '"door"', '"key"',
                 '"goal"', '"ball"', '"box"'):
        assert name in MINIGRID_API, name
