"""DQN (``--algo dqn``: the paper's MiniGrid and BabyAI table) and Rainbow (``--algo rainbow``:
its XLand-MiniGrid table), both on the lean off-policy step (:mod:`harness.rl.lean_dqn`).

- The paper's "train frequency 4, batch 32" is one update of 32 transitions per 4 env steps: in
  RLlib that is ``training_intensity = 32 / 4 = 8`` replayed transitions per sampled one.
- Exploration fraction f with final epsilon e becomes the schedule [[0, 1.0], [f * T, e]].
- Rainbow's noisy nets do not exist on RLlib's new stack (``noisy=True`` is silently ignored,
  docs/facts.md), so Rainbow keeps the table's epsilon-greedy exploration; its other parts
  (n-step 3, prioritized replay alpha 0.5 / beta0 0.4, 51 atoms on [-10, 10], dueling, double
  Q) are RLlib's.
"""

from __future__ import annotations

from typing import Any, Mapping

from .base import CRM_MIX, NO_INTRINSIC, REPLAY_BOUNDS, Algorithm, intrinsic, one_core, register

#: On a compiled vector env (XLand): sub-envs (rounded up to a multiple of the tasks) and steps
#: of each per training step. 80 x 4 gives 320 env steps, then 80 updates, per training step,
#: and keeps the sampling's fixed cost per vector step (RLlib's runner, the module's forward)
#: near 0.2 ms per env step (benchmarks/rainbow_profile.py).
VECTOR_REPLAY_ENVS, VECTOR_REPLAY_STEPS = 80, 4


@register
class DQN(Algorithm):
    name, title = "dqn", "DQN"
    presets = {
        "dqn": {  # Table: DQN hyperparameters, all MiniGrid and BabyAI experiments
            "total_timesteps": 10_000_000,
            "lr": 1e-4,
            "buffer_size": 1_000_000,
            "learning_starts": 80_000,
            "batch_size": 32,
            "gamma": 0.99,
            "target_update_freq": 2_500,
            "tau": 1.0,
            "train_freq": 4,
            "epsilon_start": 1.0,
            "epsilon_end": 0.01,
            "exploration_fraction": 0.35,
            "double_q": False,
            "n_step": 1,  # the table sets none: one-step targets, as CleanRL's dqn.py
            **NO_INTRINSIC,
            **CRM_MIX,
        },
    }
    bounds = {
        **REPLAY_BOUNDS,
        "target_update_freq": (1, 2**62),
        "train_freq": (1, 2**40),
        "epsilon_start": (0, 1),
        "epsilon_end": (0, 1),
        "exploration_fraction": (0, 1),
        # a distribution of 10**9 atoms would build a module of tens of GB before
        # any weight of a submission is checked
        "atoms": (1, 1001),
        "n_step": (1, 1000),
        "per_alpha": (0, 10),
        "per_beta0": (0, 1),
        "v_min": (-1e9, 1e9),
        "v_max": (-1e9, 1e9),
    }
    q_learner = replays = True
    prioritized = False  # Rainbow's replay; dueling heads and a distribution go with it

    def rllib_config(self, preset: str, p: Mapping[str, Any], total: int):
        from harness.rl.lean_dqn import LeanDQNConfig

        buffer = (
            {
                "type": "PrioritizedEpisodeReplayBuffer",
                "capacity": p["buffer_size"],
                "alpha": p["per_alpha"],
                "beta": p["per_beta0"],
            }
            if self.prioritized
            else {"type": "EpisodeReplayBuffer", "capacity": p["buffer_size"]}
        )
        # 8 envs x 8 steps, then 16 updates: the table's ratio, with one training step (and,
        # with a remote runner, one round trip) per 64 env steps instead of per 4. Measured
        # in benchmarks/train_throughput.py: 1.25-1.4x the loop at 64 steps, ~1.0x at 32.
        config = (
            LeanDQNConfig()
            .lean(total_timesteps=total, **intrinsic(p))
            .env_runners(num_envs_per_env_runner=8, rollout_fragment_length=8)
        )
        epsilon = [
            [0, p["epsilon_start"]],
            [int(p["exploration_fraction"] * total), p["epsilon_end"]],
        ]
        return config.training(
            lr=p["lr"],
            gamma=p["gamma"],
            train_batch_size_per_learner=p["batch_size"],
            training_intensity=p["batch_size"] / p["train_freq"],
            num_steps_sampled_before_learning_starts=p["learning_starts"],
            target_network_update_freq=p["target_update_freq"],
            tau=p.get("tau", 1.0),
            grad_clip=None,  # the tables clip no gradients (RLlib's DQN default clips at 40)
            replay_buffer_config=buffer,
            epsilon=epsilon,
            double_q=p.get("double_q", True),
            dueling=self.prioritized,
            noisy=False,
            n_step=p.get("n_step", 1),
            num_atoms=p.get("atoms", 1),
            v_min=p.get("v_min", -10.0),
            v_max=p.get("v_max", 10.0),
        )

    def catalog(self) -> type:
        from harness.rl.catalogs import ProductDQNCatalog

        return ProductDQNCatalog

    def default_env_runners(self, vectorized: bool) -> int:
        """One remote runner on envs stepped one by one in Python (MiniGrid), where a second
        core exists: the lean step then samples while it learns
        (benchmarks/train_throughput.py). On a compiled vector env (XLand) a sample costs
        little beside the updates, and a sampling process on the second core slowed the
        learner beside it (Rainbow on xland-10: 300 env steps/s with a remote runner, 332 in
        one process), so the run keeps to one process and one core."""
        return 0 if vectorized or one_core() else 1

    def runner_settings(self, config, vectorized: bool) -> dict[str, Any]:
        if not vectorized:
            return super().runner_settings(config, vectorized)
        return {
            "num_envs_per_env_runner": VECTOR_REPLAY_ENVS,
            "rollout_fragment_length": max(VECTOR_REPLAY_STEPS, config.n_step),
        }


@register
class Rainbow(DQN):
    name, title = "rainbow", "Rainbow DQN"
    presets = {
        "rainbow": {  # Table: Rainbow DQN hyperparameters, XLand-MiniGrid
            "total_timesteps": 5_000_000,
            "lr": 6.25e-5,
            "buffer_size": 1_000_000,
            "learning_starts": 80_000,
            "batch_size": 32,
            "gamma": 0.99,
            "target_update_freq": 5_000,
            "train_freq": 4,
            "epsilon_start": 1.0,
            "epsilon_end": 0.05,
            "exploration_fraction": 0.1,
            "n_step": 3,
            "per_alpha": 0.5,
            "per_beta0": 0.4,
            "atoms": 51,
            "v_min": -10.0,
            "v_max": 10.0,
            **NO_INTRINSIC,
            **CRM_MIX,
        },
    }
    unsupported = ("noisy nets (not on RLlib's new API stack)",)
    uniform_replay = False
    prioritized = True
