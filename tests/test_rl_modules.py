"""The product encoder inside RLlib's default DQN (dueling, distributional) and PPO modules,
on the observation spaces of real product envs, and one real PPO update across two tasks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.algorithms.dqn.torch.default_dqn_torch_rl_module import DefaultDQNTorchRLModule
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from harness.rl.catalogs import ProductDQNCatalog, ProductPPOCatalog
from harness.rl.encoders import ProductEncoderConfig, obs_kind
from harness.rl.envs import MultiTaskEnv, TableEmbedder, product_env
from tasksets.registry import load_taskset

FAMILIES = {"minigrid-doorkey": "image", "xland-1": "tiles", "metaworld-5": "vector"}


@pytest.fixture(scope="module")
def envs(embedder):
    return {name: product_env(load_taskset(name).tasks[0], embedder) for name in FAMILIES}


def _rainbow(space, action_space, fusion):
    mc = {**DQNConfig().model_config, "fusion": fusion, "num_atoms": 51, "v_min": -10.0,
          "v_max": 10.0, "dueling": True, "double_q": True,
          "epsilon": [[0, 1.0], [1000, 0.05]]}
    return RLModuleSpec(module_class=DefaultDQNTorchRLModule, catalog_class=ProductDQNCatalog,
                        observation_space=space, action_space=action_space,
                        model_config=mc).build()


def _batch(env, n=4, seed=0):
    obs = []
    env.reset(seed=seed)
    for i in range(n):
        o, *_ = env.step(env.action_space.sample()) if i else env.reset(seed=seed + i)
        obs.append(o)
    return {Columns.OBS: {k: torch.as_tensor(np.stack([o[k] for o in obs])) for k in obs[0]}}


@pytest.mark.parametrize("name", ["minigrid-doorkey", "xland-1"])
@pytest.mark.parametrize("fusion", ["concat", "film"])
def test_rainbow_heads_on_the_product_encoder(envs, name, fusion):
    env = envs[name]
    assert obs_kind(env.observation_space["obs"]) == FAMILIES[name]
    module = _rainbow(env.observation_space, env.action_space, fusion)
    q = module.compute_q_values(_batch(env))
    assert q["qf_preds"].shape == (4, env.action_space.n)
    assert q["qf_probs"].shape == (4, env.action_space.n, 51)
    assert torch.allclose(q["qf_probs"].sum(-1), torch.ones(4, env.action_space.n), atol=1e-5)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_ppo_actor_critic_on_the_product_encoder(envs, name):
    env = envs[name]
    spec = RLModuleSpec(module_class=DefaultPPOTorchRLModule, catalog_class=ProductPPOCatalog,
                        observation_space=env.observation_space, action_space=env.action_space,
                        model_config=PPOConfig().model_config)
    module = spec.build()
    batch = _batch(env)
    out = module.forward_inference(batch)
    n_out = env.action_space.n if hasattr(env.action_space, "n") else 2 * env.action_space.shape[0]
    assert out[Columns.ACTION_DIST_INPUTS].shape == (4, n_out)
    assert module.compute_values(batch).shape == (4,)


@pytest.mark.parametrize("fusion", ["concat", "film"])
def test_the_module_reads_z_u_and_the_no_embedding_variant_hides_it(envs, embedder, fusion):
    env = envs["minigrid-doorkey"]
    module = _rainbow(env.observation_space, env.action_space, fusion)
    if fusion == "film":  # FiLM starts as the identity; give it something to say
        torch.nn.init.normal_(module.encoder.film.weight, std=0.5)
    batch = _batch(env, n=1)
    other = {Columns.OBS: {"obs": batch[Columns.OBS]["obs"],
                           "larm": torch.as_tensor(embedder.embed(["open the door"]))}}
    q1, q2 = (module.compute_q_values(b)["qf_preds"] for b in (batch, other))
    assert not torch.allclose(q1, q2)
    hidden = product_env(load_taskset("minigrid-doorkey").tasks[0], embedder,
                         variant="no-embedding")
    obs, _ = hidden.reset(seed=0)
    assert obs["larm"].shape == (embedder.dim,) and not obs["larm"].any()


def test_encoder_config_rejects_what_it_cannot_encode():
    import gymnasium as gym
    with pytest.raises(ValueError, match="no encoder for the env observation space"):
        obs_kind(gym.spaces.Discrete(3))
    with pytest.raises(ValueError, match="fusion 'sum'"):
        ProductEncoderConfig(obs_shape=(4,), kind="vector", fusion="sum").build()


def test_one_real_ppo_update_across_two_doorkey_tasks(embedder):
    import ray
    from ray.tune.registry import register_env

    tasks = load_taskset("minigrid-doorkey").tasks[:2]
    table = TableEmbedder.of([t.reference().larm for t in tasks], embedder)

    def make(_config):
        return MultiTaskEnv([product_env(t, table) for t in tasks], [t.id for t in tasks])

    register_env("armfm-test-doorkey", make)
    probe = make({})
    config = (PPOConfig()
              .environment("armfm-test-doorkey")
              .env_runners(num_env_runners=0, num_envs_per_env_runner=1,
                           rollout_fragment_length=64)
              .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
              .rl_module(rl_module_spec=RLModuleSpec(catalog_class=ProductPPOCatalog))
              .debugging(seed=0))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        algo = config.build_algo()
        module = algo.get_module()
        assert module.encoder.__class__.__name__ == "TorchActorCriticEncoder"
        before = {k: v.clone() for k, v in module.state_dict().items()}
        result = algo.train()
        after = algo.get_module().state_dict()
        algo.stop()
    finally:
        ray.shutdown()
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 128
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any("larm_net" in k for k in changed)  # the z_u branch was trained too
    assert probe.observation_space["obs"].shape == (7, 7, 3)


def _xland_triples(name="xland-3"):
    return [(t, t.reference().larm, t.reference().labeling_source)
            for t in load_taskset(name).split("train")]


def test_vector_train_env_deals_tasks_and_sums_each_episode_up(embedder):
    from harness.rl.envs import vector_train_env

    triples = _xland_triples()
    env = vector_train_env(triples, embedder, "full", num_envs=6)
    assert list(env.task_ids) == [t.id for t, _, _ in triples] * 2
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    sums = np.zeros((2, 6))
    after_end = np.zeros(6, bool)
    ended_seen = 0
    for _ in range(300):  # R1-9x9 episodes end by 243 steps
        obs, reward, term, trunc, info = env.step(rng.integers(env.single_action_space.n, size=6))
        sums[:, after_end] = 0
        sums += [info["reward_env"], info["reward_rm"]]
        assert np.allclose(reward, info["reward_env"] + info["reward_rm"])  # full pays both
        ended = term | trunc
        if ended.any():
            ep = info["episode"]
            assert info["_episode"].tolist() == ended.tolist()
            assert np.allclose(ep["return_env"][ended], sums[0][ended])
            assert np.allclose(ep["return_rm"][ended], sums[1][ended])
            ended_seen += int(ended.sum())
        after_end = ended
    assert ended_seen >= 6
    env.close()


def test_the_bare_xland_env_has_no_larm(embedder):
    from harness.rl.envs import vector_train_env

    env = vector_train_env(_xland_triples("xland-1"), embedder, "full", num_envs=2,
                          with_larm=False)
    obs, info = env.reset(seed=0)
    states = set()
    for _ in range(40):
        obs, reward, *_, info = env.step(np.zeros(2, np.int64) + 2)
        assert not obs["larm"].any() and not info["reward_rm"].any()
        states |= set(info["larm_state"].tolist())
    assert states == {0}


def test_sac_twin_q_and_policy_on_the_product_encoder(envs):
    from ray.rllib.algorithms.sac import SACConfig
    from ray.rllib.algorithms.sac.torch.default_sac_torch_rl_module import (
        DefaultSACTorchRLModule)

    from harness.rl.catalogs import ProductSACCatalog

    env = envs["metaworld-5"]
    module = RLModuleSpec(module_class=DefaultSACTorchRLModule, catalog_class=ProductSACCatalog,
                          observation_space=env.observation_space,
                          action_space=env.action_space,
                          model_config=SACConfig().model_config).build()
    assert module.pi_encoder.__class__.__name__ == "ProductEncoder"
    batch = _batch(env)
    out = module.forward_inference(batch)
    assert out[Columns.ACTION_DIST_INPUTS].shape == (4, 2 * env.action_space.shape[0])
    batch[Columns.ACTIONS] = torch.zeros(4, env.action_space.shape[0])
    q = module.compute_q_values(batch)
    assert q.shape == (4,)
    other = {**batch, Columns.OBS: {**batch[Columns.OBS],
                                    "larm": torch.ones_like(batch[Columns.OBS]["larm"])}}
    assert not torch.allclose(q, module.compute_q_values(other))  # the critic reads z_u


def _craftax_like_batch(rows: int, seed: int = 0) -> torch.Tensor:
    """Craftax-Classic's symbolic view in shape: 63 map cells of 17 one-hot block channels
    and 4 mob channels, then 22 inventory/status floats (about 5% nonzero)."""
    rng = np.random.default_rng(seed)
    cells = np.zeros((rows, 63, 21), np.float32)
    cells[np.arange(rows)[:, None], np.arange(63)[None], rng.integers(0, 17, (rows, 63))] = 1
    cells[..., 17:] = rng.random((rows, 63, 4)) < 0.02
    status = np.round(rng.random((rows, 22)) * (rng.random((rows, 22)) < 0.5), 1)
    return torch.from_numpy(np.concatenate([cells.reshape(rows, -1), status], 1)
                            .astype(np.float32))


def test_a_sparse_wide_observation_s_first_layer_equals_the_dense_linear():
    from harness.rl.encoders import SPARSE_MAX_DENSITY, SparseInputLinear

    torch.manual_seed(0)
    sparse, dense = SparseInputLinear(1345, 256), torch.nn.Linear(1345, 256)
    dense.load_state_dict(sparse.state_dict())  # the same parameters, the same checkpoint
    x = _craftax_like_batch(300)
    assert (x != 0).float().mean() < SPARSE_MAX_DENSITY
    grad = torch.randn(300, 256)
    ys = sparse(x)
    assert type(ys.grad_fn).__name__.startswith("_SparseRowsLinear")  # the nonzeros' path
    yd = dense(x)
    (ys * grad).sum().backward()
    (yd * grad).sum().backward()
    torch.testing.assert_close(ys, yd, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(sparse.weight.grad, dense.weight.grad, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(sparse.bias.grad, dense.bias.grad)
    # the second read of one batch (the critic's encoder after the actor's) reuses its
    # nonzeros; an in-place write to the batch is seen, not the old nonzeros
    torch.testing.assert_close(sparse(x), yd.detach(), rtol=1e-5, atol=1e-5)
    x[:, :21] = 0
    x[:, 5] = 1.0
    torch.testing.assert_close(sparse(x), dense(x), rtol=1e-5, atol=1e-5)
    # a dense batch, or one whose gradient is wanted, takes the plain matmul
    assert "Addmm" in type(sparse(torch.rand(4, 1345)).grad_fn).__name__
    wanted = x.clone().requires_grad_()
    assert "Addmm" in type(sparse(wanted).grad_fn).__name__
    assert sparse(x[:0]).shape == (0, 256)
    with torch.inference_mode():  # its tensors keep no version: read afresh, never remembered
        batch = x.clone()
        torch.testing.assert_close(sparse(batch), dense(batch), rtol=1e-5, atol=1e-5)


def test_only_a_wide_vector_observation_gets_the_sparse_first_layer(envs):
    import gymnasium as gym

    from harness.rl.encoders import SparseInputLinear

    def first(space):
        return ProductEncoderConfig.for_space(space).build().obs_net[0]

    larm = gym.spaces.Box(-np.inf, np.inf, (384,), np.float32)
    craftax = gym.spaces.Dict({"obs": gym.spaces.Box(0, 1, (1345,), np.float32), "larm": larm})
    assert isinstance(first(craftax), SparseInputLinear)
    assert not isinstance(first(envs["metaworld-5"].observation_space), SparseInputLinear)
