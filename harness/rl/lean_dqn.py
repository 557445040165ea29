"""A lean training step for RLlib's DQN and Rainbow (``harness train --algo dqn|rainbow``):
the shared off-policy step of :mod:`harness.rl.lean_replay` and a learner with flat per-update
costs.

RLlib 2.61's own DQN training step spends about 14 ms of fixed cost around each 5 ms gradient
step (docs/facts.md: episode-buffer sampling, the learner connector, a metrics reduce and a weight
sync per update), so it ran at 0.14-0.28x a single-file PyTorch loop here. This step keeps
RLlib's parts (the env runner with its exploration, the RLModule with its dueling and
distributional heads, the Learner with its loss, optimizer and target-network updates,
checkpoints and metrics) and replaces only the glue (:mod:`harness.rl.lean_replay`).
"""

from __future__ import annotations

import torch
from ray.rllib.algorithms.dqn import DQN, DQNConfig
from ray.rllib.algorithms.dqn.dqn_learner import (ATOMS, QF_LOGITS, QF_LOSS_KEY, QF_MEAN_KEY,
                                                  QF_NEXT_PREDS, QF_PREDS, QF_TARGET_NEXT_PREDS,
                                                  QF_TARGET_NEXT_PROBS)
from ray.rllib.algorithms.dqn.torch.dqn_torch_learner import DQNTorchLearner
from ray.rllib.core.columns import Columns
from torch import nn

from .lean_replay import TD_ERROR_KEY, LeanLearner, LeanReplayStep, LeanStepConfig


class LeanDQNTorchLearner(LeanLearner, DQNTorchLearner):
    """RLlib's DQN learner with its per-update costs made flat: :class:`LeanLearner`'s
    gradient check and target update, Adam's fused step (0.20 ms on Rainbow's xland-10 module
    here, against 0.52 for its multi-tensor step and 0.59 for the default one), and the loss of
    :meth:`compute_loss_for_module`."""

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        """RLlib's DQN / Rainbow loss (double Q, n-step, importance weights; for a
        distribution, the cross-entropy to the target projected on the support), with the
        projection as two scatter-adds instead of RLlib's two [B, atoms, atoms] one-hot
        products, and only the statistics something reads logged per update: the TD error
        (prioritized replay's), the loss and the mean Q. The same number as RLlib's
        (tests/test_rl_lean_dqn.py); a masked (recurrent) batch takes RLlib's own loss."""
        if Columns.LOSS_MASK in batch:
            return super().compute_loss_for_module(module_id=module_id, config=config,
                                                   batch=batch, fwd_out=fwd_out)
        actions = batch[Columns.ACTIONS].long()
        rows = torch.arange(actions.shape[0], device=actions.device)
        q_selected = fwd_out[QF_PREDS][rows, actions]
        q_next = fwd_out[QF_NEXT_PREDS] if config.double_q else fwd_out[QF_TARGET_NEXT_PREDS]
        best = q_next.argmax(dim=-1)
        discount = (config.gamma ** batch["n_step"]
                    * (1.0 - batch[Columns.TERMINATEDS].float()))
        rewards = batch[Columns.REWARDS]
        if config.num_atoms > 1:
            atoms, v_min, v_max = config.num_atoms, config.v_min, config.v_max
            with torch.no_grad():
                probs_next = fwd_out[QF_TARGET_NEXT_PROBS][rows, best]  # [B, atoms]
                tz = (rewards[:, None] + discount[:, None] * fwd_out[ATOMS]).clamp(v_min, v_max)
                b = (tz - v_min) / ((v_max - v_min) / (atoms - 1.0))
                low, high = b.floor(), b.ceil()
                same = ((high - low) < 0.5).float()  # b on an atom: all of it goes there
                m = torch.zeros_like(probs_next)
                m.scatter_add_(1, low.long(), probs_next * (high - b + same))
                m.scatter_add_(1, high.long(), probs_next * (b - low))
            td_error = nn.functional.cross_entropy(fwd_out[QF_LOGITS][rows, actions], m,
                                                   reduction="none")
            total_loss = torch.mean(batch["weights"] * td_error)
        else:
            q_next_best = fwd_out[QF_TARGET_NEXT_PREDS][rows, best]
            target = (rewards + discount * q_next_best).detach()
            loss_fn = (nn.functional.huber_loss if config.td_error_loss_fn == "huber"
                       else nn.functional.mse_loss)
            td_error = torch.abs(q_selected - target)
            total_loss = torch.mean(batch["weights"]
                                    * loss_fn(q_selected, target, reduction="none"))
        self.metrics.log_value(key=(module_id, TD_ERROR_KEY), value=td_error,
                               reduce="item_series")
        self.metrics.log_dict({QF_LOSS_KEY: total_loss, QF_MEAN_KEY: torch.mean(q_selected)},
                              key=module_id, window=1)
        return total_loss

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        params = self.get_parameters(self._module[module_id])
        self.register_optimizer(module_id=module_id,
                                optimizer=torch.optim.Adam(params, fused=True),
                                params=params, lr_or_lr_schedule=config.lr)


class LeanDQNConfig(LeanStepConfig, DQNConfig):
    def __init__(self, algo_class=None):
        super().__init__(algo_class=algo_class or LeanDQN)
        self._lean_defaults()

    def get_default_learner_class(self):
        return LeanDQNTorchLearner if self.lean_step else super().get_default_learner_class()


class LeanDQN(LeanReplayStep, DQN):
    """RLlib's DQN with the lean off-policy training step (:mod:`harness.rl.lean_replay`)."""

    @classmethod
    def get_default_config(cls) -> LeanDQNConfig:
        return LeanDQNConfig()
