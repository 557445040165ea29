"""SAC (``--algo sac``: the paper's Meta-World table) on the lean off-policy step, with the two
rows RLlib lacks, delayed policy updates and an RND bonus (:mod:`harness.rl.lean_sac`)."""

from __future__ import annotations

from typing import Any, Mapping

from .base import CRM_MIX, REPLAY_BOUNDS, Algorithm, intrinsic, register


@register
class SAC(Algorithm):
    name, title = "sac", "SAC"
    presets = {
        "sac": {  # Table: SAC hyperparameters, Meta-World
            "total_timesteps": 15_000_000,
            "lr": 3e-4,
            "buffer_size": 1_000_000,
            "learning_starts": 5_000,
            "batch_size": 512,
            "gamma": 0.99,
            "tau": 0.005,
            "policy_frequency": 2,
            "critic_frequency": 1,
            "intrinsic_reward": "rnd",
            "intrinsic_coef": 0.01,
            "intrinsic_decay": 0.0,
            **CRM_MIX,
        },
    }
    bounds = {**REPLAY_BOUNDS, "policy_frequency": (1, 1000), "critic_frequency": (1, 1000)}
    replays = True

    def rllib_config(self, preset: str, p: Mapping[str, Any], total: int):
        from harness.rl.lean_sac import LeanSACConfig

        return (
            LeanSACConfig()
            .lean(total_timesteps=total, **intrinsic(p))
            .delay(p["policy_frequency"])
            .training(
                actor_lr=p["lr"],
                critic_lr=p["lr"],
                alpha_lr=p["lr"],
                gamma=p["gamma"],
                tau=p["tau"],
                train_batch_size_per_learner=p["batch_size"],
                # one critic update of batch_size transitions every critic_frequency env steps
                training_intensity=p["batch_size"] / p["critic_frequency"],
                num_steps_sampled_before_learning_starts=p["learning_starts"],
                replay_buffer_config={"type": "EpisodeReplayBuffer", "capacity": p["buffer_size"]},
            )
        )

    def catalog(self) -> type:
        from harness.rl.catalogs import ProductSACCatalog

        return ProductSACCatalog
