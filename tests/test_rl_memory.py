"""The recurrent encoder (``--hp memory=N``): the GRU state is zeroed exactly where an episode
starts, the learner's sequence minibatches replay what sampling computed, and a trained
recurrent policy acts after export and loading as it did in training."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from harness.rl.encoders import (MEMORY_IN, MEMORY_RESET, EncoderError, ProductEncoderConfig,
                                 initial_memory, recurrent_step)


def _encoder(memory: int = 8):
    space = gym.spaces.Dict({"obs": gym.spaces.Box(0, 16, (6, 5, 2), np.uint8),
                             "larm": gym.spaces.Box(-1, 1, (4,), np.float32)})
    torch.manual_seed(0)
    return ProductEncoderConfig.for_space(space, latent_dim=16, memory=memory).build()


def test_unroll_starts_an_episode_s_state_at_zero_and_carries_it_otherwise():
    enc = _encoder()
    steps, b, k = 6, 3, 3
    x = torch.randn(steps * b, 16)
    h0 = torch.randn(b, 8)
    reset = torch.zeros(steps, b)
    reset[k, 1] = 1  # column 1 starts a new episode at row k
    out, last = enc.unroll(x, h0, reset.reshape(-1))
    out = out.reshape(steps, b, 8)
    # column 1 from row k on: as if unrolled alone from a zero state
    alone, _ = enc.unroll(x.reshape(steps, b, 16)[k:, 1], torch.zeros(1, 8),
                          torch.zeros(steps - k))
    torch.testing.assert_close(out[k:, 1], alone)
    assert torch.equal(last, out[-1])
    # without the reset, the old state leaks into the new episode
    carried, _ = enc.unroll(x, h0, torch.zeros(steps * b))
    assert not torch.allclose(carried.reshape(steps, b, 8)[k, 1], out[k, 1])
    # and the other columns are untouched by column 1's reset
    torch.testing.assert_close(carried.reshape(steps, b, 8)[:, [0, 2]], out[:, [0, 2]])


def test_a_recurrent_encoder_without_its_states_is_a_clear_error():
    enc = _encoder()
    obs = {"obs": torch.zeros(2, 6, 5, 2, dtype=torch.uint8), "larm": torch.zeros(2, 4)}
    with pytest.raises(EncoderError, match="memory_in"):
        enc({Columns.OBS: obs})


def _algo(tmp_path, **overrides):
    from harness.rl.train import TrainConfig, build_algorithm

    cfg = TrainConfig(taskset="xland-trivial-3", algo="ppo", steps=10**6, seed=0,
                      out=str(tmp_path), checkpoint_every=10**6,
                      overrides={"num_envs": 48, "rollout_steps": 64, "num_minibatches": 4,
                                 "memory": 16, **overrides})
    return cfg, build_algorithm(cfg)[0]


@pytest.mark.parametrize("shared", [  # CI keeps the shared-encoder case
    pytest.param(False, marks=pytest.mark.slow), True])
def test_the_learner_replays_the_states_sampling_saw(local_ray, tmp_path, shared):
    """Two real rollouts on XLand; the second starts from carried states and has episode
    starts inside. Its rows, fed to the module as one of the learner's minibatches (whole
    sub-env columns, time-major, the states before the rollout), give the logits and values
    sampling recorded."""
    from harness.rl.lean_ppo import LeanPPO

    # the shared arm also narrows the fused features the GRU reads (--hp latent)
    cfg, algo = _algo(tmp_path, share_encoder=shared, **({"latent": 24} if shared else {}))
    try:
        assert isinstance(algo, LeanPPO) and algo._lean and algo._memory == 16
        encoders = [m for m in algo.module.modules() if hasattr(m, "gru")]
        assert {m.gru.input_size for m in encoders} == {24 if shared else 256}
        assert ("-latent24/" in cfg.run_dir) is shared  # another width is another run
        assert set(algo._state) == ({"actor"} if shared else {"actor", "critic"})
        first = algo._rollout(64)
        assert first["reset"][0].all()  # env.reset: every sub-env starts an episode
        roll = algo._rollout(64)
        valid, reset = roll["valid"], roll["reset"]
        # an episode starts on the row after a reset row (NEXT_STEP autoreset), and only there
        np.testing.assert_array_equal(reset[1:], ~valid[:-1])
        np.testing.assert_array_equal(reset[0], ~first["valid"][-1])
        assert reset[1:].any(), "no episode ended in the rollout: the test checks nothing"
        assert any(v.abs().sum() > 0 for v in roll["memory_in"].values())
        cols = np.array([5, 0, 3])
        steps, n = roll["actions"].shape
        rows = (np.arange(steps)[:, None] * n + cols[None]).reshape(-1)
        flat = lambda a: torch.from_numpy(np.ascontiguousarray(  # noqa: E731
            a.reshape(-1, *a.shape[2:])[rows]))
        batch = {Columns.OBS: {k: flat(v) for k, v in roll["obs"].items()},
                 MEMORY_IN: {k: v[torch.from_numpy(cols)] for k, v in roll["memory_in"].items()},
                 MEMORY_RESET: flat(reset)}
        module = algo.module
        with torch.no_grad():
            out = module.forward_train(batch)
            values = module.compute_values(batch)
        np.testing.assert_allclose(out[Columns.ACTION_DIST_INPUTS].numpy(),
                                   flat(roll["logits"]).numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(values.numpy(), flat(roll["values"]).numpy(),
                                   rtol=1e-4, atol=1e-5)
        result = algo.train()  # the real sequence minibatches, masked loss and all
        stats = result["learners"]["default_policy"]
        assert np.isfinite(stats["policy_loss"]) and np.isfinite(stats["vf_loss"]), stats
    finally:
        algo.stop()


def test_a_trained_recurrent_policy_acts_after_loading_as_in_training(local_ray, tmp_path):
    """After a real training step, the exported policy, loaded as harness evaluate loads it,
    steps its own state: over a sequence of observations with an episode start inside, its
    logits match the training module's one-step forward."""
    from harness.rl.policy import PolicySpec, export_policy, load_policy

    cfg, algo = _algo(tmp_path)
    try:
        algo.train()
        module, env = algo.module, algo._env
        folder = export_policy(module, PolicySpec(algo="ppo", preset="ppo-xland",
                                                  overrides=cfg.overrides,
                                                  taskset=cfg.taskset), str(tmp_path / "pol"))
        pol = load_policy(folder, env.single_observation_space, env.single_action_space)
        assert pol.memory == 16
        obs, _ = env.reset(seed=3)
        state = initial_memory(module, env.num_envs)
        rng = np.random.default_rng(0)
        for t in range(6):
            if t == 3:
                pol.reset()  # a new episode for every row
            torch_obs = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in obs.items()}
            with torch.no_grad():
                want, _, state = recurrent_step(module, torch_obs, state,
                                                torch.full((env.num_envs,), float(t in (0, 3))))
                pol.act(obs, rng)
                got = pol.module.pi(pol._state["actor"])
            torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
            obs, *_ = env.step(rng.integers(0, env.single_action_space.n, env.num_envs))
    finally:
        algo.stop()


# CI keeps memory's training and evaluation in-process (the tests above and below)
@pytest.mark.slow
def test_harness_train_with_memory_records_it_and_evaluate_runs_it(local_ray, tmp_path):
    from harness.eval.rollout import evaluate
    from harness.rl.policy import read_spec
    from harness.rl.train import train

    cfg, algo = _algo(tmp_path / "probe")
    algo.stop()
    run = train(cfg.__class__(**{**cfg.__dict__, "steps": 1024, "out": str(tmp_path)}),
                progress=False)
    assert read_spec(run["policy"]).overrides["memory"] == 16
    # another architecture is another run: it never resumes a feed-forward one
    assert "/ppo-gru16/full/" in run["run_dir"]
    result = evaluate(run["policy"], split="train", seeds=(0,), episodes=4, progress=False)
    success = result.matrix("success")
    assert success.size == 3 and np.all((success >= 0) & (success <= 1))


def test_minigrid_ppo_with_memory_trains_and_evaluates_episode_by_episode(local_ray, tmp_path):
    """MiniGrid steps one env at a time in evaluation: the policy forgets between episodes
    (``Policy.reset``), and every episode is recorded."""
    from harness.eval.rollout import evaluate
    from harness.rl.train import TrainConfig, train

    run = train(TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo="ppo",
                            steps=256, out=str(tmp_path), checkpoint_every=10**6,
                            overrides={"num_envs": 2, "rollout_steps": 64, "memory": 8}),
                progress=False)
    result = evaluate(run["policy"], split="train", seeds=(0,), episodes=3,
                      tasks=["doorkey-5x5"], max_steps=30, progress=False)
    (task,) = result.results
    assert len(task.length) == 3 and all(0 < n <= 30 for n in task.length)
