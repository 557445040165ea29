"""Meta-World v3: labeling functions read ``(obs, info)``; continuous actions, so SAC."""

from __future__ import annotations

from typing import Any

from harness.larm.labeling import METAWORLD

from .base import Family, FileTasks, register


class MetaWorld(FileTasks, Family):
    name = "metaworld"
    title = "Meta-World"
    environment = """\
- Agent: a Sawyer robot arm with a two-finger gripper above a table, controlled by end-effector
  displacements and a gripper command.
- Objects: the task's object (a puck, a nut, a stick, a box) and a goal position.
- Episode ends: at the step limit; success is reported at every step by the environment
  (+1 reward on a successful step)."""
    actions = "continuous: hand displacement (dx, dy, dz) and gripper effort, each in [-1, 1]"
    policy = METAWORLD
    algos = ("sac",)
    budget_steps = {"smoke": 600, "small": 5_000, "paper": 1_000_000}
    budget_algo = {"smoke": "sac", "small": "sac", "paper": "sac"}
    train_rates = {"sac": 10}
    env_prefixes = ("Meta-World/",)

    def api(self) -> str:
        from harness.envs.metaworld import METAWORLD_API

        return METAWORLD_API

    def make_env(self, task, **kwargs: Any):
        from harness.envs.metaworld import make_metaworld

        kwargs = dict(kwargs)
        return make_metaworld(kwargs.pop("env_name"), **kwargs)

    def label_args(self):
        from harness.envs.product import obs_and_info

        return obs_and_info

    def success(self):
        from harness.envs.product import info_success

        return info_success

    def samples(self, task, n: int, seed: int) -> list[tuple]:
        from harness.envs.samples import metaworld_walk

        return metaworld_walk(task.make_env(seed=seed), n, seed)

    def env_samples(self, env_id: str, n: int, seed: int) -> list[tuple]:
        from harness.envs.samples import metaworld_samples

        return metaworld_samples(env_id[len("Meta-World/"):], n, seed)


FAMILY = register(MetaWorld())
