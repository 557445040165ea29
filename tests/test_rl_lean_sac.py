"""The lean SAC learner (harness.rl.lean_sac) against RLlib's own: the same gradients from its
one backward pass, the table's policy delay, the in-place target update, on a real Meta-World
product env's replayed batches."""

from __future__ import annotations

import copy

import pytest
import torch
from ray.rllib.algorithms.sac.torch.sac_torch_learner import SACTorchLearner
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

from harness.rl.tensors import to_torch
from harness.rl.train import TrainConfig, build_algorithm


def _sac(tmp_path):
    from tasksets.registry import load_taskset

    task = load_taskset("metaworld-5").split("train")[0].id
    cfg = TrainConfig(
        taskset="metaworld-5",
        tasks=[task],
        algo="sac",
        steps=10**6,
        intrinsic="none",
        num_env_runners=0,
        out=str(tmp_path),
        overrides={"learning_starts": 10**6, "batch_size": 64},
    )
    algo, _ = build_algorithm(cfg)
    while len(algo.replay) < 64:  # sample only: learning starts past the run
        algo.train()
    return algo


def _gradients(learner, batch, compute_gradients, seed: int = 0) -> dict:
    """One forward (its resampled actions seeded), the losses, then ``compute_gradients``'s
    gradients, cloned, by parameter name."""
    torch.manual_seed(seed)
    fwd = learner.module.forward_train({DEFAULT_MODULE_ID: batch})
    losses = learner.compute_losses(fwd_out=fwd, batch={DEFAULT_MODULE_ID: batch})
    grads = compute_gradients(learner, losses)
    names = {
        learner.get_param_ref(p): name
        for name, p in learner.module[DEFAULT_MODULE_ID].named_parameters()
    }
    names[learner.get_param_ref(learner.curr_log_alpha[DEFAULT_MODULE_ID])] = "alpha"
    learner.metrics.reduce()
    return {names[pid]: g.clone() for pid, g in grads.items() if g is not None}


def test_the_lean_sac_gradients_are_rllibs_and_the_delay_holds_the_policy_back(local_ray, tmp_path):
    algo = _sac(tmp_path)
    try:
        learner = algo.learner_group._learner
        assert learner.config.policy_frequency == 2  # the table's delay
        _, batch = algo.replay.sample(64)
        batch = to_torch(batch, "cpu")
        rllib = _gradients(learner, batch, SACTorchLearner.compute_gradients)
        lean = _gradients(learner, batch, type(learner).compute_gradients)  # update 1: full
        assert set(lean) == set(rllib) and "alpha" in lean
        assert any(k.startswith("pi") for k in lean) and any(k.startswith("qf_twin") for k in lean)
        for name in rllib:
            assert torch.allclose(lean[name], rllib[name], atol=1e-6, rtol=1e-4), name
        critic_only = _gradients(learner, batch, type(learner).compute_gradients)  # update 2
        assert critic_only and all(k.startswith("qf") for k in critic_only), sorted(critic_only)
        for name in critic_only:
            assert torch.allclose(critic_only[name], rllib[name], atol=1e-6, rtol=1e-4), name
        assert (learner.critic_updates, learner.policy_updates) == (2, 1)
        # the held-back parameters keep no gradient, so the optimizers' step leaves them
        module = learner.module[DEFAULT_MODULE_ID]
        before = {k: v.clone() for k, v in module.state_dict().items()}
        learner.apply_gradients({pid: p.grad for pid, p in learner._params.items()})
        after = module.state_dict()
        assert all(torch.equal(before[k], after[k]) for k in after if k.startswith("pi"))
        assert not all(torch.equal(before[k], after[k]) for k in after if k.startswith("qf."))
    finally:
        algo.stop()


def test_the_in_place_target_update_is_rllibs_polyak_average(local_ray, tmp_path):
    from ray.rllib.core.learner.utils import update_target_network

    algo = _sac(tmp_path)
    try:
        learner = algo.learner_group._learner
        module = learner.module[DEFAULT_MODULE_ID]
        tau = learner.config.get_config_for_module(DEFAULT_MODULE_ID).tau
        assert 0 < tau < 1
        with torch.no_grad():  # targets apart from their nets, so the average shows
            for main, _ in module.get_target_network_pairs():
                for p in main.parameters():
                    p.add_(torch.randn_like(p))
        pairs = module.get_target_network_pairs()
        before = [copy.deepcopy(target) for _, target in pairs]
        expected = [copy.deepcopy(target) for _, target in pairs]
        for (main, _), target in zip(pairs, expected):
            update_target_network(main_net=main, target_net=target, tau=tau)
        learner.after_gradient_based_update(timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: 10**6})
        for (_, target), want, old in zip(pairs, expected, before):
            new = target.state_dict()
            for got, ref in zip(new.values(), want.state_dict().values()):
                assert torch.allclose(got, ref, atol=1e-6)
            assert not all(torch.equal(new[k], v) for k, v in old.state_dict().items())
    finally:
        algo.stop()


def test_a_critics_only_update_forms_the_critics_part_alone_with_rllibs_critic_loss(
    local_ray, tmp_path
):
    """On an update the delay holds back, the module forms only what the critics' losses read
    (the critics on the batch's actions: the same numbers as the full forward), the learner's
    critic loss is RLlib's on it, and through ``Learner._update`` the policy stays as it was."""
    from ray.rllib.algorithms.sac.sac_learner import QF_PREDS, QF_TWIN_PREDS

    algo = _sac(tmp_path)
    try:
        learner = algo.learner_group._learner
        module = learner.module[DEFAULT_MODULE_ID].unwrapped()
        config = learner.config.get_config_for_module(DEFAULT_MODULE_ID)
        _, batch = algo.replay.sample(64)
        batch = to_torch(batch, "cpu")
        full = module.forward_train(batch)
        module.critic_only = True  # as the learner sets it, for the forward and the loss
        part = module.forward_train(batch)
        assert "q_curr" in full
        assert set(part) == {QF_PREDS, QF_TWIN_PREDS, "logp_next_resampled", "q_target_next"}
        assert torch.equal(part[QF_PREDS], full[QF_PREDS])
        losses = []
        for loss_of, fwd in (
            (type(learner).compute_loss_for_module, part),
            (
                SACTorchLearner.compute_loss_for_module,
                {**part, "q_curr": torch.zeros(64), "logp_resampled": torch.zeros(64)},
            ),
        ):
            loss_of(learner, module_id=DEFAULT_MODULE_ID, config=config, batch=batch, fwd_out=fwd)
            losses.append(
                {
                    k: float(learner._temp_losses[(DEFAULT_MODULE_ID, k)])
                    for k in ("qf_loss", "qf_twin_loss")
                }
            )
            learner._temp_losses.clear()
            learner.metrics.reduce()
        module.critic_only = False
        assert losses[0] == pytest.approx(losses[1], rel=1e-6)
        assert losses[0]["qf_loss"] > 0
        learner._update({DEFAULT_MODULE_ID: batch})  # update 1: the policy steps
        pi = {k: v.clone() for k, v in module.state_dict().items() if k.startswith("pi")}
        qf = {k: v.clone() for k, v in module.state_dict().items() if k.startswith("qf.")}
        learner._update({DEFAULT_MODULE_ID: batch})  # update 2: critics only
        after = module.state_dict()
        assert (learner.critic_updates, learner.policy_updates) == (2, 1)
        assert module.critic_only is False
        assert all(torch.equal(after[k], v) for k, v in pi.items())
        assert not all(torch.equal(after[k], v) for k, v in qf.items())
    finally:
        algo.stop()
