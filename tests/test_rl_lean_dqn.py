"""The lean DQN / Rainbow training step: its replay (n-step returns across episode chunks,
prioritized sampling), and real short runs through RLlib's env runner, module and learner."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

from harness.rl.lean_dqn import LeanDQNTorchLearner
from harness.rl.lean_replay import SumTree, TransitionReplay
from harness.rl.tensors import to_torch
from harness.rl.train import TrainConfig, build_algorithm

SPACE = gym.spaces.Dict(obs=gym.spaces.Box(0, 255, (2,), np.uint8),
                        larm=gym.spaces.Box(-1, 1, (3,), np.float32))
Z = [np.eye(3, dtype=np.float32)[i] for i in range(3)]


def _obs(t: int, u: int = 0) -> dict:
    return {"obs": np.array([t, t], np.uint8), "larm": Z[u]}


def _episode(rewards, terminated=False, truncated=False, start=0):
    obs = [_obs(start + t, min(t, 2)) for t in range(len(rewards) + 1)]
    return SingleAgentEpisode(observations=obs, actions=list(range(len(rewards))),
                              rewards=list(rewards), terminated=terminated,
                              truncated=truncated, len_lookback_buffer=0)


def _rows(replay: TransitionReplay):
    n = len(replay)
    return [(int(replay.obs[i][0]), int(replay.next_obs[i][0]), round(float(replay.rewards[i]), 6),
             int(replay.steps[i]), bool(replay.terminated[i])) for i in range(n)]


def test_n_step_returns_across_chunks_and_at_the_end():
    replay = TransitionReplay(SPACE, 100, n_step=3, gamma=0.5)
    episode = _episode([1.0, 0.0])  # an episode cut after 2 steps by the env runner ...
    chunk = episode.cut()
    episode.to_numpy()
    assert replay.add_episodes([episode]) == 2 and len(replay) == 0  # 2 < n rewards known
    chunk.add_env_step(_obs(3, 2), 2, 4.0, terminated=True)  # ... continued, then terminated
    chunk.to_numpy()
    assert replay.add_episodes([chunk]) == 1
    # (obs t, next obs, n-step return, n, terminated): 1 + .5*0 + .25*4, then the tail.
    assert _rows(replay) == [(0, 3, 2.0, 3, True), (1, 3, 2.0, 2, True), (2, 3, 4.0, 1, True)]
    assert not replay._pending  # nothing left over once the episode ended


def test_a_truncated_episode_is_bootstrapped_and_z_u_is_stored_once():
    replay = TransitionReplay(SPACE, 100, n_step=1, gamma=0.9)
    episode = _episode([0.0, 0.0, 1.0], truncated=True)
    episode.to_numpy()
    replay.add_episodes([episode])
    assert [r[4] for r in _rows(replay)] == [False, False, False]
    assert len(replay.larm_table) == 3 and replay.larm[:3].tolist() == [0, 1, 2]
    _, batch = replay.sample(8)
    assert batch[Columns.OBS]["larm"].shape == (8, 3)
    # every sampled z_u is the one stored with its observation
    for o, z in zip(batch[Columns.OBS]["obs"][:, 0], batch[Columns.OBS]["larm"]):
        assert np.array_equal(z, Z[min(int(o), 2)])


def test_the_ring_overwrites_the_oldest():
    replay = TransitionReplay(SPACE, 4, n_step=1)
    episode = _episode([0.0] * 6, terminated=True)
    episode.to_numpy()
    replay.add_episodes([episode])
    assert len(replay) == 4 and sorted(int(o[0]) for o in replay.obs) == [2, 3, 4, 5]


def test_sum_tree_samples_in_proportion_to_priority():
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 0.0, 3.0, 0.0, 4.0]))
    assert math.isclose(tree.total, 8.0)
    rng = np.random.default_rng(0)
    counts = np.bincount(np.concatenate([tree.sample(64, rng) for _ in range(200)]),
                         minlength=5) / (64 * 200)
    assert counts[1] == counts[3] == 0
    assert np.allclose(counts[[0, 2, 4]], [1 / 8, 3 / 8, 4 / 8], atol=0.02)
    tree.update(np.array([4, 4]), np.array([0.0, 0.0]))  # a repeated index is fine
    assert math.isclose(tree.total, 4.0)


def test_prioritized_weights_and_priority_updates():
    replay = TransitionReplay(SPACE, 16, n_step=1, alpha=1.0)
    episode = _episode([0.0] * 4, terminated=True)
    episode.to_numpy()
    replay.add_episodes([episode])
    index, batch = replay.sample(4, beta=1.0)
    assert np.allclose(batch["weights"], 1.0)  # equal priorities: equal weights
    replay.update_priorities(np.array([0]), np.array([9.0]))
    assert replay.max_priority == pytest.approx(9.0 + 1e-6)
    index, batch = replay.sample(400, beta=1.0)
    assert (index == 0).mean() > 0.5  # 9 of 12 units of priority
    assert batch["weights"][index == 0].max() < batch["weights"][index != 0].min()


def _dqn(tmp_path, algo="dqn", runners=0, hook=None, **overrides):
    cfg = TrainConfig(taskset="minigrid-doorkey", tasks=["doorkey-5x5"], algo=algo, steps=10**6,
                      num_env_runners=runners, num_envs_per_env_runner=4, out=str(tmp_path),
                      overrides={"learning_starts": 200, **overrides})
    return build_algorithm(cfg, config_hook=hook)[0]


def test_lean_dqn_updates_the_learners_own_module_at_the_papers_replay_ratio(local_ray, tmp_path):
    algo = _dqn(tmp_path)
    try:
        learner = algo.learner_group._learner
        module = learner.module[DEFAULT_MODULE_ID]
        assert isinstance(learner, LeanDQNTorchLearner)
        assert algo.env_runner.module is module  # acting needs no weight copy
        before = {k: v.clone() for k, v in module.state_dict().items()}
        for _ in range(3):
            result = algo.train()
        sampled = result["env_runners"]["num_env_steps_sampled_lifetime"]
        trained = result["learners"]["num_env_steps_trained_lifetime"]
        # The paper's ratio: 8 replayed transitions per sampled one once learning started.
        assert trained == pytest.approx(8 * (sampled - 200), rel=0.05, abs=64)
        changed = [k for k, v in module.state_dict().items() if not torch.equal(v, before[k])]
        assert any(k.startswith("encoder.") for k in changed)
        assert math.isfinite(result["learners"][DEFAULT_MODULE_ID]["qf_loss"])
    finally:
        algo.stop()


@pytest.mark.parametrize("algo,overrides", [("rainbow", {}), ("dqn", {"double_q": False}),
                                           ("dqn", {"double_q": True})])
def test_the_lean_loss_is_rllibs_loss(local_ray, tmp_path, algo, overrides):
    """The lean learner's loss (scatter-add projection, fewer statistics) gives RLlib's
    number, TD errors and gradients on real replayed batches, for the distributional head
    (51 atoms, rewards and terminations that put targets on and off the support's edges)
    and the expected-value one; and logs what the step and the curve read."""
    from ray.rllib.algorithms.dqn.torch.dqn_torch_learner import DQNTorchLearner

    from harness.rl.lean_replay import TD_ERROR_KEY

    algo_ = _dqn(tmp_path, algo=algo, **overrides)  # Rainbow's table: double Q
    try:
        algo_.train()
        learner = algo_.learner_group._learner
        module = learner.module[DEFAULT_MODULE_ID]
        config = learner.config.get_config_for_module(DEFAULT_MODULE_ID)
        _, batch = algo_.replay.sample(64, 0.4)
        batch[Columns.REWARDS][:8] = [-30.0, 30.0, 0.0, 1.0, -1.0, 9.99, -10.0, 10.0]
        batch[Columns.TERMINATEDS][8:16] = 1.0
        batch = to_torch(batch, "cpu")
        losses, grads, tds = [], [], []
        for loss_of in (DQNTorchLearner.compute_loss_for_module,
                        LeanDQNTorchLearner.compute_loss_for_module):
            module.zero_grad(set_to_none=True)
            fwd = module.forward_train(batch)
            loss = loss_of(learner, module_id=DEFAULT_MODULE_ID, config=config, batch=batch,
                           fwd_out=fwd)
            loss.backward()
            losses.append(float(loss.detach()))
            grads.append(torch.cat([p.grad.flatten() for p in module.parameters()
                                    if p.grad is not None]))
            tds.append(learner.metrics.peek((DEFAULT_MODULE_ID, TD_ERROR_KEY),
                                            compile=False)[-1])
            assert math.isfinite(float(learner.metrics.peek((DEFAULT_MODULE_ID, "qf_mean"))))
            learner.metrics.reduce()
        assert losses[1] == pytest.approx(losses[0], rel=1e-5)
        assert torch.allclose(torch.as_tensor(tds[1]), torch.as_tensor(tds[0]), atol=1e-5)
        assert torch.allclose(grads[1], grads[0], atol=1e-6, rtol=1e-4)
    finally:
        algo_.stop()


def test_an_update_with_non_finite_gradients_is_skipped(local_ray, tmp_path):
    algo = _dqn(tmp_path)
    try:
        algo.train()
        learner = algo.learner_group._learner
        module = learner.module[DEFAULT_MODULE_ID]
        _, batch = algo.replay.sample(32)
        batch[Columns.REWARDS][:] = np.nan  # a real NaN loss, hence NaN gradients
        before = {k: v.clone() for k, v in module.state_dict().items()}
        learner._update({DEFAULT_MODULE_ID: to_torch(batch, "cpu")})
        assert all(torch.equal(v, before[k]) for k, v in module.state_dict().items())
        _, batch = algo.replay.sample(32)
        learner._update({DEFAULT_MODULE_ID: to_torch(batch, "cpu")})
        assert any(not torch.equal(v, before[k]) for k, v in module.state_dict().items())
    finally:
        algo.stop()


def test_rainbow_with_a_remote_runner_updates_priorities(local_ray, tmp_path):
    algo = _dqn(tmp_path, algo="rainbow", runners=1)
    try:
        for _ in range(2):
            result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 1000
        replay = algo.replay
        assert replay.n_step == 3 and replay.tree is not None
        leaves = replay.tree.tree[replay.tree.size:replay.tree.size + len(replay)]
        assert len(np.unique(leaves)) > 1  # TD errors reached the tree
        # The remote runner acts with the learner's weights (synced each training step).
        remote = algo.env_runner_group.foreach_env_runner(
            lambda r: r.module.get_state(inference_only=True), local_env_runner=False)[0]
        learner = algo.learner_group._learner.module[DEFAULT_MODULE_ID]
        key = next(k for k in remote if k.startswith("encoder."))
        assert remote[key].shape == tuple(learner.state_dict()[key].shape)
    finally:
        algo.stop()


def test_lean_dqn_resumes_acting_with_the_restored_weights(local_ray, tmp_path):
    algo = _dqn(tmp_path)
    try:
        algo.train()
        path = algo.save_to_path(str(tmp_path / "ckpt"))
        saved = {k: v.clone() for k, v in algo.env_runner.module.state_dict().items()}
    finally:
        algo.stop()
    again = _dqn(tmp_path)
    try:
        again.restore_from_path(path)
        module = again.learner_group._learner.module[DEFAULT_MODULE_ID]
        assert again.env_runner.module is module
        assert all(torch.equal(v, saved[k]) for k, v in module.state_dict().items())
        before = again.metrics.peek(("env_runners", "num_env_steps_sampled_lifetime"))
        assert again.train()["env_runners"]["num_env_steps_sampled_lifetime"] > before
    finally:
        again.stop()


def test_with_a_remote_learner_rllibs_own_step_runs(local_ray, tmp_path):
    algo = _dqn(tmp_path, hook=lambda c: c.learners(num_learners=1))
    try:
        assert algo._lean is False
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 1000
        assert result["learners"][DEFAULT_MODULE_ID]["qf_loss"] >= 0
    finally:
        algo.stop()


#: A short budget for the tiny XLand task: learning from 2,000 steps, a faster learning rate
#: and target update than the tables' 5M-step runs, epsilon down to its end over 30% of the run.
SHORT_RUN = {"learning_starts": 2000, "lr": 1e-3, "target_update_freq": 500,
             "exploration_fraction": 0.3, "buffer_size": 100_000}


#: Plain DQN's short run adds double Q, Mnih et al.'s evaluation epsilon of 0.05 as its final
#: one, and three-step targets. With one-step targets its 30k-step run evaluated 0.40, 0.40,
#: 0.21, 0.08 and 0.33 over seeds and Adam's steps (against 0.04 untrained). The task's one
#: reward is met only a few times in the first 9k steps of exploration, and a one-step target
#: carries it back one step per target sync, so the outcome hung on how early it was met. With
#: three steps, seeds 0 and 1 evaluated 0.60 and 0.54 at 20k steps, and seeds 0, 1 and 2
#: 0.58, 0.71 and 0.70 at 30k (0.03-0.05 untrained).
DQN_SHORT_RUN = {**SHORT_RUN, "epsilon_end": 0.05, "double_q": True, "n_step": 3}


@pytest.mark.parametrize("algo, overrides, steps", [("rainbow", SHORT_RUN, 20_000),
                                                    ("dqn", DQN_SHORT_RUN, 20_000)])
def test_a_short_q_learning_run_learns_a_tiny_xland_task(local_ray, tmp_path, algo, overrides,
                                                         steps):
    """The short real Q-learning runs CI keeps, on xland-trivial-3 (pick up one of three
    objects) with the lean step, in one process, for 20k env steps.
    Each trained policy, rolled out as ``harness evaluate`` does (at the epsilon its training
    ended at), solves it far more often than the same module untrained (Rainbow 0.62 against
    0.10 at 20k steps, 0.68 at 30k, when this was written; DQN's figures are above)."""
    from harness.eval.rollout import evaluate
    from harness.rl.policy import PolicySpec, export_policy
    from harness.rl.train import train, trained_module

    cfg = TrainConfig(taskset="xland-trivial-3", algo=algo, variant="full", steps=steps,
                      seed=0, out=str(tmp_path), checkpoint_every=10**6, overrides=overrides)
    untrained, _ = build_algorithm(cfg)
    assert untrained._lean and untrained._shared  # the lean step, acting with the learner's
    folder = export_policy(trained_module(untrained),
                           PolicySpec(algo=algo, preset=algo, taskset="xland-trivial-3",
                                      overrides=overrides),
                           str(tmp_path / "untrained"))
    untrained.stop()
    trained = train(cfg, progress=False)["policy"]
    success = {name: evaluate(path, split="train", seeds=(0,), episodes=32,
                              progress=False).matrix("success").mean()
               for name, path in (("untrained", folder), ("trained", trained))}
    assert success["trained"] >= success["untrained"] + 0.3, success
