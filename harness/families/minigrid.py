"""MiniGrid and BabyAI: labeling functions read the unwrapped env; the policy sees the image."""

from __future__ import annotations

from typing import Any

from harness.larm.labeling import MINIGRID

from .base import Family, FileTasks, register


class MiniGrid(FileTasks, Family):
    name = "minigrid"
    title = "MiniGrid"
    environment = """\
- Agent: a colored triangle on a grid of cells; it sees the cells in front of it.
- Key: unlocks a door of the same color. Ball, box: objects that can be picked up.
- Door: a color-outlined square within a wall; locked doors need the key of their color.
- Goal: a green square.
- Floor tile: a colored cell the agent can walk onto (type "floor").
- Episode ends: upon reaching the goal or completing the mission (+1 reward) or at the step
  limit (0 reward)."""
    actions = "turn_left, turn_right, move_forward, pickup, drop, toggle"
    policy = MINIGRID
    budget_steps = {"smoke": 2048, "small": 60_000, "paper": 10_000_000}
    budget_algo = {"smoke": "ppo", "small": "ppo", "paper": "dqn"}
    train_rates = {"ppo": 1_500, "dqn": 340, "rainbow": 250}
    env_prefixes = ("MiniGrid-", "BabyAI-")
    frames = True
    paper_baselines = ("baseline+icm", "baseline+rnd", "baseline+disagreement")
    # MiniGrid's Actions enum, in order (BALROG's BabyAI wording for the glossary)
    react_actions = ("left", "right", "forward", "pickup", "drop", "toggle", "done")
    react_noop = "done"
    react_environment = ("You see the 7x7 cells in front of you; walls and closed doors block "
                         "the view.")
    react_glossary = ("left / right: turn in place; forward: move one cell ahead; pickup: "
                      "pick up the object ahead; drop: drop what you carry ahead; toggle: open "
                      "or close the door ahead (a locked door opens only while you carry its "
                      "key); done: do nothing")

    def describe(self, env) -> str:
        from harness.envs.minigrid import describe_view

        return describe_view(env)

    def api(self) -> str:
        from harness.envs.minigrid import MINIGRID_API

        return MINIGRID_API

    def make_env(self, task, **kwargs: Any):
        from harness.envs.minigrid import make_minigrid

        return make_minigrid(task.env, **kwargs)

    def label_args(self):
        from harness.envs.product import unwrapped_env

        return unwrapped_env

    def samples(self, task, n: int, seed: int) -> list[tuple]:
        from harness.envs.samples import minigrid_walk

        return minigrid_walk(task.make_env(), n, seed)

    def env_samples(self, env_id: str, n: int, seed: int) -> list[tuple]:
        from harness.envs.samples import minigrid_samples

        return minigrid_samples(env_id, n, seed)

    def solved_episode(self, task, seed: int) -> list[tuple]:
        import pickle

        from harness.envs.minigrid_solver import solve

        env = task.make_env()
        env.reset(seed=seed)
        out = []
        for action in solve(env):
            env.step(action)
            out.append((pickle.loads(pickle.dumps(env.unwrapped)),))
        return out

    def rl_observation(self, env):
        from harness.envs.minigrid import ImageOnly

        return ImageOnly(env)


FAMILY = register(MiniGrid())
