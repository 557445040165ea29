"""A trained policy as data: ``policy.json`` (what to build) plus the weights, no code.

``harness train`` writes ``<run>/policy/`` at its end; ``harness evaluate`` and ``harness
submit`` load only this form. RLlib's own checkpoints unpickle classes, so a checkpoint from
someone else could run code; here the module is rebuilt by the harness from the spec (algo,
fusion, the preset's overrides, the spaces of the task set's envs) and the weights are read
as safetensors, or as a torch file with ``weights_only=True``, which refuses any pickle that
would construct an object.

``policy.json``::

    {"format": "armfm-policy/1", "algo": "ppo", "preset": "ppo-xland", "variant": "full",
     "fusion": "concat", "overrides": {"lr": 0.0003}, "embedder": "all-MiniLM-L6-v2",
     "taskset": "xland-10", "larms": "reference", "seed": 0, "steps": 100000}

``preset`` names the hyperparameter preset the module was built from (``ppo`` or
``ppo-xland``: with the overrides it fixes the module's shape, e.g. ``share_encoder``);
absent, it is the algo's own.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.errors import HarnessError

FORMAT = "armfm-policy/1"
SPEC_FILE, SAFETENSORS, TORCH_FILE = "policy.json", "weights.safetensors", "weights.pt"
_SCALAR = (str, int, float, bool, type(None))


class PolicyError(HarnessError, ValueError):
    """A policy folder that cannot be loaded; the message names the file and the problem."""


@dataclass(frozen=True)
class PolicySpec:
    algo: str
    variant: str = "full"
    fusion: str = "concat"
    overrides: dict[str, Any] = field(default_factory=dict)
    embedder: str = "all-MiniLM-L6-v2"
    taskset: str | None = None
    larms: str = "reference"
    seed: int | None = None
    steps: int | None = None
    preset: str | None = None  # None: the algo's own
    crm: bool = False  # trained with counterfactual experience (how, not what to build)
    shaping: str = "none"  # trained on potential-shaped R_RM (how, not what to build)
    reward: str = "env"  # trained on the env's reward or CLIP's (how, not what to build)

    @property
    def preset_name(self) -> str:
        return self.preset or self.algo

    @property
    def intrinsic(self) -> str:
        """The exploration bonus it was trained with: ``none``, ``NAME:COEF`` or, decayed,
        ``NAME:COEF:decay=D``."""
        from .presets import preset

        p = preset(self.preset_name, self.overrides)
        name = p["intrinsic_reward"]
        if name == "none":
            return name
        decay = f":decay={p['intrinsic_decay']:g}" if p["intrinsic_decay"] else ""
        return f"{name}:{p['intrinsic_coef']:g}{decay}"

    @property
    def final_epsilon(self) -> float:
        """The exploration epsilon its training ended at (a Q-learner's ``epsilon_end``, with
        the run's overrides), the field's evaluation epsilon for it: Mnih et al. 2015
        evaluate DQN at 0.05, and the paper's Rainbow table ends at 0.05. 0 for the others,
        which sample their own distribution."""
        from .presets import preset

        return self.algorithm.final_epsilon(preset(self.preset_name, self.overrides))

    @property
    def algorithm(self):
        from . import algos

        return algos.get(self.algo)

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "algo": self.algo, "preset": self.preset_name,
                "variant": self.variant,
                "fusion": self.fusion, "overrides": dict(self.overrides),
                "embedder": self.embedder, "taskset": self.taskset, "larms": self.larms,
                "seed": self.seed, "steps": self.steps, "crm": self.crm,
                "shaping": self.shaping, "reward": self.reward}

    @classmethod
    def from_json(cls, data: Any, where: str) -> "PolicySpec":
        from harness.envs.product import VARIANTS

        from .config import REWARDS, SHAPINGS
        from .encoders import FUSIONS
        from . import algos
        from .presets import PresetError, preset, presets_of

        if not isinstance(data, dict):
            raise PolicyError(f"{where}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise PolicyError(f"{where}: format {data.get('format')!r}, expected {FORMAT!r}")
        unknown = set(data) - set(cls.__dataclass_fields__) - {"format"}
        if unknown:
            raise PolicyError(f"{where}: unknown keys {sorted(unknown)}")
        checks = {"algo": (lambda v: v in algos.names(), f"one of {', '.join(algos.names())}"),
                  "variant": (lambda v: v in VARIANTS, f"one of {', '.join(VARIANTS)}"),
                  "fusion": (lambda v: v in FUSIONS, f"one of {', '.join(FUSIONS)}"),
                  # Only a name: a model folder is code and pickles too, so evaluation
                  # loads another embedder than the default only when its user names it.
                  "embedder": (lambda v: isinstance(v, str) and 0 < len(v) <= 500
                               and v.isprintable(), "a model name or folder path"),
                  "crm": (lambda v: isinstance(v, bool), "true or false"),
                  "shaping": (lambda v: v in SHAPINGS, f"one of {', '.join(SHAPINGS)}"),
                  "reward": (lambda v: v in REWARDS, f"one of {', '.join(REWARDS)}"),
                  "overrides": (lambda v: isinstance(v, dict) and all(
                      isinstance(k, str) and isinstance(x, _SCALAR) for k, x in v.items()),
                      "an object of scalar hyperparameters")}
        if "algo" not in data:
            raise PolicyError(f"{where}: 'algo' is missing")
        for key, (ok, what) in checks.items():
            if key in data and not ok(data[key]):
                raise PolicyError(f"{where}: {key} = {data[key]!r}: expected {what}")
        allowed = presets_of(data["algo"])
        if data.get("preset") is not None and data["preset"] not in allowed:
            raise PolicyError(f"{where}: preset = {data['preset']!r}: expected one of "
                              f"{', '.join(allowed)} for algo {data['algo']}")
        spec = cls(**{k: v for k, v in data.items() if k != "format"})
        try:  # unknown, mistyped or out-of-bounds hyperparameters (atoms: 10**9) fail here,
            preset(spec.preset_name, spec.overrides)  # before any module is built
        except PresetError as e:
            raise PolicyError(f"{where}: overrides: {e}") from None
        return spec


def _rllib_spec(spec: PolicySpec, observation_space, action_space):
    """The RLModuleSpec training used for ``spec`` on these spaces."""
    from .presets import PresetError, rllib_config

    try:
        config = rllib_config(spec.preset_name, 1000, spec.overrides)
    except PresetError as e:
        raise PolicyError(f"{SPEC_FILE}: overrides: {e}") from None
    rl_spec = config.get_default_rl_module_spec()
    rl_spec.catalog_class = spec.algorithm.catalog()
    rl_spec.observation_space, rl_spec.action_space = observation_space, action_space
    rl_spec.model_config = {**config.model_config, "fusion": spec.fusion}
    rl_spec.inference_only = True  # acting needs no target nets or PPO's value branch
    return rl_spec


#: The LARMs a spec may name that are not a folder.
BUILT_IN_LARMS = ("reference", "paper")


def larms_for_spec(larms: str, folder: str) -> str:
    """What a policy written to ``folder`` records of the LARMs it was trained with: an FM's
    artifact folder relative to ``folder``, so that the run can move with its LARMs."""
    if larms in BUILT_IN_LARMS:
        return larms
    return os.path.relpath(os.path.abspath(larms), os.path.abspath(folder))


def spec_larms(larms: str, folder: str) -> str:
    """The LARMs a policy in ``folder`` names, as a path from here (an older policy's
    absolute path as it is)."""
    if larms in BUILT_IN_LARMS or os.path.isabs(larms):
        return larms
    return os.path.normpath(os.path.join(folder, larms))


def export_policy(module, spec: PolicySpec, folder: str) -> str:
    """Write the acting part of ``module``'s weights (safetensors) and ``spec`` to
    ``folder``; returns it. ``module`` may be a learner's (with target nets) or an env
    runner's; what is kept is exactly what :func:`load_policy` builds."""
    from safetensors.torch import save_file

    keep = _rllib_spec(spec, module.observation_space, module.action_space).build().state_dict()
    own = module.state_dict()
    if set(keep) - set(own):
        raise PolicyError(f"the module lacks {sorted(set(keep) - set(own))[:3]} of a "
                          f"{spec.algo} policy")
    os.makedirs(folder, exist_ok=True)
    state = {k: own[k].detach().cpu().contiguous().clone() for k in keep}
    tmp = os.path.join(folder, SAFETENSORS + ".tmp")
    save_file(state, tmp)
    os.replace(tmp, os.path.join(folder, SAFETENSORS))
    with open(os.path.join(folder, SPEC_FILE), "w") as f:
        json.dump(spec.to_json(), f, indent=2)
    return folder


#: The largest files read (the harness's policies are a few MB; a spec is a few hundred bytes).
MAX_WEIGHTS_BYTES = 256 << 20
MAX_SPEC_BYTES = 1 << 20


@dataclass(frozen=True)
class PolicyFiles:
    """A policy folder read once: its checked spec and the bytes of both files. A command
    reads a folder through :func:`read_policy` once; Ray tasks receive these bytes."""

    folder: str
    spec: PolicySpec
    spec_bytes: bytes
    weights_name: str
    weights_bytes: bytes

    @property
    def digest(self) -> str:
        """sha256 over the spec and the weights: the identity of a submission."""
        return hashlib.sha256(self.spec_bytes + self.weights_bytes).hexdigest()

    def state(self) -> dict[str, Any]:
        """The state dict, read without executing anything the bytes contain; every floating
        tensor finite."""
        where = os.path.join(self.folder, self.weights_name)
        state = _read_state(self.weights_bytes, where)
        bad = [k for k, v in state.items() if v.is_floating_point() and not v.isfinite().all()]
        if bad:
            raise PolicyError(f"{self.folder}: non-finite weights in {bad[:3]}")
        return state


def _read_bounded(path: str, limit: int) -> bytes:
    try:
        size = os.path.getsize(path)
        if size > limit:
            raise PolicyError(f"{path}: {size:,} bytes; a policy file has at most {limit:,}")
        with open(path, "rb") as f:
            return f.read(limit + 1)
    except OSError as e:
        raise PolicyError(f"{path}: {e.strerror}") from None


def _parse_spec(data: bytes, path: str) -> PolicySpec:
    try:
        return PolicySpec.from_json(json.loads(data.decode("utf-8")), path)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyError(f"{path}: not JSON ({e})") from None


def _read_spec_file(folder: str) -> tuple[PolicySpec, bytes]:
    if not os.path.isdir(folder):
        raise PolicyError(f"{folder}: not a policy folder (expected {SPEC_FILE} and "
                          f"{SAFETENSORS} or {TORCH_FILE})")
    path = os.path.join(folder, SPEC_FILE)
    data = _read_bounded(path, MAX_SPEC_BYTES)
    return _parse_spec(data, path), data


def read_policy(folder: str) -> PolicyFiles:
    """The folder's spec (checked key by key) and the bytes of its spec and weights."""
    spec, spec_bytes = _read_spec_file(folder)
    weights = weights_file(folder)
    return PolicyFiles(folder, spec, spec_bytes, os.path.basename(weights),
                       _read_bounded(weights, MAX_WEIGHTS_BYTES))


def read_spec(folder: str) -> PolicySpec:
    return _read_spec_file(folder)[0]


def weights_file(folder: str) -> str:
    for name in (SAFETENSORS, TORCH_FILE):
        if os.path.isfile(os.path.join(folder, name)):
            return os.path.join(folder, name)
    raise PolicyError(f"{folder}: no weights ({SAFETENSORS} or {TORCH_FILE}); RLlib "
                      "checkpoints are not accepted, since loading them runs pickled code")


def read_weights(folder: str) -> dict[str, Any]:
    """The folder's checked state dict (:meth:`PolicyFiles.state`)."""
    return read_policy(folder).state()


def _read_state(data: bytes, where: str) -> dict[str, Any]:
    import io

    import torch

    if where.endswith(".safetensors"):
        from safetensors import SafetensorError
        from safetensors.torch import load
        try:
            return load(data)
        except (SafetensorError, OSError, ValueError) as e:
            raise PolicyError(f"{where}: not a safetensors file ({e})") from None
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds; all mean "refused"
        raise PolicyError(f"{where}: refused: torch.load(weights_only=True) failed, so the "
                          f"file holds more than tensors ({type(e).__name__}: "
                          f"{str(e).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise PolicyError(f"{where}: expected a dict of name -> tensor")
    return state


def digest(folder: str) -> str:
    """sha256 over the spec and the weights: the identity of a submission."""
    return read_policy(folder).digest


def eval_epsilon(spec: PolicySpec, epsilon: float | None) -> float:
    """The evaluation epsilon of a policy of ``spec``: ``epsilon`` when given (0: greedy),
    else the one its training ended at (:attr:`PolicySpec.final_epsilon`)."""
    return spec.final_epsilon if epsilon is None else float(epsilon)


class Policy:
    """A loaded policy: ``act(obs)`` for a batch of product observations
    ``{"obs": [B, ...], "larm": [B, dim]}``. Q-learners act greedily; PPO and SAC sample
    from their action distribution unless ``greedy``. ``epsilon`` (Q-learners only): each
    row's action is uniformly random with that probability, drawn from ``act``'s ``rng``, as
    Atari's DQN evaluations do (a greedy policy can repeat one action forever: MiniGrid's
    turns, a pickup in front of a wall)."""

    def __init__(self, spec: PolicySpec, module, greedy: bool | None = None,
                 epsilon: float = 0.0):
        from .encoders import memory_size

        self.spec, self.module = spec, module
        from . import algos

        algo = spec.algorithm
        self.greedy = algo.q_learner if greedy is None else greedy
        if not algo.epsilon_applies(epsilon):
            raise PolicyError(f"epsilon {epsilon}: an evaluation epsilon is a probability in "
                              f"[0, 1] and applies to {' and '.join(algos.where('q_learner'))} "
                              "policies only "
                              f"(a {spec.algo} policy samples its own distribution)")
        self.epsilon = float(epsilon)
        self.module.eval()
        # a recurrent PPO module carries a GRU state per row of the batch between calls
        self.memory = memory_size(module) if algo.recurrent else 0
        self._state: dict | None = None

    def reset(self) -> None:
        """Forget the recurrent state: the next ``act`` starts every row's episode."""
        self._state = None

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator | None = None
            ) -> np.ndarray:
        """Actions for a batch; a recurrent policy treats row b of every call as the same
        episode until :meth:`reset` (or a batch of another size)."""
        import torch
        from ray.rllib.core.columns import Columns

        from .encoders import initial_memory, recurrent_step

        batch = {Columns.OBS: {k: torch.from_numpy(np.ascontiguousarray(v))
                               for k, v in obs.items()}}
        with torch.no_grad():
            if self.memory:
                rows = len(obs["larm"])
                state = self._state
                fresh = state is None or len(state["actor"]) != rows
                if state is None or fresh:
                    state = initial_memory(self.module, rows, values=False)
                logits, _, self._state = recurrent_step(
                    self.module, batch[Columns.OBS], state,
                    torch.full((rows,), float(fresh)), values=False)
                out = {Columns.ACTION_DIST_INPUTS: logits}
            else:
                out = self.module.forward_inference(batch)
            if Columns.ACTIONS in out:
                actions = out[Columns.ACTIONS].cpu().numpy()
            else:
                dist = self.module.get_inference_action_dist_cls().from_logits(
                    out[Columns.ACTION_DIST_INPUTS])
                if self.greedy:
                    dist = dist.to_deterministic()
                if rng is not None:
                    torch.manual_seed(int(rng.integers(2**31)))
                actions = dist.sample().cpu().numpy()
        if self.epsilon > 0:
            rng = rng if rng is not None else np.random.default_rng()
            explore = rng.random(len(actions)) < self.epsilon
            actions = np.where(explore, rng.integers(self.module.action_space.n,
                                                     size=len(actions)), actions)
        return actions


def load_policy(folder: "str | PolicyFiles", observation_space, action_space,
                greedy: bool | None = None, epsilon: float = 0.0) -> Policy:
    """Build the module from ``folder``'s spec for these spaces and load its weights; a
    mismatch (another task family, another architecture) is an error naming the tensors.
    ``epsilon``: :class:`Policy`'s evaluation epsilon."""
    files = folder if isinstance(folder, PolicyFiles) else read_policy(folder)
    spec, state, folder = files.spec, files.state(), files.folder
    try:
        module = _rllib_spec(spec, observation_space, action_space).build()
    except Exception as e:  # noqa: BLE001 - RLlib's build errors are of many types
        raise PolicyError(f"{folder}: cannot build a {spec.algo} module for these spaces: "
                          f"{e}") from None
    own = module.state_dict()
    missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    shapes = [k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or extra or shapes:
        raise PolicyError(f"{folder}: the weights do not fit a {spec.algo} module for this "
                          f"task set: missing {missing[:3]}, unexpected {extra[:3]}, shapes "
                          f"differ for {sorted(shapes)[:3]}")
    module.load_state_dict(state)
    return Policy(spec, module, greedy, epsilon)


__all__ = ["PolicyError", "PolicyFiles", "PolicySpec", "Policy",
           "eval_epsilon", "export_policy", "load_policy", "read_policy", "read_spec",
           "read_weights", "digest"]
