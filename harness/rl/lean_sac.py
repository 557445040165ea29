"""RLlib's SAC with the lean off-policy step and the two rows of the paper's SAC table that
RLlib lacks (``--algo sac``).

- **The lean step** (:mod:`harness.rl.lean_replay`'s, which reads only what DQN, Rainbow and
  SAC share): a numpy transition replay and batches straight to ``Learner._update``, acting with
  the learner's own module. RLlib's own SAC step ran at about 9 env steps/s here (one update of
  512 per env step, most of it episode-buffer sampling and connector glue). SAC samples one env
  step per training step (rollout fragment 1), so the target networks' Polyak update, which
  the step runs once after its updates, still follows every update.
- **Delayed policy updates** ("policy frequency 2, critic frequency 1"): the critics step on
  every update, the policy and the temperature alpha on every ``policy_frequency``-th one
  (TD3's delay, Fujimoto et al. 2018). On the other updates the module forms only what the
  critics' losses read (:class:`LeanSACTorchRLModule`), as CleanRL's loop does, so such an
  update costs less.
- **An intrinsic reward** ("intrinsic reward model RND, coefficient 0.01"): the lean step adds
  ``coef`` x the normalised bonus of :mod:`harness.rl.intrinsic` to each replayed batch's
  rewards before the critic's Bellman target is formed, as it does for DQN, and the bonus
  module learns one step on the same batch.

The networks, loss, optimizers and checkpoints are RLlib's; the learner's per-update costs are
:class:`~harness.rl.lean_replay.LeanLearner`'s, and its gradients come from one backward pass.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from ray.rllib.algorithms.sac import SAC, SACConfig
from ray.rllib.algorithms.sac.sac_learner import (QF_LOSS_KEY, QF_PREDS, QF_TWIN_LOSS_KEY,
                                                  QF_TWIN_PREDS)
from ray.rllib.algorithms.sac.torch.default_sac_torch_rl_module import DefaultSACTorchRLModule
from ray.rllib.algorithms.sac.torch.sac_torch_learner import SACTorchLearner
from ray.rllib.core import ALL_MODULES
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from .lean_replay import TD_ERROR_KEY, LeanLearner, LeanReplayStep, LeanStepConfig

#: The optimizers the delay holds back (RLlib's names for them).
DELAYED = ("policy", "alpha")


class LeanSACConfig(LeanStepConfig, SACConfig):
    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or LeanSAC)
        self._lean_defaults()
        self.policy_frequency = 1  # the policy and alpha step on every n-th critic update

    def get_default_learner_class(self):
        return LeanSACTorchLearner

    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=LeanSACTorchRLModule)

    def delay(self, policy_frequency: int) -> "LeanSACConfig":
        self.policy_frequency = int(policy_frequency)
        return self


class LeanSAC(LeanReplayStep, SAC):
    @classmethod
    def get_default_config(cls) -> LeanSACConfig:
        return LeanSACConfig()


class LeanSACTorchRLModule(DefaultSACTorchRLModule):
    """RLlib's SAC module (its networks, names and checkpoints), whose ``forward_train``, while
    ``critic_only`` is set, forms only what the critics' losses read: the critics on the
    batch's actions, and the target critics on actions the policy samples at the next
    observations. The policy's pass on the current observations, its reparameterised actions
    and the critics on them (``q_curr``) feed only the policy's and alpha's losses, which an
    update the delay holds back drops, as CleanRL's loop leaves them out of such an update."""

    critic_only = False

    @property
    def forms_critics_only(self) -> bool:
        """Whether ``forward_train`` forms the critics' part alone now (continuous actions:
        the discrete loss reads the policy's probabilities in its critics' target)."""
        return self.critic_only and isinstance(self.action_space, gym.spaces.Box)

    def _forward_train(self, batch):
        if not self.forms_critics_only:
            return super()._forward_train(batch)
        obs, next_obs = batch[Columns.OBS], batch[Columns.NEXT_OBS]
        curr = {Columns.OBS: obs, Columns.ACTIONS: batch[Columns.ACTIONS]}
        out = {QF_PREDS: self._qf_forward_train_helper(curr, self.qf_encoder, self.qf)}
        if self.twin_q:
            out[QF_TWIN_PREDS] = self._qf_forward_train_helper(curr, self.qf_twin_encoder,
                                                               self.qf_twin)
        logits = self.pi(self.pi_encoder({Columns.OBS: next_obs})[ENCODER_OUT])
        actions, logp = self.get_train_action_dist_cls().from_logits(logits).sample_and_logp()
        out["logp_next_resampled"] = logp.detach()
        out["q_target_next"] = self.forward_target(
            {Columns.OBS: next_obs, Columns.ACTIONS: actions.detach()}).detach()
        return out


class LeanSACTorchLearner(LeanLearner, SACTorchLearner):
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        """RLlib's four optimizers (critic, twin critic, policy, temperature: its names, order,
        eps and learning rates), each Adam stepped fused: a step of all the table's module's
        1.7M parameters took 1.0 ms here against 3.5 for torch's default step, which RLlib's
        own optimizers take."""
        module = self._module[module_id]
        groups = [("qf", (module.qf_encoder, module.qf), config.critic_lr)]
        if config.twin_q:
            groups.append(("qf_twin", (module.qf_twin_encoder, module.qf_twin), config.critic_lr))
        groups.append(("policy", (module.pi_encoder, module.pi), config.actor_lr))
        for name, nets, lr in groups:
            params = [p for net in nets for p in self.get_parameters(net)]
            self.register_optimizer(module_id=module_id, optimizer_name=name,
                                    optimizer=torch.optim.Adam(params, eps=1e-7, fused=True),
                                    params=params, lr_or_lr_schedule=lr)
        temperature = self.curr_log_alpha[module_id]
        self.register_optimizer(module_id=module_id, optimizer_name="alpha",
                                optimizer=torch.optim.Adam([temperature], eps=1e-7, fused=True),
                                params=[temperature], lr_or_lr_schedule=config.alpha_lr)

    def build(self) -> None:
        super().build()
        self.critic_updates = 0
        self.policy_updates = 0

    def _steps_policy(self, update: int) -> bool:
        """Whether critic update ``update`` (from 1) also steps the policy and alpha."""
        return (update - 1) % max(1, self.config.policy_frequency) == 0

    def _update(self, batch, **kwargs):
        critic_only = not self._steps_policy(self.critic_updates + 1)
        modules = [m for m in self.module._rl_modules.values()
                   if isinstance(m.unwrapped(), LeanSACTorchRLModule)]
        for m in modules:
            m.unwrapped().critic_only = critic_only
        try:
            return super()._update(batch, **kwargs)
        finally:
            for m in modules:
                m.unwrapped().critic_only = False

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        """RLlib's SAC loss; on a critics-only forward (:class:`LeanSACTorchRLModule`), its
        critics' part alone: the same Bellman target, Huber losses, importance weights and
        TD error (tests/test_rl_lean_sac.py)."""
        module = self.module[module_id].unwrapped()
        if not getattr(module, "forms_critics_only", False):
            return super().compute_loss_for_module(module_id=module_id, config=config,
                                                   batch=batch, fwd_out=fwd_out)
        alpha = torch.exp(self.curr_log_alpha[module_id]).detach()
        q_next = ((fwd_out["q_target_next"] - alpha * fwd_out["logp_next_resampled"])
                  * (1.0 - batch[Columns.TERMINATEDS].float()))
        target = (batch[Columns.REWARDS] + config.gamma ** batch["n_step"] * q_next).detach()
        preds = {QF_LOSS_KEY: fwd_out[QF_PREDS]}
        if config.twin_q:
            preds[QF_TWIN_LOSS_KEY] = fwd_out[QF_TWIN_PREDS]
        losses = {key: torch.mean(batch["weights"] * torch.nn.functional.huber_loss(
            q, target, reduction="none", delta=1.0)) for key, q in preds.items()}
        td_error = sum(torch.abs(q - target) for q in preds.values()) / len(preds)
        self.metrics.log_value(key=(module_id, TD_ERROR_KEY), value=td_error,
                               reduce="item_series")
        self.metrics.log_dict(losses, key=module_id, window=1)
        self._temp_losses.update({(module_id, key): loss for key, loss in losses.items()})
        return sum(losses.values())

    def compute_gradients(self, loss_per_module, **kwargs):
        """The gradients of this update's losses (the critics', and on every
        ``policy_frequency``-th update the policy's and alpha's too) in one backward pass of
        their sum, as CleanRL's loop takes them. RLlib takes one pass per loss, through a
        retained graph; the sum gives each parameter the same gradient, because the losses
        share no parameter (the critics' target is detached, the policy's loss reads them
        through ``q_curr``, formed with their gradients off, and alpha's reads the detached
        log-probabilities). A held-back optimizer's parameters keep no gradient, so the
        step leaves them as they are."""
        self.critic_updates += 1
        step_policy = self._steps_policy(self.critic_updates)
        self.policy_updates += step_policy
        grads, losses = {}, []
        for module_id in set(loss_per_module) - {ALL_MODULES}:
            for name, optim in self.get_optimizers_for_module(module_id):
                optim.zero_grad(set_to_none=True)
                loss = self._temp_losses.pop((module_id, name + "_loss"), None)
                if loss is not None and (step_policy or name not in DELAYED):
                    losses.append(loss)
                    grads.update(self.filter_param_dict_for_optimizer(self._params, optim))
        sum(losses).backward()
        return {pid: p.grad for pid, p in grads.items()}
