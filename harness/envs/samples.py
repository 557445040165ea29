"""Sample inputs for probing labeling functions, taken from real environments."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np

from harness.larm.labeling import MINIGRID, SandboxPolicy


class UnsupportedEnvError(ValueError):
    pass


def policy_for(env_id: str) -> SandboxPolicy:
    if env_id.startswith(("MiniGrid-", "BabyAI-")):
        return MINIGRID
    raise UnsupportedEnvError(f"--env {env_id}: labeling probes support MiniGrid-* and BabyAI-* "
                              "ids so far (XLand-MiniGrid and Meta-World come with their task "
                              "sets)")


def label_samples(env_id: str, n: int = 16, seed: int = 0) -> list[tuple]:
    """``n`` argument tuples for the labeling functions of ``env_id``: snapshots of the unwrapped
    env along random episodes (fresh resets included), as the hot path would see them."""
    policy_for(env_id)
    import minigrid  # noqa: F401 - registers the MiniGrid and BabyAI ids

    try:
        env = gym.make(env_id)
    except gym.error.Error as e:
        raise UnsupportedEnvError(f"--env {env_id}: {e}") from None
    rng = np.random.default_rng(seed)
    samples: list[tuple] = []
    env.reset(seed=seed)
    while len(samples) < n:
        # Copy through pickle: the probe child receives the same bytes.
        samples.append((pickle.loads(pickle.dumps(env.unwrapped)),))
        for _ in range(int(rng.integers(1, 8))):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            if terminated or truncated:
                env.reset(seed=int(rng.integers(2**31)))
                break
    env.close()
    return samples
