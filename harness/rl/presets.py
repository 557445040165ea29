"""The paper's hyperparameter tables (appendix, Hyperparameters) as named presets, and their
translation into RLlib 2.61 (new API stack) configs.

- ``dqn`` (MiniGrid / BabyAI), ``rainbow`` (XLand-MiniGrid), ``ppo`` (the paper's Craftium
  table), ``sac`` (Meta-World): the values exactly as printed.
- The paper's "train frequency 4, batch 32" is one update of 32 transitions per 4 env steps: in
  RLlib that is ``training_intensity = 32 / 4 = 8`` replayed transitions per sampled one.
- Exploration fraction f with final epsilon e becomes the schedule [[0, 1.0], [f * T, e]].
- Rainbow's noisy nets do not exist on RLlib's new stack (``noisy=True`` is silently ignored,
  docs/facts.md), so the ``rainbow`` preset keeps the table's epsilon-greedy exploration; its other
  parts (n-step 3, prioritized replay alpha 0.5 / beta0 0.4, 51 atoms on [-10, 10], dueling,
  double Q) are RLlib's.
- PPO's learning-rate annealing becomes a linear ``lr`` schedule to 0 over the run, and its
  value-loss clipping RLlib's ``vf_clip_param``. ``ppo-xland`` is not the paper's: PPO on
  XLand takes xland-minigrid's own baseline settings (``Family.presets``), with the same keys.
  Both run the lean PPO step (:mod:`harness.rl.lean_ppo`).
- Every preset has ``intrinsic_reward`` (none, icm, rnd or disagreement:
  :mod:`harness.rl.intrinsic`) and ``intrinsic_coef``; only the SAC table names one (RND,
  0.01). ``--intrinsic`` and ``--intrinsic-coef`` override them.
- SAC's delayed policy updates (the policy and the temperature step on every
  ``policy_frequency``-th critic update) and its RND reward run in the harness's SAC learner
  (:mod:`harness.rl.lean_sac`).
"""

from __future__ import annotations

import math

from typing import Any, Mapping

from harness import families
from harness.errors import HarnessError

#: What ``--intrinsic`` takes (harness.rl.intrinsic: the exploration bonus).
INTRINSICS = ("none", "icm", "rnd", "disagreement")
#: The algorithms ``--algo`` takes; each is also the name of its paper preset.
ALGOS = ("dqn", "rainbow", "ppo", "sac")

#: The tables without an exploration bonus; the coefficient is the SAC table's, for --intrinsic.
#: intrinsic_decay: the bonus's weight shrinks by this factor per learning call (0: never).
NO_INTRINSIC = {"intrinsic_reward": "none", "intrinsic_coef": 0.01, "intrinsic_decay": 0.0}
#: The replaying learners' counterfactual mix (with --crm): the fraction of each batch drawn at
#: the machine state the agent was in, the rest uniformly over (transition, state) pairs. 0 is
#: uniform CRM as Toro Icarte et al. define it (harness.rl.crm); it needs uniform replay, so
#: Rainbow keeps 0.
#: crm_consistent: counterfactuals start only from the machine states the labels of s leave
#: at rest (harness.rl.crm: the states the agent could be in at s); False is uniform CRM
#: (Toro Icarte et al.).
CRM_MIX = {"crm_real": 0.0, "crm_consistent": False}

PRESETS: dict[str, dict[str, Any]] = {
    "dqn": {  # Table: DQN hyperparameters, all MiniGrid and BabyAI experiments
        "total_timesteps": 10_000_000, "lr": 1e-4, "buffer_size": 1_000_000,
        "learning_starts": 80_000, "batch_size": 32, "gamma": 0.99,
        "target_update_freq": 2_500, "tau": 1.0, "train_freq": 4, "epsilon_start": 1.0,
        "epsilon_end": 0.01, "exploration_fraction": 0.35, "double_q": False,
        **NO_INTRINSIC, **CRM_MIX,
    },
    "rainbow": {  # Table: Rainbow DQN hyperparameters, XLand-MiniGrid
        "total_timesteps": 5_000_000, "lr": 6.25e-5, "buffer_size": 1_000_000,
        "learning_starts": 80_000, "batch_size": 32, "gamma": 0.99,
        "target_update_freq": 5_000, "train_freq": 4, "epsilon_start": 1.0,
        "epsilon_end": 0.05, "exploration_fraction": 0.1, "n_step": 3, "per_alpha": 0.5,
        "per_beta0": 0.4, "atoms": 51, "v_min": -10.0, "v_max": 10.0, **NO_INTRINSIC,
        **CRM_MIX,
    },
    "ppo": {  # Table: PPO hyperparameters (the paper's Craftium runs)
        "total_timesteps": 10_000_000, "num_envs": 4, "rollout_steps": 128,
        "num_minibatches": 4, "update_epochs": 4, "lr": 5e-5, "anneal_lr": True,
        "max_grad_norm": 0.5, "gamma": 0.99, "gae_lambda": 0.95, "clip_coef": 0.1,
        "clip_vloss": True, "norm_adv": True, "ent_coef": 0.01, "vf_coef": 0.5,
        # not the table's: torch's threads in the training step (one: runs side by side and
        # CI's two workers share 2 cores; --hp torch_threads=2 makes a lone Craftax run 1.3x
        # faster here, benchmarks/train_throughput.py --part craftax)
        "torch_threads": 1, "share_encoder": False, "head_hidden": 0, "memory": 0, "latent": 256,
        **NO_INTRINSIC,
    },
    # PPO on XLand-MiniGrid, from xland-minigrid's own baseline (training/train_single_task.py:
    # 8,192 envs x 16 steps, 1 epoch, 16 minibatches, lr 1e-3 annealed, clip 0.2, entropy
    # 0.01, value coefficient 0.5, grad norm 0.5). One change for a CPU: 1,024 envs, not 8,192.
    # torch_threads: torch's threads in the training step (sampling's forward passes and the
    # updates; the JAX env step between them has its own pool). share_encoder: actor and
    # critic read one encoder, as upstream's ActorCriticRNN does; it halves every update's
    # cost (17-19k env steps/s against 11.4k), but learned xland-10 more slowly per env step
    # (evaluated IQM 0.07 against 0.15 at 4M steps, 2 epochs, seed 0; with head_hidden 256
    # also 0.07), so the default keeps RLlib's two encoders. head_hidden: units of one tanh
    # layer in each of the policy and value heads (0: linear heads; upstream has 256).
    # memory: GRU units after each encoder (0: feed-forward; upstream's GRU has 1,024; it
    # needs the lean PPO step, encoders.py). latent: width of the encoder's fused features
    # (what the GRU, or the heads without one, read).
    "ppo-xland": {
        "total_timesteps": 10_000_000, "num_envs": 1024, "rollout_steps": 16,
        "num_minibatches": 16, "update_epochs": 1, "lr": 1e-3, "anneal_lr": True,
        "max_grad_norm": 0.5, "gamma": 0.99, "gae_lambda": 0.95, "clip_coef": 0.2,
        "clip_vloss": True, "norm_adv": True, "ent_coef": 0.01, "vf_coef": 0.5,
        "torch_threads": 2, "share_encoder": False, "head_hidden": 0, "memory": 0, "latent": 256,
        **NO_INTRINSIC,
    },
    "sac": {  # Table: SAC hyperparameters, Meta-World
        "total_timesteps": 15_000_000, "lr": 3e-4, "buffer_size": 1_000_000,
        "learning_starts": 5_000, "batch_size": 512, "gamma": 0.99, "tau": 0.005,
        "policy_frequency": 2, "critic_frequency": 1, "intrinsic_reward": "rnd",
        "intrinsic_coef": 0.01, "intrinsic_decay": 0.0, **CRM_MIX,
    },
}
UNSUPPORTED = {"rainbow": ["noisy nets (not on RLlib's new API stack)"]}
#: Hyperparameters that take one of a few words.
CHOICES = {"intrinsic_reward": INTRINSICS}


#: Bounds of the sizes a spec may ask for (a submission's policy.json is untrusted: 10**9
#: atoms would build a module of tens of GB before any weight is checked).
BOUNDS: dict[str, tuple[float, float]] = {
    "atoms": (1, 1001), "num_envs": (1, 1 << 16), "rollout_steps": (1, 1 << 16),
    "num_minibatches": (1, 1 << 12), "update_epochs": (1, 1000), "batch_size": (1, 1 << 16),
    "buffer_size": (1, 1 << 27), "n_step": (1, 1000), "torch_threads": (0, 512),
    "head_hidden": (0, 4096), "memory": (0, 4096), "latent": (1, 4096),
    "policy_frequency": (1, 1000),
    "intrinsic_coef": (0, 1e6),
    "intrinsic_decay": (0, 0.999999), "crm_real": (0, 1),
    # Rates and fractions: a negative or zero learning rate trains nothing (or ascends), a
    # discount past 1 diverges; and a step count past 2**62 is no budget.
    "lr": (1e-12, 10), "gamma": (0, 1), "gae_lambda": (0, 1), "tau": (0, 1),
    "epsilon_start": (0, 1), "epsilon_end": (0, 1), "exploration_fraction": (0, 1),
    "per_alpha": (0, 10), "per_beta0": (0, 1), "clip_coef": (0, 100),
    "max_grad_norm": (0, 1e9), "ent_coef": (0, 1e3), "vf_coef": (0, 1e3),
    "v_min": (-1e9, 1e9), "v_max": (-1e9, 1e9), "total_timesteps": (1, 2**62),
    "learning_starts": (0, 2**62), "target_update_freq": (1, 2**62), "train_freq": (1, 2**40),
    "critic_frequency": (1, 1000),
}
BOOL_WORDS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def bool_word(value: Any) -> bool | None:
    """``value`` as a bool: itself, or one of :data:`BOOL_WORDS` ("--hp x=false" arrives as
    a string, and bool("false") is True); None for anything else."""
    return value if isinstance(value, bool) else BOOL_WORDS.get(str(value).strip().lower())


class PresetError(HarnessError, ValueError):
    pass


def presets_of(algo: str) -> tuple[str, ...]:
    """The presets an algo's modules may be built from (its own, and per-family ones)."""
    return tuple(dict.fromkeys(f.preset(algo) for f in families.all_families()))


def preset(name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The named preset with ``overrides`` (from the CLI or a YAML file) applied; an override
    of a key the preset does not have is an error naming it."""
    if name not in PRESETS:
        raise PresetError(f"unknown preset {name!r}; use {', '.join(PRESETS)}")
    out = dict(PRESETS[name])
    for key, value in (overrides or {}).items():
        if key not in out:
            raise PresetError(f"preset {name}: no hyperparameter {key!r}; it has "
                              f"{', '.join(sorted(out))}")
        kind = type(out[key])
        if kind is bool:
            word = bool_word(value)
            if word is None:
                raise PresetError(f"preset {name}: {key} must be true or false, not {value!r}")
            value = word
        elif key in CHOICES:
            value = str(value).strip().lower()
            if value not in CHOICES[key]:
                raise PresetError(f"preset {name}: {key} must be one of "
                                  f"{', '.join(CHOICES[key])}, not {value!r}")
        elif kind in (int, float):
            try:
                number = float(value)
                if not math.isfinite(number) or isinstance(value, bool):
                    raise ValueError("not finite")
                value = int(number) if kind is int else number
                if kind is int and value != number:
                    raise ValueError("not whole")
            except (TypeError, ValueError, OverflowError):
                raise PresetError(f"preset {name}: {key} must be a finite "
                                  f"{'whole number' if kind is int else 'number'}, not "
                                  f"{value!r}") from None
        if key in BOUNDS and not BOUNDS[key][0] <= value <= BOUNDS[key][1]:
            low, high = BOUNDS[key]
            raise PresetError(f"preset {name}: {key} = {value!r} is out of bounds "
                              f"[{low:g}, {high:g}]")
        out[key] = value
    return out


def _epsilon(p: dict, total: int) -> list[list[float]]:
    return [[0, p["epsilon_start"]], [int(p["exploration_fraction"] * total), p["epsilon_end"]]]


def _intrinsic(p: dict) -> dict[str, Any]:
    return {"intrinsic_reward": p["intrinsic_reward"], "intrinsic_coef": p["intrinsic_coef"],
            "intrinsic_decay": p["intrinsic_decay"]}


def rllib_config(name: str, total_timesteps: int | None = None,
                 overrides: Mapping[str, Any] | None = None):
    """An RLlib AlgorithmConfig (no env, no module yet) carrying the preset's values."""
    p = preset(name, overrides)
    total = int(total_timesteps or p["total_timesteps"])
    if name in ("dqn", "rainbow"):
        from .lean_dqn import LeanDQNConfig

        rainbow = name == "rainbow"
        buffer = ({"type": "PrioritizedEpisodeReplayBuffer", "capacity": p["buffer_size"],
                   "alpha": p["per_alpha"], "beta": p["per_beta0"]} if rainbow else
                  {"type": "EpisodeReplayBuffer", "capacity": p["buffer_size"]})
        # 8 envs x 8 steps, then 16 updates: the table's ratio, with one training step (and,
        # with a remote runner, one round trip) per 64 env steps instead of per 4. Measured
        # in benchmarks/train_throughput.py: 1.25-1.4x the loop at 64 steps, ~1.0x at 32.
        config = LeanDQNConfig().lean(total_timesteps=total, **_intrinsic(p)).env_runners(
            num_envs_per_env_runner=8, rollout_fragment_length=8)
        return config.training(
            lr=p["lr"], gamma=p["gamma"], train_batch_size_per_learner=p["batch_size"],
            training_intensity=p["batch_size"] / p["train_freq"],
            num_steps_sampled_before_learning_starts=p["learning_starts"],
            target_network_update_freq=p["target_update_freq"], tau=p.get("tau", 1.0),
            grad_clip=None,  # the tables clip no gradients (RLlib's DQN default clips at 40)
            replay_buffer_config=buffer, epsilon=_epsilon(p, total),
            double_q=p.get("double_q", True), dueling=rainbow, noisy=False,
            n_step=p.get("n_step", 1), num_atoms=p.get("atoms", 1),
            v_min=p.get("v_min", -10.0), v_max=p.get("v_max", 10.0))
    if name in ("ppo", "ppo-xland"):
        from .lean_ppo import LeanPPOConfig

        batch = p["num_envs"] * p["rollout_steps"]
        if p["num_minibatches"] > batch:
            raise PresetError(f"preset {name}: num_minibatches = {p['num_minibatches']} is more "
                              f"than the batch (num_envs x rollout_steps = {batch})")
        lr = [[0, p["lr"]], [total, 0.0]] if p["anneal_lr"] else p["lr"]
        return (LeanPPOConfig().lean(torch_threads=p["torch_threads"], **_intrinsic(p))
                .env_runners(num_envs_per_env_runner=p["num_envs"],
                             rollout_fragment_length=p["rollout_steps"])
                .rl_module(model_config={
                    "vf_share_layers": bool(p["share_encoder"]),
                    "head_fcnet_hiddens": [p["head_hidden"]] if p["head_hidden"] else [],
                    "head_fcnet_activation": "tanh", "memory": p["memory"],
                    "latent_dim": p["latent"]})
                .training(lr=lr, gamma=p["gamma"], lambda_=p["gae_lambda"],
                          clip_param=p["clip_coef"], entropy_coeff=p["ent_coef"],
                          vf_loss_coeff=p["vf_coef"], grad_clip=p["max_grad_norm"],
                          grad_clip_by="global_norm", num_epochs=p["update_epochs"],
                          train_batch_size_per_learner=batch,
                          minibatch_size=batch // p["num_minibatches"],
                          vf_clip_param=10.0 if p["clip_vloss"] else float("inf")))
    from .lean_sac import LeanSACConfig

    return LeanSACConfig().lean(total_timesteps=total, **_intrinsic(p)).delay(
        p["policy_frequency"]).training(
        actor_lr=p["lr"], critic_lr=p["lr"], alpha_lr=p["lr"], gamma=p["gamma"],
        tau=p["tau"], train_batch_size_per_learner=p["batch_size"],
        # one critic update of batch_size transitions every critic_frequency env steps
        training_intensity=p["batch_size"] / p["critic_frequency"],
        num_steps_sampled_before_learning_starts=p["learning_starts"],
        replay_buffer_config={"type": "EpisodeReplayBuffer", "capacity": p["buffer_size"]})
