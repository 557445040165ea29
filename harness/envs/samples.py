"""Sample inputs for probing labeling functions, taken from real environments.

Env ids: any ``MiniGrid-*`` / ``BabyAI-*`` id (functions take the unwrapped env), and
``Meta-World/<task>-v3`` (functions take ``(obs, info)``, info from a real step). Which id is
which family's is the family's to say (:func:`harness.families.label_samples`).
"""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np

from harness.envs import UnsupportedEnvError


def random_walk(env, n: int, seed: int, snapshot, max_gap: int = 8,
                include_reset: bool = True) -> list[tuple]:
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    samples = [pickle.loads(pickle.dumps(snapshot(env, obs, info)))] if include_reset else []
    while len(samples) < n:
        for _ in range(int(rng.integers(1, max_gap))):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                obs, info = env.reset(seed=int(rng.integers(2**31)))
                break
        # Copy through pickle: the probe child receives the same bytes.
        samples.append(pickle.loads(pickle.dumps(snapshot(env, obs, info))))
    env.close()
    return samples


def minigrid_samples(env_id: str, n: int, seed: int) -> list[tuple]:
    from harness.envs.minigrid import register_ids

    register_ids()
    try:
        env = gym.make(env_id, disable_env_checker=True)
    except gym.error.Error as e:
        raise UnsupportedEnvError(f"--env {env_id}: {e}") from None
    return minigrid_walk(env, n, seed)


def minigrid_walk(env, n: int, seed: int) -> list[tuple]:
    """``n`` labeling inputs: a random walk and, for up to a quarter of them, states it rarely
    reaches; a grid with fewer such states gets more of the walk, so ``n`` are always given."""
    walk = random_walk(env, n, seed, lambda env, obs, info: (env.unwrapped,))
    variants = _minigrid_variants(walk, n // 4)
    return walk[:n - len(variants)] + variants


def _minigrid_variants(walk: list[tuple], n: int) -> list[tuple]:
    """States a random walk rarely reaches, so that predicates' True branches run too: the
    agent carrying each pickable object of the grid (these first), then each door open, then
    the agent standing on each floor tile."""
    base = walk[0][0]
    cells = [(i, j) for j in range(base.grid.height) for i in range(base.grid.width)
             if base.grid.get(i, j) is not None]
    pickable = [c for c in cells if base.grid.get(*c).can_pickup()]
    doors = [c for c in cells if base.grid.get(*c).type == "door"]
    floors = [c for c in cells if base.grid.get(*c).type == "floor"]
    variants: list[tuple] = []
    for i, j in (pickable + doors + floors)[:n]:
        env = pickle.loads(pickle.dumps(base))
        obj = env.grid.get(i, j)
        if obj.type == "floor":
            env.agent_pos = (i, j)
        elif obj.can_pickup():
            env.grid.set(i, j, None)
            env.carrying = obj
        else:
            obj.is_locked, obj.is_open = False, True
        variants.append((env,))
    return variants


def metaworld_samples(task: str, n: int, seed: int) -> list[tuple]:
    import metaworld  # noqa: F401 - registers the Meta-World ids

    try:
        env = gym.make("Meta-World/MT1", env_name=task, seed=seed, disable_env_checker=True)
    except (gym.error.Error, ValueError, KeyError) as e:
        raise UnsupportedEnvError(f"--env Meta-World/{task}: {e}") from None
    return metaworld_walk(env, n, seed)


def metaworld_walk(env, n: int, seed: int) -> list[tuple]:
    # Step infos carry success, near_object, grasp_success, obj_to_target, ...; reset's is empty.
    return random_walk(env, n, seed, lambda env, obs, info: (obs, dict(info)), max_gap=20,
                        include_reset=False)
