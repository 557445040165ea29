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
  (TD3's delay, Fujimoto et al. 2018). On the other updates their losses are dropped before any
  backward pass, so a skipped update also costs less.
- **An intrinsic reward** ("intrinsic reward model RND, coefficient 0.01"): the lean step adds
  ``coef`` x the normalised bonus of :mod:`harness.rl.intrinsic` to each replayed batch's
  rewards before the critic's Bellman target is formed, as it does for DQN, and the bonus
  module learns one step on the same batch.

The module, loss, optimizers, target updates and checkpoints are RLlib's.
"""

from __future__ import annotations

from ray.rllib.algorithms.sac import SAC, SACConfig
from ray.rllib.algorithms.sac.torch.sac_torch_learner import SACTorchLearner
from ray.rllib.core import ALL_MODULES

from .lean_replay import LeanLearner, LeanReplayStep, LeanStepConfig

#: The optimizers the delay holds back (RLlib's names for them).
DELAYED = ("policy", "alpha")


class LeanSACConfig(LeanStepConfig, SACConfig):
    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or LeanSAC)
        self._lean_defaults()
        self.policy_frequency = 1  # the policy and alpha step on every n-th critic update

    def get_default_learner_class(self):
        return LeanSACTorchLearner

    def delay(self, policy_frequency: int) -> "LeanSACConfig":
        self.policy_frequency = int(policy_frequency)
        return self


class LeanSAC(LeanReplayStep, SAC):
    @classmethod
    def get_default_config(cls) -> LeanSACConfig:
        return LeanSACConfig()


class LeanSACTorchLearner(LeanLearner, SACTorchLearner):
    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        """RLlib's four optimizers (critic, twin critic, policy, temperature: its names, order,
        eps and learning rates), each Adam stepped fused: a step of all the table's module's
        1.7M parameters took 1.0 ms here against 3.5 for torch's default step, which RLlib's
        own optimizers take."""
        import torch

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
        step_policy = (self.critic_updates - 1) % max(1, self.config.policy_frequency) == 0
        self.policy_updates += step_policy
        grads, losses = {}, []
        for module_id in set(loss_per_module) - {ALL_MODULES}:
            for name, optim in self.get_optimizers_for_module(module_id):
                optim.zero_grad(set_to_none=True)
                loss = self._temp_losses.pop((module_id, name + "_loss"))
                if step_policy or name not in DELAYED:
                    losses.append(loss)
                    grads.update(self.filter_param_dict_for_optimizer(self._params, optim))
        sum(losses).backward()
        return {pid: p.grad for pid, p in grads.items()}
