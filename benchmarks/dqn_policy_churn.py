"""Why a DQN's training success is not its policy's: the same run's episodes while it learns
against the frozen policy's, at the same epsilon, in the same env runner.

One DQN run (the paper's table with this script's budget parts, as ``learning_check.py``)
trains to ``--steps``. Then, in the same process and the same env runner:

- ``learning``: the success of the episodes that ended in the last ``--window`` env steps of
  training (epsilon at its final value, weights updated every few steps);
- ``frozen``: ``--episodes`` episodes of the final weights, no update, at that epsilon
  (RLlib's exploration path) and greedy (its inference path);
  ``frozen_actions`` counts the actions those episodes took, by index;
- ``churn``: the share of replayed states whose greedy action changes over one training
  iteration (Schaul et al. 2022, "The phenomenon of policy churn"), measured on
  ``--churn-iterations`` iterations after the run.

A learning DQN's argmax moves between updates, and that motion explores: an argmax that
repeats one useless action at a state is soon another. A frozen policy (``harness evaluate``)
keeps it, so ``frozen`` is the figure a board should rank, and ``learning`` overstates it.

    python benchmarks/dqn_policy_churn.py --taskset minigrid-sequence \\
        --task tiles-red-blue-yellow --steps 40000 --seed 0

The last line of stdout is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from harness.rl.train import EpisodeMetrics  # noqa: E402

#: (env steps sampled when the episode ended, its success): every episode the run's local env
#: runner ends, read by :class:`Recorder` (the runner lives in this process).
ENDED: list[tuple[float, float]] = []
_STEPS = [0.0]


class Recorder(EpisodeMetrics):
    def on_episode_end(self, *, episode, **kwargs) -> None:
        super().on_episode_end(episode=episode, **kwargs)
        summary = episode.get_infos(-1).get("episode")
        if summary:
            ENDED.append((_STEPS[0], float(summary["success"])))


def greedy_actions(module, obs) -> np.ndarray:
    import torch

    with torch.no_grad():
        out = module.forward_inference({"obs": {k: torch.from_numpy(np.ascontiguousarray(v))
                                                for k, v in obs.items()}})
    return out["actions"].numpy()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--taskset", default="minigrid-sequence")
    p.add_argument("--task", default="tiles-red-blue-yellow")
    p.add_argument("--steps", type=int, default=40_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--window", type=int, default=10_000,
                   help="the last env steps of training whose episodes are 'learning'")
    p.add_argument("--episodes", type=int, default=40, help="frozen episodes per mode")
    p.add_argument("--churn-iterations", type=int, default=5)
    p.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE")
    args = p.parse_args()
    if args.steps < 1 or args.episodes < 1 or args.window < 1 or args.churn_iterations < 0:
        p.error("--steps, --window and --episodes must be positive, --churn-iterations >= 0")

    import ray
    import torch

    from benchmarks.learning_check import FAST
    from harness.errors import HarnessError
    from harness.rl.train import TrainConfig, build_algorithm, trained_module

    torch.set_num_threads(1)
    overrides = dict(FAST["dqn"])  # the budget parts learning_check.py's DQN runs use
    for item in args.hp:
        name, sep, value = item.partition("=")
        if not sep:
            p.error(f"--hp {item}: expected NAME=VALUE")
        overrides[name] = value
    start = time.perf_counter()
    ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        cfg = TrainConfig(taskset=args.taskset, tasks=[args.task], algo="dqn",
                          steps=args.steps, seed=args.seed, num_env_runners=0,
                          overrides=overrides)
        algo, _ = build_algorithm(cfg, config_hook=lambda c: c.callbacks(Recorder))
    except HarnessError as e:
        sys.exit(f"dqn_policy_churn.py: error: {e}")
    runner = algo.env_runner

    def train_once() -> float:
        result = algo.train()
        _STEPS[0] = float(result["env_runners"]["num_env_steps_sampled_lifetime"])
        return _STEPS[0]

    while train_once() < args.steps:
        pass
    trained = _STEPS[0]
    learning = [s for t, s in ENDED if t > trained - args.window]
    epsilon = float(runner.module.epsilon_schedule.get_current_value())

    frozen, actions = {}, {}
    for mode, explore in (("explore", True), ("greedy", False)):
        n0 = len(ENDED)
        episodes = runner.sample(num_episodes=args.episodes, explore=explore,
                                 random_actions=False)
        frozen[mode] = [s for _, s in ENDED[n0:]]
        taken = np.concatenate([np.asarray(e.get_actions()) for e in episodes])
        actions[mode] = np.bincount(taken, minlength=runner.env.single_action_space.n).tolist()

    module = trained_module(algo)
    _, batch = algo.replay.sample(1024)
    obs = batch["obs"]
    churn = []
    for _ in range(args.churn_iterations):
        before = greedy_actions(module, obs)
        train_once()
        churn.append(float(np.mean(greedy_actions(module, obs) != before)))
    algo.stop()
    ray.shutdown()

    def share(xs):
        return round(float(np.mean(xs)), 3) if xs else None

    print(f"learning: success {share(learning)} over {len(learning)} episodes in the last "
          f"{args.window} of {trained:.0f} env steps (epsilon {epsilon:.3f})")
    print(f"frozen, epsilon {epsilon:.3f}: success {share(frozen['explore'])} over "
          f"{len(frozen['explore'])} episodes; greedy: {share(frozen['greedy'])}")
    print(f"frozen greedy actions taken, by action index: {actions['greedy']}")
    print(f"churn: {share(churn)} of 1,024 replayed states change their greedy action per "
          f"iteration ({churn})")
    print(json.dumps({"benchmark": "dqn_policy_churn", "taskset": args.taskset,
                      "task": args.task, "seed": args.seed, "steps": trained,
                      "epsilon": epsilon, "learning_success": share(learning),
                      "learning_episodes": len(learning),
                      "frozen_success": share(frozen["explore"]),
                      "frozen_greedy_success": share(frozen["greedy"]),
                      "frozen_episodes": args.episodes, "frozen_actions": actions,
                      "churn_per_iteration": churn,
                      "overrides": overrides,
                      "wall_s": round(time.perf_counter() - start, 1)}))


if __name__ == "__main__":
    main()
