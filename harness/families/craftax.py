"""Craftax-Classic: a task is a goal achievement of the tech tree (collect stone, ..., mine a
diamond); labeling functions read the JAX ``EnvState`` and are traced, and all tasks step in
one compiled vector env (:mod:`harness.envs.craftax`)."""

from __future__ import annotations

from typing import Any

from harness.larm.labeling import CRAFTAX

from .base import Family, register, trace_diagnostics

MAX_STEPS_BOUND = 100_000


class Craftax(Family):
    name = "craftax"
    title = "Craftax-Classic"
    environment = """\
- World: a procedurally generated 64x64 map of grass, sand, trees, water, stone, coal,
  iron, diamonds, lava and tunnels; the agent sees a 9x7 window around itself.
- Agent: moves up, down, left, right (a blocked move only turns it), interacts with the
  block it faces (mines, drinks, attacks), places blocks and crafts tools next to a
  crafting table (and a furnace, for iron tools).
- Tech tree: wood -> crafting table (2 wood) -> wooden pickaxe -> stone -> stone pickaxe
  -> coal and iron (stone pickaxe), furnace (stone) -> iron pickaxe (wood, stone, coal,
  iron, near a table and a furnace) -> diamond.
- Survival: health, food, drink and energy fall over time; zombies and skeletons attack.
- Episode ends: when the goal achievement is reached (+1 reward, the only reward), when the
  agent dies or walks into lava (0 reward), or at the step limit (0 reward)."""
    actions = ("noop, left, right, up, down, do, sleep, place_stone, place_table, "
               "place_furnace, place_plant, make_wood_pickaxe, make_stone_pickaxe, "
               "make_iron_pickaxe, make_wood_sword, make_stone_sword, make_iron_sword")
    policy = CRAFTAX
    vectorized = True
    algos = ("ppo", "dqn", "rainbow")
    # ``ppo`` is the paper's Craftium table as printed (4 envs x 128 steps, lr 5e-5).
    # small: two variants at about 1,200 env steps/s here fit the default run's quarter hour
    budget_steps = {"smoke": 2048, "small": 400_000, "paper": 10_000_000}
    budget_algo = {"smoke": "ppo", "small": "ppo", "paper": "ppo"}
    train_rates = {"ppo": 1_200, "dqn": 340, "rainbow": 250}

    def api(self) -> str:
        from harness.envs.craftax import CRAFTAX_API

        return CRAFTAX_API

    def task_fields(self, entry, read) -> dict[str, Any]:
        from harness.envs.craftax import (DEFAULT_ENV, DEFAULT_MAX_STEPS, INSTRUCTIONS,
                                          CraftaxTaskError, chain_to, check_env_id)

        goal = str(read.required("goal"))
        env = str(read.get("env") or DEFAULT_ENV)
        max_steps = read.get("max_steps", DEFAULT_MAX_STEPS)
        try:
            check_env_id(env)
            chain = chain_to(goal)
        except CraftaxTaskError as e:
            raise read.error(str(e)) from None
        if type(max_steps) is not int or not 1 <= max_steps <= MAX_STEPS_BOUND:
            raise read.error(f"max_steps must be an integer in [1, {MAX_STEPS_BOUND}], "
                             f"not {max_steps!r}")
        mission = str(read.get("mission") or f"{INSTRUCTIONS[goal]}.")
        return {"env": env, "mission": mission,
                "spec": {"goal": goal, "chain": list(chain), "max_steps": max_steps}}

    def make_env(self, task, **kwargs: Any):
        from harness.envs.craftax import CraftaxEnv

        return CraftaxEnv(task.spec["goal"], task.env,
                          kwargs.get("max_steps", task.spec["max_steps"]))

    def reference(self, task) -> tuple[Any, str]:
        from harness.envs.craftax import reference_larm

        return reference_larm(task.spec["goal"])

    def label_args(self):
        from harness.envs.craftax import craftax_state

        return craftax_state

    def samples(self, task, n: int, seed: int) -> list[tuple]:
        """Random-walk states, and states along a scripted solution (a random walk rarely
        gets past wood, and checks must see the later links too)."""
        from harness.envs.samples import random_walk

        walk = random_walk(task.make_env(), (n + 1) // 2, seed,
                           lambda env, obs, info: (env.unwrapped.state,))
        solved = self.solved_episode(task, seed)
        if not solved:
            return walk + walk[:n - len(walk)]
        picks = sorted({round(i * (len(solved) - 1) / max(1, n - len(walk) - 1))
                        for i in range(n - len(walk))})
        return walk + [solved[i] for i in picks]

    def solved_episode(self, task, seed: int) -> list[tuple]:
        """States after each action of one scripted solution: the first of 8 worlds from
        ``seed`` on which the scripted player survives to the goal."""
        from harness.envs import SolverError
        from harness.envs.craftax_solver import solve

        try:
            _, _, states = solve(task.make_env(), task.spec["goal"], seed)
        except SolverError:
            return []
        return [(s,) for s in states]

    def extra_checks(self, task, larm, source: str) -> list:
        import numpy as np

        from harness.envs.craftax import (CraftaxTask, CraftaxTaskError, CraftaxVectorEnv,
                                          achievement_index)

        if not larm.events:
            return []
        n = len(larm.referenced_states) or 1
        return trace_diagnostics(lambda: CraftaxVectorEnv([CraftaxTask(
            task.id, achievement_index(task.spec["goal"]), larm, source,
            np.zeros((n, 1), np.float32))], task.env), CraftaxTaskError)

    def vector_env(self, triples, embedder, variant: str, num_envs: int, with_larm: bool):
        from harness.envs.craftax import CraftaxTask, CraftaxVectorEnv, achievement_index
        from harness.larm.embeddings import instruction_embeddings

        tasks = [CraftaxTask(task.id, achievement_index(task.spec["goal"]), larm, source,
                             instruction_embeddings(larm, embedder), task.spec["max_steps"])
                 for task, larm, source in triples]
        return CraftaxVectorEnv([tasks[b % len(tasks)] for b in range(num_envs)],
                                env_id=triples[0][0].env, variant=variant,
                                with_larm=with_larm)

    def spec_text(self, task) -> str:
        spec = task.spec
        return (f"Craftax-Classic ({task.env}). Goal: the achievement {spec['goal']}; the env "
                f"pays 1 when it is first reached and ends the episode; death, lava and the "
                f"limit of {spec['max_steps']} steps end it with 0. The tech-tree chain to it: "
                f"{' -> '.join(spec['chain'])}.")


FAMILY = register(Craftax())
