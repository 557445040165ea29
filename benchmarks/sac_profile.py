"""Where SAC's learner update on Meta-World spends its time, and the bound it sets.

    python benchmarks/sac_profile.py [--updates 20] [--env-steps 0]

One process, one torch thread, the ``sac`` preset's module (RLlib's SAC: a policy, twin
critics and their targets, each over the product encoder) on the first train task of
metaworld-5, without the exploration bonus. Timed in the same process on the same batch of
the table's 512:

- ``update_ms``: ``Learner._update`` on one batch, averaged over consecutive pairs, because
  the table's policy delay (policy and temperature on every second critic update) makes
  every other update a critics-only one; ``critic_update_ms`` and ``full_update_ms`` apart;
- ``forward_train_ms``: the module's ``forward_train`` (every network the losses read);
- ``env_step_us``: the product env's step (MuJoCo, the labeling, z_u), one env;
- ``bound_steps_per_s``: the env steps per second the table's ratio (one update of 512 per
  env step) allows: 1 / (update x updates per env step + env step). ``Learner._update`` is
  the bare update here: RLlib's SAC loss has no glue of the size DQN's had.

With ``--env-steps N`` it also trains ``harness train --algo sac --intrinsic none`` for N env
steps past 1,000 of warm-up and reports ``sac_metaworld_steps_per_s`` and
``sac_metaworld_vs_bound``. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from rainbow_profile import batch_of, timed  # noqa: E402


def build():
    """SAC on metaworld-5's first train task in this process, and that task's id."""
    import torch

    from harness.rl.train import TrainConfig, build_algorithm
    from tasksets.registry import load_taskset

    torch.set_num_threads(1)
    task = load_taskset("metaworld-5").split("train")[0].id
    algo, _ = build_algorithm(TrainConfig(taskset="metaworld-5", tasks=[task], algo="sac",
                                          steps=10**6, intrinsic="none", num_env_runners=0))
    return algo, task


def bare_update(algo, updates: int) -> dict:
    from ray.rllib.core import DEFAULT_MODULE_ID

    learner = algo.learner_group._learner
    module = learner.module[DEFAULT_MODULE_ID]
    config = algo.config
    batch = batch_of(module, config.train_batch_size_per_learner, n_step=1)

    def update():
        learner._update({DEFAULT_MODULE_ID: batch})

    out = {"batch": config.train_batch_size_per_learner,
           "policy_frequency": config.policy_frequency,
           "params": sum(p.numel() for p in module.parameters()),
           "update_ms": timed(lambda: (update(), update()), updates) / 2}
    # which of the next two updates steps the policy: the learner counts its critic updates
    first_full = learner.critic_updates % max(1, config.policy_frequency) == 0
    full, critic = [], []
    for i in range(2 * updates):
        is_full = (i % 2 == 0) == first_full
        t = time.perf_counter()
        update()
        (full if is_full else critic).append(1000 * (time.perf_counter() - t))
    out["full_update_ms"] = statistics.median(full)
    out["critic_update_ms"] = statistics.median(critic)
    out["forward_train_ms"] = timed(lambda: module.forward_train(batch), updates)
    out["updates_per_env_step"] = (config.training_intensity
                                   / config.train_batch_size_per_learner)
    learner.metrics.reduce()  # drop what the timed calls logged
    return out


def env_step_us(algo, steps: int = 300) -> float:
    """Microseconds per step of the run's own env (one Meta-World product env)."""
    env = algo.env_runner.env
    env.reset(seed=0)
    space = env.action_space
    space.seed(0)
    actions = [space.sample() for _ in range(50)]
    t = time.perf_counter()
    for i in range(steps):
        env.step(actions[i % 50])
    return 1e6 * (time.perf_counter() - t) / steps


def profile(updates: int = 20, env_steps: int = 0) -> dict:
    """Every figure of the module docstring, as one dict (``benchmarks/train_throughput.py
    --part sac`` takes the bound from it)."""
    from harness.provenance import provenance

    algo, task = build()
    out = {"benchmark": "sac_profile", "task": task, **provenance(),
           **bare_update(algo, updates), "env_step_us": env_step_us(algo)}
    algo.stop()
    per_step_s = out["update_ms"] / 1000 * out["updates_per_env_step"] + out["env_step_us"] / 1e6
    out["bound_steps_per_s"] = 1 / per_step_s
    for k, v in out.items():
        if isinstance(v, float):
            print(f"{k}: {v:.3f}", flush=True)
    if env_steps:
        from train_throughput import LEARNING_STARTS, harness_sac

        out["sac_metaworld_steps_per_s"] = harness_sac(LEARNING_STARTS + env_steps)
        out["sac_metaworld_vs_bound"] = (out["sac_metaworld_steps_per_s"]
                                         / out["bound_steps_per_s"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--env-steps", type=int, default=0)
    args = p.parse_args()
    print(json.dumps(profile(args.updates, args.env_steps)))


if __name__ == "__main__":
    main()
