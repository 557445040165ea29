"""Encoders for the product-MDP observation ``Dict(obs=..., larm=z_u)``, as RLlib encoders.

RLlib's default modules (DQN with dueling and distributional heads, PPO's actor-critic) keep
their heads; only the encoder is ours, plugged in through a catalog (:mod:`harness.rl.catalogs`)
because RLlib has no default encoder for a Dict observation. One encoder per env family:

- ``image``: MiniGrid's symbolic 7x7x3 view, the torch-ac CNN (the paper's DQN network);
- ``tiles``: XLand's (tile, colour) view with its heading/pocket row, an embedding per channel
  then a small CNN;
- ``vector``: Meta-World's 39 floats, an MLP.

z_u is fused with the observation's features by concatenation (default) or FiLM (z_u scales
and shifts the features). The ablation variants need nothing here: the product wrapper zeroes
z_u (``no-embedding``, ``baseline``) and the module sees exactly that.

``memory`` > 0 adds a GRU cell of that many units after the fused features (PPO's ``--hp
memory=N``), as xland-minigrid's baselines have: the 5x5 view forgets what left it. RLlib's
recurrent path (its connectors pad episodes into sequences) is not used; the lean PPO step
(:mod:`harness.rl.lean_ppo`) feeds the encoder time-major rows ``[T, b]`` of one rollout, the
hidden state each sub-env had before the rollout (``MEMORY_IN``, one per encoder role) and
a flag per row where an episode starts and the state is zeroed (``MEMORY_RESET``).
:func:`recurrent_step` is the one-step forward that sampling and evaluation share.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import gymnasium as gym
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT, Encoder
from ray.rllib.core.models.configs import ModelConfig
from ray.rllib.core.models.torch.base import TorchModel
from torch import nn

from harness.errors import HarnessError

FUSIONS = ("concat", "film")
# batch columns of a recurrent encoder: {role: [b, memory]} hidden states before the rows,
# and [T * b] flags (1: the row starts an episode, its state starts at zero)
MEMORY_IN, MEMORY_RESET = "memory_in", "memory_reset"
# xminigrid's 13 tiles and 4 heading codes (harness.envs.xland.HEADING_TILE), its 12 colours
N_TILES, N_COLOURS = 17, 12


class EncoderError(HarnessError, ValueError):
    """An observation space, fusion or framework no encoder here reads."""


def obs_kind(space: gym.Space) -> str:
    """The encoder an env observation space needs; a clear error for others."""
    shape = getattr(space, "shape", None)
    if isinstance(space, gym.spaces.Box) and shape is not None:
        if len(shape) == 3 and shape[-1] == 3:
            return "image"
        if len(shape) == 3 and shape[-1] == 2:
            return "tiles"
        if len(shape) == 1:
            return "vector"
    raise EncoderError(f"no encoder for the env observation space {space}: expected a MiniGrid "
                       "image (H, W, 3), an XLand view (H, W, 2) or a vector (D,)")


def is_product_space(space: gym.Space) -> bool:
    return isinstance(space, gym.spaces.Dict) and set(space.spaces) == {"obs", "larm"}


@dataclass
class ProductEncoderConfig(ModelConfig):
    obs_shape: tuple[int, ...] = ()
    kind: str = "vector"
    larm_dim: int = 384
    fusion: str = "concat"
    latent_dim: int = 256
    memory: int = 0  # GRU units after the fused features (0: feed-forward)

    @property
    def output_dims(self) -> tuple[int, ...]:
        return (self.memory or self.latent_dim,)

    def build(self, framework: str = "torch") -> "ProductEncoder":
        if framework != "torch":
            raise EncoderError(f"the product encoder is torch only, not {framework}")
        if self.fusion not in FUSIONS:
            raise EncoderError(f"fusion {self.fusion!r}: use one of {', '.join(FUSIONS)}")
        return ProductEncoder(self)

    @classmethod
    def for_space(cls, space: gym.spaces.Dict, fusion: str = "concat",
                  latent_dim: int = 256, memory: int = 0) -> "ProductEncoderConfig":
        obs = space["obs"]
        return cls(obs_shape=tuple(obs.shape), kind=obs_kind(obs),
                   larm_dim=int(space["larm"].shape[0]), fusion=fusion, latent_dim=latent_dim,
                   memory=int(memory))


def _observation_net(cfg: ProductEncoderConfig) -> tuple[nn.Module, int]:
    if cfg.kind == "image":
        h, w, c = cfg.obs_shape
        net = nn.Sequential(nn.Conv2d(c, 16, 2), nn.ReLU(), nn.MaxPool2d(2),
                            nn.Conv2d(16, 32, 2), nn.ReLU(), nn.Conv2d(32, 64, 2), nn.ReLU(),
                            nn.Flatten())
        with torch.no_grad():
            width = net(torch.zeros(1, c, h, w)).shape[1]
        return net, width
    if cfg.kind == "tiles":
        h, w, _ = cfg.obs_shape
        net = nn.Sequential(nn.Conv2d(16, 32, 2), nn.ReLU(), nn.Conv2d(32, 64, 2), nn.ReLU(),
                            nn.Flatten())
        with torch.no_grad():
            width = net(torch.zeros(1, 16, h, w)).shape[1]
        return net, width
    (d,) = cfg.obs_shape
    first = SparseInputLinear(d, 256) if d >= SPARSE_MIN_FEATURES else nn.Linear(d, 256)
    return nn.Sequential(first, nn.ReLU(), nn.Linear(256, 256), nn.ReLU()), 256


# A wide vector observation may be mostly zeros (Craftax's symbolic view: one-hot maps, about
# 5% nonzero); its first layer then reads only the nonzeros. Narrow ones (Meta-World's 39
# floats) stay plain nn.Linear.
SPARSE_MIN_FEATURES = 512
#: the largest share of nonzeros at which the sparse path is taken (it is about 2x faster
#: at 5% on 2 cores; the dense matmul wins past about 10%)
SPARSE_MAX_DENSITY = 0.1


class _Nonzeros:
    """A 2-D batch's nonzeros, row-major (the forward's bags) and, when first asked for,
    column-major (the weight gradient's bags)."""

    def __init__(self, x: torch.Tensor):
        self.shape = x.shape
        flat = x.reshape(-1)
        index = flat.nonzero().squeeze(1)  # row-major: each row's nonzeros together
        self.values = flat.index_select(0, index)
        self.rows = index.div(x.shape[1], rounding_mode="floor")
        self.cols = index - self.rows * x.shape[1]
        self.row_starts = torch.searchsorted(self.rows, torch.arange(x.shape[0]))
        self._by_col: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def by_col(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(rows, values, column starts) with the nonzeros ordered by column."""
        if self._by_col is None:
            order = torch.argsort(self.cols, stable=True)
            starts = torch.searchsorted(self.cols.index_select(0, order),
                                        torch.arange(self.shape[1]))
            self._by_col = (self.rows.index_select(0, order),
                            self.values.index_select(0, order), starts)
        return self._by_col


# The last batch's nonzeros, or None where it was too dense: an actor and a critic encoder
# read the same observation tensor, so the second reuses the first's. The weak reference
# (and the tensor's version, which in-place writes bump) keeps a new batch that happens to
# reuse the old one's memory from matching.
_last_batch: tuple[weakref.ref, int, _Nonzeros | None] | None = None


def _nonzeros(x: torch.Tensor) -> _Nonzeros | None:
    global _last_batch
    # a tensor made under torch.inference_mode keeps no version, so it is never remembered
    version = None if x.is_inference() else x._version
    if version is not None and _last_batch is not None:
        ref, last_version, last = _last_batch
        if last_version == version and ref() is x:
            return last
    sparse = torch.count_nonzero(x) <= SPARSE_MAX_DENSITY * x.numel()
    nz = _Nonzeros(x) if sparse else None
    if version is not None:
        _last_batch = (weakref.ref(x), version, nz)
    return nz


class _SparseRowsLinear(torch.autograd.Function):
    """``x @ weight.T + bias`` from ``x``'s nonzeros: the forward is an embedding bag of the
    weight's columns (one bag per row of ``x``, weighted by its values), and the weight's
    gradient the same bag over the nonzeros by column. The input takes no gradient."""

    @staticmethod
    def forward(ctx, nz: _Nonzeros, weight, bias):
        # embedding_bag's fast kernel needs a contiguous table (a transposed view is 30x slower)
        y = nn.functional.embedding_bag(nz.cols, weight.t().contiguous(), nz.row_starts,
                                        mode="sum", per_sample_weights=nz.values)
        ctx.nz = nz
        return y + bias

    @staticmethod
    def backward(ctx, grad):
        rows, values, starts = ctx.nz.by_col()
        grad_weight_t = nn.functional.embedding_bag(rows, grad.contiguous(), starts,
                                                    mode="sum", per_sample_weights=values)
        return None, grad_weight_t.t(), grad.sum(0)


class SparseInputLinear(nn.Linear):
    """``nn.Linear`` (the same parameters and state dict) that reads only the nonzeros of a
    CPU batch with at most ``SPARSE_MAX_DENSITY`` of them; otherwise, on a GPU, or where
    the input needs a gradient, the dense matmul."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (x.dim() == 2 and len(x) and x.device.type == "cpu" and not x.requires_grad
                and x.dtype == self.weight.dtype and self.bias is not None):
            nz = _nonzeros(x)
            if nz is not None:
                return _SparseRowsLinear.apply(nz, self.weight, self.bias)
        return super().forward(x)


class ProductEncoder(TorchModel, Encoder):
    def __init__(self, config: ProductEncoderConfig) -> None:
        TorchModel.__init__(self, config)
        Encoder.__init__(self, config)
        self.kind, self.fusion = config.kind, config.fusion
        self.obs_net, width = _observation_net(config)
        if self.kind == "tiles":
            self.tile_embedding = nn.Embedding(N_TILES, 8)
            self.colour_embedding = nn.Embedding(N_COLOURS, 8)
        if self.fusion == "concat":
            self.larm_net = nn.Sequential(nn.Linear(config.larm_dim, 64), nn.ReLU())
            fused = width + 64
        else:  # FiLM: z_u -> per-feature scale and shift
            self.film = nn.Linear(config.larm_dim, 2 * width)
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)
            fused = width
        self.head = nn.Sequential(nn.Linear(fused, config.latent_dim), nn.ReLU())
        self.memory = int(config.memory)
        self.role = "actor"  # which MEMORY_IN state is this encoder's (catalogs.py sets it)
        if self.memory:
            self.gru = nn.GRUCell(config.latent_dim, self.memory)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        if self.kind == "image":
            return self.obs_net(obs.float().permute(0, 3, 1, 2))
        if self.kind == "tiles":
            obs = obs.long()
            tiles = self.tile_embedding(obs[..., 0].clamp(0, N_TILES - 1))
            colours = self.colour_embedding(obs[..., 1].clamp(0, N_COLOURS - 1))
            return self.obs_net(torch.cat([tiles, colours], -1).permute(0, 3, 1, 2))
        return self.obs_net(obs.float())

    def _forward(self, inputs: dict, **kwargs) -> dict:
        obs = inputs[Columns.OBS]
        x, z = self.features(obs["obs"]), obs["larm"].float()
        if self.fusion == "concat":
            x = torch.cat([x, self.larm_net(z)], -1)
        else:
            scale, shift = self.film(z).chunk(2, -1)
            x = x * (1 + scale) + shift
        x = self.head(x)
        if not self.memory:
            return {ENCODER_OUT: x}
        if MEMORY_IN not in inputs:
            raise EncoderError("a recurrent encoder (memory > 0) needs the hidden states "
                               f"({MEMORY_IN!r}) in its batch: only the lean PPO step and "
                               "harness evaluate supply them")
        out, _ = self.unroll(x, inputs[MEMORY_IN][self.role], inputs[MEMORY_RESET])
        return {ENCODER_OUT: out}

    def unroll(self, x: torch.Tensor, h: torch.Tensor, reset: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """The GRU over time-major rows: ``x`` [T * b, latent], ``h`` [b, memory] before the
        first row, ``reset`` [T * b] (1 zeroes the state before that row). Returns the
        outputs [T * b, memory] and the state after the last row."""
        b = h.shape[0]
        keep = 1.0 - reset.float().reshape(-1, b, 1)
        outs = []
        for t, x_t in enumerate(x.reshape(-1, b, x.shape[-1])):
            h = self.gru(x_t, h * keep[t])
            outs.append(h)
        return torch.stack(outs).reshape(-1, self.memory), h

    def get_num_parameters(self):
        return TorchModel.get_num_parameters(self)

    def _set_to_dummy_weights(self, value_sequence=(-0.02, -0.01, 0.01, 0.02)):
        return TorchModel._set_to_dummy_weights(self, value_sequence)



def memory_size(module) -> int:
    """GRU units of a PPO module's encoders (0: feed-forward)."""
    enc = module.encoder
    part = getattr(enc, "encoder", None) or enc.actor_encoder
    return int(getattr(part, "memory", 0))


def _recurrent_parts(module, values: bool) -> dict:
    """``{role: encoder}`` of a PPO module: the actor's (or the shared one), and the critic's
    when it has its own and ``values`` are wanted."""
    enc = module.encoder
    if enc.config.shared:
        return {"actor": enc.encoder}
    parts = {"actor": enc.actor_encoder}
    if values and getattr(enc, "critic_encoder", None) is not None:
        parts["critic"] = enc.critic_encoder
    return parts


def initial_memory(module, n: int, values: bool = True) -> dict:
    """Zero hidden states ``{role: [n, memory]}`` for ``n`` sub-envs (the critic's too unless
    the encoder is shared or ``values`` is off)."""
    device = next(module.parameters()).device
    return {role: torch.zeros(n, part.memory, device=device)
            for role, part in _recurrent_parts(module, values).items()}


def recurrent_step(module, obs: dict, state: dict, reset: torch.Tensor, values: bool = True):
    """One step of a recurrent PPO module over a batch ``[B]``: ``(logits, values or None,
    new state)``; ``state`` is ``{role: [B, memory]}``, ``reset`` [B] zeroes it first. An
    inference-only module (no critic) gives no values."""
    batch = {Columns.OBS: obs, MEMORY_IN: state, MEMORY_RESET: reset}
    # one step of a GRU cell: each part's output is its new state
    new = {role: part(batch)[ENCODER_OUT]
           for role, part in _recurrent_parts(module, values).items()}
    logits = module.pi(new["actor"])
    v = module.vf(new.get("critic", new["actor"])).squeeze(-1) if values else None
    return logits, v, new
