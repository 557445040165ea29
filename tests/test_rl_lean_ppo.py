"""The lean PPO step: GAE over NEXT_STEP-autoreset rollouts against a brute-force sum per
episode, and a real short PPO run on an XLand task that must learn it."""

from __future__ import annotations

import numpy as np
import pytest

from harness.rl.lean_ppo import gae


def _brute_force(rewards, values, last_values, terminated, ended, gamma, lam):
    """A_t = sum_k (gamma lam)^k delta_{t+k} within the episode, written out term by term.
    V(obs_{t+1}) is the next row's value (the next row after an end holds the episode's last
    observation, NEXT_STEP autoreset), or ``last_values`` after the last row."""
    steps, n = rewards.shape
    out = np.full((steps, n), np.nan)
    for b in range(n):
        v_next = lambda t: values[t + 1, b] if t + 1 < steps else last_values[b]  # noqa: E731
        for t in range(steps):
            if t > 0 and ended[t - 1, b]:
                continue  # a reset row, not a transition
            total, k = 0.0, 0
            while True:
                s = t + k
                delta = rewards[s, b] + gamma * v_next(s) * (1 - terminated[s, b]) - values[s, b]
                total += (gamma * lam) ** k * delta
                if ended[s, b] or s + 1 == steps:
                    break
                k += 1
            out[t, b] = total
    return out


@pytest.mark.parametrize("seed", range(5))
def test_gae_equals_the_per_episode_sum_on_random_autoreset_rollouts(seed):
    rng = np.random.default_rng(seed)
    steps, n = 12, 5
    ended = rng.random((steps, n)) < 0.25
    for t in range(1, steps):  # a reset row never ends an episode itself
        ended[t] &= ~ended[t - 1]
    terminated = ended & (rng.random((steps, n)) < 0.5)  # the rest truncated
    rewards = rng.normal(size=(steps, n)).astype(np.float32)
    values = rng.normal(size=(steps, n)).astype(np.float32)
    last = rng.normal(size=n).astype(np.float32)
    got = gae(rewards, values, last, terminated.astype(np.float32), ended.astype(np.float32),
              0.9, 0.8)
    want = _brute_force(rewards, values, last, terminated, ended, 0.9, 0.8)
    valid = ~np.isnan(want)
    assert valid.sum() > steps * n // 2
    np.testing.assert_allclose(got[valid], want[valid], rtol=1e-5, atol=1e-5)


def test_a_truncated_episode_bootstraps_from_its_last_observation_and_a_terminated_does_not():
    # One env, episode ends at t=0; row 1 holds that episode's last observation (value 10).
    rewards = np.array([[1.0], [0.0]], np.float32)
    values = np.array([[0.0], [10.0]], np.float32)
    ended = np.array([[1.0], [0.0]], np.float32)
    truncated = gae(rewards, values, np.zeros(1, np.float32), np.zeros_like(ended), ended,
                    0.5, 1.0)
    terminated = gae(rewards, values, np.zeros(1, np.float32), ended, ended, 0.5, 1.0)
    assert truncated[0, 0] == pytest.approx(1.0 + 0.5 * 10.0)
    assert terminated[0, 0] == pytest.approx(1.0)


# 2.5 min under CI's load; CI keeps PPO learning DoorKey (test_rl_train) and Rainbow on XLand
@pytest.mark.slow
def test_lean_ppo_learns_an_xland_task_within_a_fixed_budget(local_ray, tmp_path):
    """The short real XLand learning run CI keeps: xland-trivial-3 (pick up one of three
    objects) with the ppo-xland preset (1,024 envs, 2 epochs as the ``small`` budget) for a
    fixed budget; the trained policy, rolled out as ``harness evaluate`` does, solves it far
    more often than the same module untrained."""
    from harness.eval.rollout import evaluate
    from harness.rl.lean_ppo import LeanPPO
    from harness.rl.policy import PolicySpec, export_policy
    from harness.rl.train import TrainConfig, build_algorithm, train, trained_module

    cfg = TrainConfig(taskset="xland-trivial-3", algo="ppo", variant="full", steps=STEPS,
                      seed=0, out=str(tmp_path), checkpoint_every=10**6,
                      overrides={"num_envs": 1024, "update_epochs": 2})
    algo, _ = build_algorithm(cfg)
    assert isinstance(algo, LeanPPO) and algo._lean  # the lean step, not RLlib's fallback
    untrained = export_policy(trained_module(algo),
                              PolicySpec(algo="ppo", preset="ppo-xland",
                                         taskset="xland-trivial-3"),
                              str(tmp_path / "untrained"))
    algo.stop()
    run = train(cfg, progress=False)
    trained = run["policy"]
    # the curves count episodes as RLlib's own step does (learning_check's steps-to reads it)
    episodes = [m["episodes"] for m in run["curve"]]
    assert episodes[-1] > episodes[0] >= 0 and episodes == sorted(episodes)
    success = {name: evaluate(folder, split="train", seeds=(0,), episodes=32,
                              progress=False).matrix("success").mean()
               for name, folder in (("untrained", untrained), ("trained", trained))}
    # A random policy picks an object up now and then (about a third of episodes here).
    assert success["trained"] >= 0.75 and success["trained"] >= success["untrained"] + 0.3, \
        success


STEPS = 1024 * 16 * 12  # 197k env steps, 12 iterations: 0.96 against the untrained 0.33 (10
# iterations gave 0.91; 256 envs, 1 epoch needed 328k steps for 0.83, 137 s against 103 s)


def test_minigrid_ppo_takes_the_lean_step_on_rllib_s_sync_vector_env(local_ray, tmp_path):
    from harness.rl.lean_ppo import LeanPPO
    from harness.rl.train import TrainConfig, build_algorithm

    import torch

    from harness.cluster import usable_cores

    algo, _ = build_algorithm(TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"],
                                          algo="ppo", steps=256, out=str(tmp_path),
                                          overrides={"num_envs": 2, "rollout_steps": 64,
                                                     "torch_threads": 2}))
    # torch's threads as each part runs: sampling on the preset's one, updates on two
    seen = {"sample": set(), "update": set()}
    policy, update = algo._policy, algo._learner._update

    def spy(part, fn):
        def call(*a, **k):
            seen[part].add(torch.get_num_threads())
            return fn(*a, **k)
        return call

    algo._policy, algo._learner._update = spy("sample", policy), spy("update", update)
    try:
        assert isinstance(algo, LeanPPO) and algo._lean
        assert algo._env.num_envs == 2
        before = torch.get_num_threads()
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] == 128
        assert algo.timings["learn"] > 0 and algo.timings["env"] > 0
        assert seen == {"sample": {1}, "update": {min(2, len(usable_cores()))}}
        assert torch.get_num_threads() == before  # given back after the step
    finally:
        algo.stop()
