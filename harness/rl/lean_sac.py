"""RLlib's SAC with the two rows of the paper's SAC table that RLlib lacks (``--algo sac``).

- **Delayed policy updates** ("policy frequency 2, critic frequency 1"): the critics step on
  every update, the policy and the temperature alpha on every ``policy_frequency``-th one
  (TD3's delay, Fujimoto et al. 2018). On the other updates their losses are dropped before any
  backward pass, so a skipped update also costs less.
- **An intrinsic reward** ("intrinsic reward model RND, coefficient 0.01"): each replayed
  batch's rewards get ``coef`` x the normalised bonus of :mod:`harness.rl.intrinsic` before the
  critic's Bellman target is formed, and the bonus module learns one step on the same batch.

Both live in the Learner, so they hold with local or remote learners; the module, loss,
optimizers, target updates and checkpoints are RLlib's.
"""

from __future__ import annotations

from ray.rllib.algorithms.sac import SACConfig
from ray.rllib.algorithms.sac.torch.sac_torch_learner import SACTorchLearner
from ray.rllib.core import ALL_MODULES
from ray.rllib.core.columns import Columns

from .intrinsic import make_intrinsic

#: The optimizers the delay holds back (RLlib's names for them).
DELAYED = ("policy", "alpha")


class LeanSACConfig(SACConfig):
    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class)
        self.policy_frequency = 1  # the policy and alpha step on every n-th critic update
        self.intrinsic_reward, self.intrinsic_coef = "none", 0.0

    def get_default_learner_class(self):
        return LeanSACTorchLearner

    def lean(self, *, policy_frequency: int = 1, intrinsic_reward: str = "none",
             intrinsic_coef: float = 0.0) -> "LeanSACConfig":
        self.policy_frequency = int(policy_frequency)
        self.intrinsic_reward, self.intrinsic_coef = intrinsic_reward, float(intrinsic_coef)
        return self


class LeanSACTorchLearner(SACTorchLearner):
    def build(self) -> None:
        super().build()
        self.critic_updates = 0
        self.policy_updates = 0
        self.intrinsic = {}
        for module_id in self.module.keys():
            module = self.module[module_id]
            bonus = make_intrinsic(self.config.intrinsic_reward, module.observation_space,
                                   module.action_space, self.config.intrinsic_coef,
                                   seed=self.config.seed or 0, device=self._device)
            if bonus is not None:
                self.intrinsic[module_id] = bonus

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        bonus = self.intrinsic.get(module_id)
        if bonus is not None:
            extra = bonus.bonus(batch[Columns.OBS], batch[Columns.ACTIONS],
                                batch[Columns.NEXT_OBS])
            batch = {**batch, Columns.REWARDS: batch[Columns.REWARDS] + extra.to(
                batch[Columns.REWARDS].dtype)}
            self.metrics.log_value((module_id, "intrinsic_reward_mean"),
                                   float(extra.mean()), window=1)
        return super().compute_loss_for_module(module_id=module_id, config=config,
                                               batch=batch, fwd_out=fwd_out)

    def compute_gradients(self, loss_per_module, **kwargs):
        self.critic_updates += 1
        step_policy = (self.critic_updates - 1) % max(1, self.config.policy_frequency) == 0
        if not step_policy:  # drop the held-back losses; their params keep no gradient
            for module_id in set(loss_per_module) - {ALL_MODULES}:
                for name, optim in self.get_optimizers_for_module(module_id):
                    if name in DELAYED:
                        self._temp_losses.pop((module_id, name + "_loss"), None)
                        optim.zero_grad(set_to_none=True)
            return self._critic_gradients(loss_per_module)
        self.policy_updates += 1
        return super().compute_gradients(loss_per_module, **kwargs)

    def _critic_gradients(self, loss_per_module):
        """The critics' gradients only. RLlib's apply_gradients then steps every optimizer,
        and Adam leaves a parameter without a gradient as it is: the held-back ones stay."""
        grads = {}
        for module_id in set(loss_per_module) - {ALL_MODULES}:
            for name, optim in self.get_optimizers_for_module(module_id):
                if name in DELAYED:
                    continue
                optim.zero_grad(set_to_none=True)
                self._temp_losses.pop((module_id, name + "_loss")).backward(retain_graph=True)
                grads.update({pid: p.grad for pid, p in self.filter_param_dict_for_optimizer(
                    self._params, optim).items()})
        return grads
