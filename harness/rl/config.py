"""What one training run is: :class:`TrainConfig`, checked when it is made. Light to import
(no RLlib), so that the CLI takes its options' defaults from here."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from harness.errors import HarnessError
from harness.larm.embeddings import DEFAULT_MODEL
from harness.runs import TRAIN_FOLDER

from . import algos
from .presets import INTRINSICS, PRESETS, bool_word


#: What ``--reward`` takes: the env's own, or CLIP's (harness.rl.clip_reward).
REWARDS = ("env", "clip")
#: What ``--shaping`` takes: the machine's own rewards, or potential-based shaping of them.
SHAPINGS = ("none", "potential")


class TrainError(HarnessError, ValueError):
    """A training request that cannot run; the message names the task, file or setting."""


@dataclass
class TrainConfig:
    taskset: str
    larms: str = "reference"  # "paper", or an artifact folder OUT/<fm> from `harness generate`
    algo: str = "dqn"
    variant: str = "full"
    steps: int = 100_000
    seed: int = 0
    num_env_runners: int | None = None  # None: the algorithm's default_env_runners
    num_envs_per_env_runner: int | None = None
    num_gpus: float = 0
    address: str | None = None
    out: str = TRAIN_FOLDER
    checkpoint_every: int = 20
    resume: bool = False
    fusion: str = "concat"
    tasks: list[str] = field(default_factory=list)  # a subset of the train split (default all)
    overrides: dict[str, Any] = field(default_factory=dict)
    tracking_uri: str | None = None
    with_larm: bool = True  # False: the bare env (XLand only), a throughput baseline
    crm: bool = False  # counterfactual experience (DQN / Rainbow, variants with z_u)
    shaping: str = "none"  # "potential": R_RM as potential-based shaping (envs/product.py)
    # phi of z_u: the packaged MiniLM, a local sentence-transformers folder or a cached name
    embedder: str = DEFAULT_MODEL
    # the exploration bonus (harness.rl.intrinsic) and its coefficient; None: the preset's
    # (only SAC's table has one: rnd, 0.01). Kept in overrides, where the policy spec and the
    # boards read them.
    intrinsic: str | None = None
    intrinsic_coef: float | None = None
    # "clip": the reward is CLIP's similarity of frame and mission (harness.rl.clip_reward),
    # from the local checkpoint folder clip_model; clip_baseline: Rocamonde et al.'s baseline
    reward: str = "env"
    clip_model: str | None = None
    clip_baseline: str | None = None

    def __post_init__(self) -> None:
        from harness.envs.product import VARIANTS

        from .encoders import FUSIONS  # torch and RLlib: imported when a config is made

        for flag, value, allowed in (("--algo", self.algo, algos.names()),
                                     ("--variant", self.variant, VARIANTS),
                                     ("--fusion", self.fusion, FUSIONS)):
            if value not in allowed:
                raise TrainError(f"{flag} {value}: use one of {', '.join(allowed)}")
        if not isinstance(self.steps, int) or self.steps < 1:
            raise TrainError(f"--steps {self.steps}: give a positive number of env steps")
        if self.shaping not in SHAPINGS:
            raise TrainError(f"--shaping {self.shaping}: use one of {', '.join(SHAPINGS)}")
        if self.shaping != "none" and self.variant not in ("full", "no-embedding"):
            raise TrainError(f"--shaping {self.shaping} with --variant {self.variant}: shaping "
                             "changes R_RM, which this variant does not pay")
        if self.intrinsic is not None:
            if str(self.intrinsic).lower() not in INTRINSICS:
                raise TrainError(f"--intrinsic {self.intrinsic}: use one of "
                                 f"{', '.join(INTRINSICS)}")
            self.overrides = {**self.overrides, "intrinsic_reward": self.intrinsic.lower()}
        if self.intrinsic_coef is not None:
            if not 0 <= self.intrinsic_coef < float("inf"):
                raise TrainError(f"--intrinsic-coef {self.intrinsic_coef}: give a finite "
                                 "number >= 0")
            self.overrides = {**self.overrides, "intrinsic_coef": float(self.intrinsic_coef)}
        if self.reward not in REWARDS:
            raise TrainError(f"--reward {self.reward}: use one of {', '.join(REWARDS)}")
        if self.reward == "clip" and self.variant != "baseline":
            raise TrainError(f"--reward clip with --variant {self.variant}: CLIP's reward "
                             "replaces the env's, so it trains the baseline variant (no "
                             "machine reward, no z_u); pass --variant baseline")
        if self.reward != "clip" and (self.clip_model or self.clip_baseline):
            raise TrainError("--clip-model and --clip-baseline go with --reward clip")
        if self.crm:
            from .crm import CRM_VARIANTS

            if not self.algorithm.replays:
                raise TrainError(f"--crm with --algo {self.algo}: counterfactual experience is "
                                 f"replayed, so it takes an off-policy learner "
                                 f"({' or '.join(algos.where('replays'))})")
            if self.variant not in CRM_VARIANTS:
                raise TrainError(f"--crm with --variant {self.variant}: counterfactual "
                                 f"experience needs a policy that sees z_u "
                                 f"({' or '.join(CRM_VARIANTS)})")
            if not self.algorithm.uniform_replay and self._crm_real > 0:
                uniform = [n for n in algos.where("replays") if algos.get(n).uniform_replay]
                raise TrainError(f"--hp crm_real={self._crm_real:g} with --algo {self.algo}: "
                                 f"the mix needs uniform replay ({', '.join(uniform)}); "
                                 "prioritized replay draws every pair by its priority")
        self._check_overrides()
        self.run_dir  # noqa: B018 - its parts are checked when it is made, before any folder

    def _check_overrides(self) -> None:
        """Every ``--hp`` typed and bounded now, before it names a folder or reaches a
        stage: against the algo's preset of each family that has all of its keys."""
        from .presets import PresetError, preset, presets_of

        names = presets_of(self.algo)
        fitting = [n for n in names if set(self.overrides) <= set(PRESETS[n])] or names[:1]
        for name in fitting:
            try:
                preset(name, self.overrides)
            except PresetError as e:
                raise TrainError(f"--hp: {e}") from None

    @property
    def algorithm(self) -> algos.Algorithm:
        return algos.get(self.algo)

    @property
    def _crm_real(self) -> float:
        """The override's crm_real as a number (0 where absent or not a number: a bad value
        fails in presets, which names the key)."""
        try:
            return float(self.overrides.get("crm_real", 0.0))
        except (TypeError, ValueError):
            return 0.0

    @property
    def _crm_consistent(self) -> bool:
        """The override's crm_consistent as a bool (False where absent or not a word presets
        take: a bad value fails there, naming the key)."""
        return bool(bool_word(self.overrides.get("crm_consistent", False)))

    @property
    def run_dir(self) -> str:
        name = os.path.basename(os.path.normpath(self.larms)) if self.larms != "reference" \
            else "reference"
        taskset = os.path.splitext(os.path.basename(self.taskset))[0]  # a name or a YAML path
        crm = "" if not self.crm else (
            "-crm" + (f"-real{self._crm_real:g}" if self._crm_real > 0 else "")
            + ("-consistent" if self._crm_consistent else ""))
        algo = self.algo + crm + (
            f"-{self.shaping}" if self.shaping != "none" else "")
        if self.reward != "env":
            algo += f"-{self.reward}"
        algo += self.algorithm.folder_suffix(self.overrides)
        if self.embedder != DEFAULT_MODEL:  # another phi is another run
            algo += "-" + os.path.basename(os.path.normpath(self.embedder))
        for what, part in (("task set", taskset), ("--larms", name), ("algo", algo)):
            if part in ("", ".", "..") or os.sep in part:
                raise TrainError(f"{what} {part!r} cannot name a run folder under {self.out}")
        return os.path.join(self.out, taskset, name, algo, self.variant, f"seed{self.seed}")
