"""``harness train``: one embedding-conditioned policy over a task set's train split.

Every option's default is :class:`~harness.rl.config.TrainConfig`'s, which also checks the
values. ``--config FILE.yaml`` holds this command's options, as it does for ``run`` and
``generate``; preset overrides come from ``--hp-file FILE.yaml``, then ``--hp`` one at a time."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape

from harness.rl.config import TrainConfig

from .common import CONFIG_CHARS, UsageError, app, option, out, read_text, with_config

_D = TrainConfig.__dataclass_fields__


def _default(name: str):
    return _D[name].default


def overrides_of(hp_file: Path | None, hp: List[str]) -> dict:
    """Preset overrides from ``--hp-file FILE.yaml`` then ``--hp NAME=VALUE`` (YAML values)."""
    import yaml

    from harness import safe_yaml

    overrides: dict = {}
    try:
        if hp_file is not None:
            loaded = safe_yaml.load(read_text(hp_file, "YAML", CONFIG_CHARS)) or {}
            if not isinstance(loaded, dict):
                raise UsageError(f"{hp_file}: expected a mapping of hyperparameters")
            overrides.update(loaded)
        for item in hp:
            key, sep, value = item.partition("=")
            if not sep:
                raise UsageError(f"--hp {item}: expected NAME=VALUE")
            overrides[key.strip()] = safe_yaml.load(value)
    except yaml.YAMLError as e:
        raise UsageError(f"{hp_file if hp_file is not None else '--hp'}: not valid YAML: "
                         f"{e}") from None
    return overrides


@app.command("train")
def train_cmd(
    ctx: typer.Context,
    taskset: Optional[str] = option(None, "--taskset"),
    larms: str = option(_default("larms"), "--larms"),
    algo: Optional[str] = option(None, "--algo"),
    variant: str = typer.Option(_default("variant"), "--variant", help="full | no-rm-reward | "
                                "no-embedding | baseline."),
    steps: int = option(_default("steps"), "--steps", min=1),
    seed: int = typer.Option(_default("seed"), "--seed", min=0, max=2**32 - 1,
                             help="The training seed (RLlib, torch, the envs)."),
    task: List[str] = option([], "--task"),
    num_env_runners: Optional[int] = typer.Option(
        _default("num_env_runners"), "--num-env-runners", min=0,
        help="Remote env runners (default: 1 for dqn/rainbow on MiniGrid/BabyAI on 2+ "
             "cores, else 0)."),
    num_envs: Optional[int] = typer.Option(_default("num_envs_per_env_runner"), "--num-envs",
                                           min=1, help="Envs per runner."),
    num_gpus: float = typer.Option(_default("num_gpus"), "--num-gpus", min=0,
                                   help="GPUs per learner."),
    address: Optional[str] = option(_default("address"), "--address"),
    out_dir: Path = typer.Option(Path(_default("out")), "--out"),
    checkpoint_every: int = typer.Option(_default("checkpoint_every"), "--checkpoint-every",
                                         min=1, help="Iterations between checkpoints."),
    resume: bool = typer.Option(_default("resume"), "--resume",
                                help="Continue from the last checkpoint."),
    fusion: str = typer.Option(_default("fusion"), "--fusion",
                               help="concat | film (z_u and the obs)."),
    crm: bool = option(_default("crm"), "--crm"),
    shaping: str = typer.Option(_default("shaping"), "--shaping", help="none | potential: "
                                "R_RM as potential-based shaping (Ng et al. 1999) at the "
                                "preset's gamma, which keeps the env's optimal policies."),
    embedder: str = option(_default("embedder"), "--embedder"),
    intrinsic: Optional[str] = typer.Option(
        _default("intrinsic"), "--intrinsic", help="none | icm | rnd | disagreement: an "
        "exploration bonus added to the reward (default: the preset's; SAC's table has rnd)."),
    intrinsic_coef: Optional[float] = typer.Option(
        _default("intrinsic_coef"), "--intrinsic-coef",
        help="The bonus's weight after normalising it to unit sd (default: the preset's, 0.01)."),
    reward: str = typer.Option(_default("reward"), "--reward", help="env | clip: the env's "
                               "reward, or CLIP's similarity of each frame and the mission "
                               "(--variant baseline, MiniGrid)."),
    clip_model: Optional[str] = typer.Option(_default("clip_model"), "--clip-model",
                                             help="A local CLIP checkpoint folder "
                                             "(--reward clip; nothing is downloaded)."),
    clip_baseline: Optional[str] = typer.Option(
        _default("clip_baseline"), "--clip-baseline", help="A baseline description for "
        "CLIP's goal-baseline regularisation (Rocamonde et al. 2023)."),
    hp: List[str] = typer.Option([], "--hp", help="Override a preset value: --hp lr=3e-4."),
    hp_file: Optional[Path] = typer.Option(None, "--hp-file", help="A YAML mapping of preset "
                                           "overrides (before --hp)."),
    tracking_uri: Optional[str] = option(_default("tracking_uri"), "--tracking-uri"),
    config: Optional[Path] = typer.Option(None, "--config", help="A YAML mapping of these "
                                          "options (their names with - or _); the command "
                                          "line's own options win."),
) -> None:
    """Train one embedding-conditioned policy over a task set's train split with RLlib."""
    from harness.rl.train import train
    from harness.runs import default_uri
    from tasksets.registry import load_taskset

    o = with_config(ctx, config, {k: v for k, v in locals().items()
                                  if k not in ("ctx", "config")}, "harness train")
    if not o["taskset"]:
        raise UsageError("--taskset: give a task set (here or in --config)")
    algo = o["algo"] or load_taskset(str(o["taskset"])).tasks[0].kind.default_algo
    cfg = TrainConfig(taskset=str(o["taskset"]), larms=o["larms"], algo=algo,
                      variant=o["variant"], steps=o["steps"], seed=o["seed"],
                      tasks=list(o["task"]), num_env_runners=o["num_env_runners"],
                      num_envs_per_env_runner=o["num_envs"], num_gpus=o["num_gpus"],
                      address=o["address"], out=str(o["out_dir"]),
                      checkpoint_every=o["checkpoint_every"], resume=o["resume"],
                      fusion=o["fusion"],
                      overrides=overrides_of(o["hp_file"] and Path(o["hp_file"]), o["hp"]),
                      tracking_uri=o["tracking_uri"] or default_uri(), crm=o["crm"],
                      shaping=o["shaping"], embedder=o["embedder"], intrinsic=o["intrinsic"],
                      intrinsic_coef=o["intrinsic_coef"], reward=o["reward"],
                      clip_model=o["clip_model"], clip_baseline=o["clip_baseline"])
    result = train(cfg)
    last = result["curve"][-1] if result["curve"] else {}
    steps = last.get("env_steps", 0)
    success = last.get("success", float("nan"))
    out.print(f"trained {steps:,.0f} env steps in {result['seconds']:.0f} s; " + (
        f"success {success:.2f} (training episodes)" if math.isfinite(success) else
        f"no episode ended in {steps:,.0f} steps, so no success yet"), highlight=False)
    out.print(f"policy: {escape(str(result['policy']))} (for harness evaluate and submit)",
              highlight=False)
    out.print(f"checkpoint: {escape(str(result['checkpoint']))}", highlight=False)
    out.print(f"MLflow run {result['run_id']}", highlight=False)
