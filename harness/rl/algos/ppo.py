"""PPO (``--algo ppo``): the paper's Craftium table, and ``ppo-xland``, xland-minigrid's own
baseline settings for XLand (``Family.presets``), with the same keys. Both run the lean PPO
step (:mod:`harness.rl.lean_ppo`).

- Learning-rate annealing becomes a linear ``lr`` schedule to 0 over the run, and value-loss
  clipping RLlib's ``vf_clip_param``.
- Its batch is one rollout of every env (envs x rollout steps), cut into ``num_minibatches``.
"""

from __future__ import annotations

from typing import Any, Mapping

from .base import NO_INTRINSIC, Algorithm, PresetError, intrinsic, register

_COMMON = {
    "max_grad_norm": 0.5,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_vloss": True,
    "norm_adv": True,
    "ent_coef": 0.01,
    "vf_coef": 0.5,
    "share_encoder": False,
    "head_hidden": 0,
    "memory": 0,
    "latent": 256,
    **NO_INTRINSIC,
}
#: The module's shape: another value makes a module that never resumes this one's checkpoint,
#: so another run folder (key -> the folder suffix's tag).
SHAPE_TAGS = {"memory": "gru", "latent": "latent"}
# PPO on MiniGrid in `harness run`: the paper's table with a larger step size and more envs.
# PPO on XLand: ppo-xland with 2 epochs, which solved more of xland-10 per env step than 1
# epoch (evaluated IQM 0.20 at 3M steps against 0.09 at 4M) and than 256 envs (0.16 at 3M),
# and a GRU of 128 over fused features of 128: xland-10's success IQM 0.42 at 2.3M steps
# against the feed-forward module's 0.27, at about 0.78 of its speed (docs/run.md).
_XLAND_MEMORY = {"memory": 128, "latent": 128}


@register
class PPO(Algorithm):
    name, title = "ppo", "PPO"
    presets = {
        "ppo": {  # Table: PPO hyperparameters (the paper's Craftium runs)
            "total_timesteps": 10_000_000,
            "num_envs": 4,
            "rollout_steps": 128,
            "num_minibatches": 4,
            "update_epochs": 4,
            "lr": 5e-5,
            "anneal_lr": True,
            "clip_coef": 0.1,
            # not the table's: torch's threads in the training step (one: runs side by side
            # and CI's two workers share 2 cores; --hp torch_threads=2 makes a lone Craftax
            # run 1.3x faster here, benchmarks/train_throughput.py --part craftax)
            "torch_threads": 1,
            # not the table's: torch's threads in sampling's forward passes (0: torch_threads).
            # One: a forward over a few hundred rows gains nothing from a second thread, whose
            # spinning between calls takes a core from the JAX env step (Craftax, 256 envs x
            # 32 steps, torch_threads 2: 3,700-3,850 env steps/s with one, 2,900-3,050 with two)
            "sample_threads": 1,
            **_COMMON,
        },
        # From xland-minigrid's own baseline (training/train_single_task.py: 8,192 envs x 16
        # steps, 1 epoch, 16 minibatches, lr 1e-3 annealed, clip 0.2, entropy 0.01, value
        # coefficient 0.5, grad norm 0.5). One change for a CPU: 1,024 envs, not 8,192.
        # torch_threads: torch's threads in the training step (sampling's forward passes and
        # the updates; the JAX env step between them has its own pool). share_encoder: actor
        # and critic read one encoder, as upstream's ActorCriticRNN does; it halves every
        # update's cost (17-19k env steps/s against 11.4k), but learned xland-10 more slowly
        # per env step (evaluated IQM 0.07 against 0.15 at 4M steps, 2 epochs, seed 0; with
        # head_hidden 256 also 0.07), so the default keeps RLlib's two encoders. head_hidden:
        # units of one tanh layer in each of the policy and value heads (0: linear heads;
        # upstream has 256). memory: GRU units after each encoder (0: feed-forward;
        # upstream's GRU has 1,024; it needs the lean PPO step, encoders.py). latent: width
        # of the encoder's fused features (what the GRU, or the heads without one, read).
        "ppo-xland": {
            "total_timesteps": 10_000_000,
            "num_envs": 1024,
            "rollout_steps": 16,
            "num_minibatches": 16,
            "update_epochs": 1,
            "lr": 1e-3,
            "anneal_lr": True,
            "clip_coef": 0.2,
            "torch_threads": 2,
            # XLand's CNN over 1,024 rows does gain from two (xland-10: 11.4-12.6k env steps/s
            # against 10.2-11.1k with one)
            "sample_threads": 0,
            **_COMMON,
        },
    }
    bounds = {
        "num_envs": (1, 1 << 16),
        "rollout_steps": (1, 1 << 16),
        "num_minibatches": (1, 1 << 12),
        "update_epochs": (1, 1000),
        "torch_threads": (0, 512),
        "sample_threads": (0, 512),
        "head_hidden": (0, 4096),
        "memory": (0, 4096),
        "latent": (1, 4096),
        "gae_lambda": (0, 1),
        "clip_coef": (0, 100),
        "max_grad_norm": (0, 1e9),
        "ent_coef": (0, 1e3),
        "vf_coef": (0, 1e3),
    }
    recurrent = True
    budget_hp = {
        # 8 envs (XLand: the next multiple of the task count) live 400+ steps each in a smoke
        # run's 4k, past a 9x9 episode's 243: episodes end, a curve shows
        "smoke": {
            "ppo": {"lr": 3e-4, "num_envs": 8, "rollout_steps": 32},
            "ppo-xland": {"num_envs": 8, "rollout_steps": 32, **_XLAND_MEMORY},
        },
        "small": {
            "ppo": {"lr": 3e-4, "num_envs": 16, "rollout_steps": 64},
            "ppo-xland": {"update_epochs": 2, **_XLAND_MEMORY},
        },
    }

    def rllib_config(self, preset: str, p: Mapping[str, Any], total: int):
        from harness.rl.lean_ppo import LeanPPOConfig

        batch = p["num_envs"] * p["rollout_steps"]
        if p["num_minibatches"] > batch:
            raise PresetError(
                f"preset {preset}: num_minibatches = {p['num_minibatches']} is "
                f"more than the batch (num_envs x rollout_steps = {batch})"
            )
        lr = [[0, p["lr"]], [total, 0.0]] if p["anneal_lr"] else p["lr"]
        return (
            LeanPPOConfig()
            .lean(
                torch_threads=p["torch_threads"], sample_threads=p["sample_threads"], **intrinsic(p)
            )
            .env_runners(
                num_envs_per_env_runner=p["num_envs"], rollout_fragment_length=p["rollout_steps"]
            )
            .rl_module(
                model_config={
                    "vf_share_layers": bool(p["share_encoder"]),
                    "head_fcnet_hiddens": [p["head_hidden"]] if p["head_hidden"] else [],
                    "head_fcnet_activation": "tanh",
                    "memory": p["memory"],
                    "latent_dim": p["latent"],
                }
            )
            .training(
                lr=lr,
                gamma=p["gamma"],
                lambda_=p["gae_lambda"],
                clip_param=p["clip_coef"],
                entropy_coeff=p["ent_coef"],
                vf_loss_coeff=p["vf_coef"],
                grad_clip=p["max_grad_norm"],
                grad_clip_by="global_norm",
                num_epochs=p["update_epochs"],
                train_batch_size_per_learner=batch,
                minibatch_size=batch // p["num_minibatches"],
                vf_clip_param=10.0 if p["clip_vloss"] else float("inf"),
            )
        )

    def catalog(self) -> type:
        from harness.rl.catalogs import ProductPPOCatalog

        return ProductPPOCatalog

    def fit_batch(self, config, num_envs: int) -> str | None:
        """The batch stays one rollout of every env, and the minibatch count stays too."""
        if num_envs == config.num_envs_per_env_runner:
            return None
        minibatches = config.train_batch_size_per_learner // config.minibatch_size
        batch = num_envs * config.rollout_fragment_length
        if minibatches > batch:
            return (
                f"--num-envs {num_envs}: a batch of {batch} steps cannot make "
                f"{minibatches} minibatches; give more envs or fewer minibatches"
            )
        config.training(train_batch_size_per_learner=batch, minibatch_size=batch // minibatches)
        return None

    def folder_suffix(self, overrides: Mapping[str, Any]) -> str:
        """Another bonus, and a module of another shape (a recurrent one, or fused features of
        another width). Only a number names a suffix; a bad value fails in presets, which
        names the key."""
        out = super().folder_suffix(overrides)
        for key, tag in SHAPE_TAGS.items():
            default = self.presets[self.name][key]
            value = str(overrides.get(key, default)).strip()
            if value.isdigit() and int(value) != default:
                out += f"-{tag}{int(value)}"
        return out
