"""XLand-MiniGrid: a task is a ruleset; its reference LARM is compiled from it, labeling
functions read the JAX ``State`` and are traced, and all tasks step in one compiled vector env."""

from __future__ import annotations

from typing import Any

from harness.larm.labeling import XLAND

from .base import Family, register, trace_diagnostics


class XLand(Family):
    name = "xland"
    title = "XLand-MiniGrid"
    environment = """\
- Agent: moves on a grid of cells in a room with walls; it can carry one object at a time
  (its pocket).
- Objects: tiles of a type (ball, square, pyramid, key, hex, star, goal, door) and a color.
- Rules: transform objects when a condition holds (picking an object up, putting one down
  next to another, standing next to one); a rule can make the object the goal needs.
- Episode ends: when the goal condition holds (+1 reward) or at the step limit (0 reward)."""
    actions = "move_forward, turn_right, turn_left, pick_up, put_down, toggle"
    policy = XLAND
    vectorized = True
    # PPO on XLand takes xland-minigrid's own baseline settings (harness.rl.presets)
    presets = {"ppo": "ppo-xland"}
    budget_steps = {"smoke": 4096, "small": 1_800_000, "paper": 5_000_000}
    budget_algo = {"smoke": "ppo", "small": "ppo", "paper": "rainbow"}
    train_rates = {"ppo": 2_100, "rainbow": 349, "dqn": 550}

    def api(self) -> str:
        from harness.envs.xland import XLAND_API  # JAX is imported only for XLand users

        return XLAND_API

    def task_fields(self, entry, read) -> dict[str, Any]:
        from harness.envs.xland_rules import DEFAULT_ENV, describe_ruleset

        ruleset = read.ruleset()
        enc = ruleset.encode()
        spec = {"goal": enc["goal"].tolist(),
                "rules": enc["rules"][:len(ruleset.rules)].tolist(),
                "init_tiles": enc["init_tiles"][:len(ruleset.init_tiles)].tolist()}
        return {"env": str(read.get("env") or DEFAULT_ENV), "mission": describe_ruleset(ruleset),
                "spec": spec, "ruleset": ruleset}

    def make_env(self, task, **kwargs: Any):
        from harness.envs.xland import XLandEnv

        return XLandEnv(task.ruleset, task.env)

    def reference(self, task) -> tuple[Any, str]:
        from harness.envs.xland_reference import compile_ruleset

        ref = compile_ruleset(task.ruleset)
        return ref.larm, ref.labeling_source

    def label_args(self):
        from harness.envs.xland import xland_state

        return xland_state

    def samples(self, task, n: int, seed: int) -> list[tuple]:
        import jax

        from harness.envs.samples import random_walk

        # the state's arrays as numpy, so that the probe child needs no device
        return random_walk(task.make_env(), n, seed,
                           lambda env, obs, info: (jax.device_get(env.unwrapped.state),))

    def solved_episode(self, task, seed: int) -> list[tuple]:
        import jax

        from harness.envs.xland_solver import solve

        env = task.make_env()
        env.reset(seed=seed)
        actions = solve(env)
        env.reset(seed=seed)
        out = []
        for action in actions:
            env.step(action)
            out.append((jax.device_get(env.state),))
        return out

    def extra_checks(self, task, larm, source: str) -> list:
        import numpy as np

        from harness.envs.xland import XLandTask, XLandTaskError, XLandVectorEnv

        if not larm.events:
            return []
        n = len(larm.referenced_states) or 1
        return trace_diagnostics(lambda: XLandVectorEnv([XLandTask(
            task.id, task.ruleset, larm, source, np.zeros((n, 1), np.float32))], task.env),
            XLandTaskError)

    def vector_env(self, triples, embedder, variant: str, num_envs: int, with_larm: bool):
        from harness.envs.xland import XLandTask, XLandTaskError, XLandVectorEnv
        from harness.larm.embeddings import instruction_embeddings

        env_ids = {task.env for task, _, _ in triples}
        if len(env_ids) != 1:
            raise XLandTaskError(f"XLand tasks on different grids cannot share a vector env: "
                                f"{sorted(env_ids)}")
        tasks = [XLandTask(task.id, task.ruleset, larm, source,
                           instruction_embeddings(larm, embedder))
                 for task, larm, source in triples]
        return XLandVectorEnv([tasks[b % len(tasks)] for b in range(num_envs)],
                              env_id=env_ids.pop(), variant=variant, with_larm=with_larm)

    def spec_text(self, task) -> str:
        from harness.envs.xland_rules import describe_ruleset

        return describe_ruleset(task.ruleset)


FAMILY = register(XLand())
