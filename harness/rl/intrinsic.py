"""Intrinsic exploration rewards: ICM, RND and Disagreement (``harness train --intrinsic``).

The paper's exploration baselines (DQN + ICM, RND, Disagreement on MiniGrid; SAC + RND on
Meta-World) came from RLeXplore. Its package on PyPI (``rllte-core`` 1.0.1) pins
huggingface-hub 0.14, matplotlib 3.6 and torchvision, none of which installs beside this
harness's transformers and torch, so the three are written here, each from its paper:

- **ICM** (Pathak et al. 2017): an encoder phi, an inverse model g(phi(s), phi(s')) -> a and a
  forward model f(phi(s), a) -> phi(s'). r = 1/2 ||f(phi(s), a) - phi(s')||^2; the loss is
  (1 - beta) L_inverse + beta L_forward with beta = 0.2, the paper's value.
- **RND** (Burda et al. 2018): a fixed random target net and a trained predictor of it.
  r = ||predictor(s') - target(s')||^2, on observations normalised by their running mean and
  sd and clipped to [-5, 5], as the paper does.
- **Disagreement** (Pathak et al. 2019): an ensemble of K = 5 forward models on fixed random
  features phi; r = the variance across the ensemble of the predicted phi(s'), averaged over
  features. Each member learns on its own random half of every batch, so the members stay
  apart where data is scarce.

Every reward is divided by the running sd of the raw rewards seen so far (RLeXplore's default
"rms" normalisation, which the paper's runs used), then scaled by a weight: ``coef`` x
(1 - ``decay``)^n at the n-th learning call (RLeXplore's beta and kappa; its default, and
this one's, is no decay). Normalised to unit sd, an undecayed bonus never fades, and on a
task that pays once and ends the episode a bonus on every step can pay the agent more for
staying out of the goal than for reaching it; a decay lets the bonus steer early exploration
and leaves the env's reward to decide later. Each call to
:meth:`IntrinsicReward.bonus` also takes one Adam step of the module's loss on the same batch,
so a state grows less novel as it is seen again.

The module sees the env observation only (the ``obs`` part of the product observation, not
z_u), as a flat float vector through a 2-layer MLP, and one-hot actions for a discrete action
space. Its weights are not part of an RLlib checkpoint: a resumed run starts them afresh.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from harness.errors import HarnessError
LATENT, HIDDEN, LR = 128, 256, 1e-3
ICM_BETA = 0.2  # Pathak et al. 2017: the forward loss's weight against the inverse loss
ENSEMBLE = 5  # Pathak et al. 2019
OBS_CLIP = 5.0  # Burda et al. 2018


class IntrinsicError(HarnessError, ValueError):
    pass


def _mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, n_out))


class RunningMeanStd(nn.Module):
    """Mean and variance of everything seen, merged batch by batch (Chan et al.)."""

    def __init__(self, shape: tuple[int, ...] = ()):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    def update(self, x: torch.Tensor) -> None:
        x = x.detach().to(torch.float64)
        n = x.shape[0]
        mean, var = x.mean(0), x.var(0, unbiased=False)
        delta, total = mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + var * n + delta ** 2 * self.count * n / total)
                       / total)
        self.count.fill_(float(total))

    @property
    def std(self) -> torch.Tensor:
        return self.var.sqrt().clamp_min(1e-8)


class IntrinsicReward(nn.Module):
    """One intrinsic-reward module; subclasses give :meth:`raw` (the paper's formula, no
    gradients) and :meth:`loss`."""

    name = ""
    normalize_obs = False

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, coef: float,
                 seed: int = 0, device: str | torch.device = "cpu", decay: float = 0.0):
        super().__init__()
        space = observation_space["obs"] if isinstance(observation_space, gym.spaces.Dict) \
            else observation_space
        if not isinstance(space, gym.spaces.Box):
            raise IntrinsicError(f"--intrinsic {self.name}: needs a Box observation, "
                                 f"not {space}")
        if isinstance(action_space, gym.spaces.Discrete):
            self.n_actions, self.discrete = int(action_space.n), True
        elif isinstance(action_space, gym.spaces.Box):
            self.n_actions, self.discrete = int(np.prod(action_space.shape)), False
        else:
            raise IntrinsicError(f"--intrinsic {self.name}: needs a Discrete or Box action "
                                 f"space, not {action_space}")
        self.obs_dim, self.coef, self.decay = int(np.prod(space.shape)), float(coef), float(decay)
        self.calls = 0  # learning calls so far: the decay's clock
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # the module's weights follow the run's seed
        try:
            self.build()
        finally:
            torch.random.set_rng_state(generator_state)
        self.obs_rms = RunningMeanStd((self.obs_dim,))
        self.reward_rms = RunningMeanStd()
        self.to(device)
        self.device = torch.device(device)
        self.optimizer = torch.optim.Adam([p for p in self.parameters() if p.requires_grad],
                                          lr=LR)
        self.rng = torch.Generator(device="cpu").manual_seed(seed)

    def build(self) -> None:
        raise NotImplementedError

    # -- inputs
    def observations(self, obs) -> torch.Tensor:
        """``obs`` (array or tensor, product dict or plain) as flat floats, normalised and
        clipped where the method's paper does so."""
        x = _flat(obs, self.device)
        if self.normalize_obs:
            x = ((x - self.obs_rms.mean.float()) / self.obs_rms.std.float()).clamp(-OBS_CLIP,
                                                                                  OBS_CLIP)
        return x

    def actions(self, actions) -> torch.Tensor:
        a = torch.as_tensor(np.asarray(actions) if not torch.is_tensor(actions) else actions,
                            device=self.device)
        if self.discrete:
            return F.one_hot(a.long().reshape(-1), self.n_actions).float()
        return a.reshape(len(a), -1).float()

    # -- the method
    def raw(self, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor
            ) -> torch.Tensor:
        raise NotImplementedError

    def loss(self, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor
             ) -> torch.Tensor:
        raise NotImplementedError

    @property
    def weight(self) -> float:
        """The bonus's weight now: ``coef`` x (1 - ``decay``)^calls."""
        return self.coef * (1.0 - self.decay) ** self.calls

    def bonus(self, obs, actions, next_obs, learn: bool = True) -> torch.Tensor:
        """:attr:`weight` x the normalised intrinsic reward of each transition ``[B]``
        (float32, on the module's device); with ``learn`` the running statistics and the
        decay's clock are updated first and one optimiser step is taken on the batch after."""
        if self.normalize_obs and learn:
            self.obs_rms.update(_flat(next_obs, self.device))
        o, a, o2 = self.observations(obs), self.actions(actions), self.observations(next_obs)
        with torch.no_grad():
            r = self.raw(o, a, o2)
        if learn:
            self.reward_rms.update(r)
            self.calls += 1
        out = (r / self.reward_rms.std.float()) * self.weight
        if learn:
            self.optimizer.zero_grad(set_to_none=True)
            self.loss(o, a, o2).backward()
            self.optimizer.step()
        return out.float()


def _flat(obs, device) -> torch.Tensor:
    if isinstance(obs, dict):
        obs = obs["obs"]
    x = obs if torch.is_tensor(obs) else torch.as_tensor(np.asarray(obs))
    return x.to(device).reshape(len(x), -1).float()


class ICM(IntrinsicReward):
    name = "icm"

    def build(self) -> None:
        self.encoder = _mlp(self.obs_dim, LATENT)
        self.inverse = _mlp(2 * LATENT, self.n_actions)
        self.forward_model = _mlp(LATENT + self.n_actions, LATENT)

    def _parts(self, obs, actions, next_obs):
        phi, phi_next = self.encoder(obs), self.encoder(next_obs)
        predicted = self.forward_model(torch.cat([phi, actions], -1))
        return phi, phi_next, predicted

    def raw(self, obs, actions, next_obs):
        _, phi_next, predicted = self._parts(obs, actions, next_obs)
        return 0.5 * (predicted - phi_next).pow(2).sum(-1)

    def loss(self, obs, actions, next_obs):
        phi, phi_next, predicted = self._parts(obs, actions, next_obs)
        logits = self.inverse(torch.cat([phi, phi_next], -1))
        inverse = (F.cross_entropy(logits, actions.argmax(-1)) if self.discrete
                   else F.mse_loss(logits, actions))
        # The forward loss trains f only: phi learns from the inverse loss, as in the paper
        # (a phi trained on the forward loss could make every state predictable).
        forward = 0.5 * (predicted - phi_next.detach()).pow(2).sum(-1).mean()
        return (1 - ICM_BETA) * inverse + ICM_BETA * forward


class RND(IntrinsicReward):
    name = "rnd"
    normalize_obs = True

    def build(self) -> None:
        self.target, self.predictor = _mlp(self.obs_dim, LATENT), _mlp(self.obs_dim, LATENT)
        self.target.requires_grad_(False)

    def raw(self, obs, actions, next_obs):
        return (self.predictor(next_obs) - self.target(next_obs)).pow(2).sum(-1)

    def loss(self, obs, actions, next_obs):
        return (self.predictor(next_obs) - self.target(next_obs)).pow(2).sum(-1).mean()


class Disagreement(IntrinsicReward):
    name = "disagreement"
    normalize_obs = True

    def build(self) -> None:
        self.features = _mlp(self.obs_dim, LATENT)
        self.features.requires_grad_(False)
        self.ensemble = nn.ModuleList(_mlp(LATENT + self.n_actions, LATENT)
                                      for _ in range(ENSEMBLE))

    def predictions(self, obs, actions) -> torch.Tensor:
        """``[K, B, LATENT]``: every member's prediction of phi(s')."""
        x = torch.cat([self.features(obs), actions], -1)
        return torch.stack([member(x) for member in self.ensemble])

    def raw(self, obs, actions, next_obs):
        return self.predictions(obs, actions).var(0, unbiased=False).mean(-1)

    def loss(self, obs, actions, next_obs):
        target = self.features(next_obs)
        errors = (self.predictions(obs, actions) - target).pow(2).mean(-1)  # [K, B]
        mask = (torch.rand(errors.shape, generator=self.rng) < 0.5).to(errors)
        return ((errors * mask).sum(-1) / mask.sum(-1).clamp_min(1.0)).sum()


METHODS = {m.name: m for m in (ICM, RND, Disagreement)}


def make_intrinsic(name: str, observation_space, action_space, coef: float, seed: int = 0,
                   device="cpu", decay: float = 0.0) -> IntrinsicReward | None:
    """The module for ``--intrinsic name`` (None for ``none``)."""
    name = str(name).lower()
    if name == "none":
        return None
    if name not in METHODS:  # presets.INTRINSICS, the options' vocabulary, is none + these
        raise IntrinsicError(f"--intrinsic {name}: use one of none, {', '.join(METHODS)}")
    if not np.isfinite(coef) or coef < 0:
        raise IntrinsicError(f"--intrinsic-coef {coef}: give a finite number >= 0")
    if not 0 <= decay < 1:
        raise IntrinsicError(f"intrinsic_decay {decay}: give a number in [0, 1)")
    return METHODS[name](observation_space, action_space, coef, seed, device, decay)


def intrinsic_of(config, observation_space, action_space, device) -> IntrinsicReward | None:
    """The module a lean step's ``config`` asks for (its ``intrinsic_reward``,
    ``intrinsic_coef``, ``intrinsic_decay`` and seed); None for ``none``."""
    return make_intrinsic(config.intrinsic_reward, observation_space, action_space,
                          config.intrinsic_coef, seed=config.seed or 0, device=device,
                          decay=config.intrinsic_decay)
