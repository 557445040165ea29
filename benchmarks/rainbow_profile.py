"""Where Rainbow's learner update on xland-10 spends its time, and the bound it sets.

    python benchmarks/rainbow_profile.py [--updates 300] [--batch 32] [--train-freq 4]
                                         [--env-steps 20000]

One process, one torch thread, the ``rainbow`` preset's module (51 atoms, dueling, double Q)
on xland-10's product observations. Timed in the same process on the same batch:

- ``update_ms``: ``Learner._update`` on one batch (what the lean DQN step calls per update),
  with the harness's loss (:class:`harness.rl.lean_dqn.LeanDQNTorchLearner`: the projection
  as scatter-adds, only the statistics something reads), and ``rllib_loss_update_ms``, the
  same with RLlib's own loss (its one-hot projection, its per-update statistics);
- its parts: the module's ``forward_train`` (online on s and s' in one pass, target on s'),
  ``rllib_loss_ms`` and ``lean_loss_ms`` on the same forward output, and
  ``forward_loss_backward_step_ms`` (forward, lean loss, backward, Adam: the bare update);
- ``env_step_us``: the compiled XLand step with every LARM, per env step, at 256 envs;
- ``bound_steps_per_s``: the env steps per second the table's ratio (one update of ``--batch``
  per ``--train-freq`` env steps) allows: 1 / (bare update / train_freq + env step).

With ``--env-steps N`` it also trains ``harness train --algo rainbow`` for N env steps past
learning start and reports ``rainbow_xland_steps_per_s`` and ``rainbow_xland_vs_bound``. The last
line is one JSON object.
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


def timed(fn, n: int) -> float:
    """Median milliseconds of ``fn()`` over ``n`` calls (after 10 warm-up calls)."""
    for _ in range(10):
        fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def batch_of(module, n: int, n_step: int = 3, seed: int = 0) -> dict:
    """A replayed batch as the lean off-policy step hands it to the learner (DQN's and SAC's):
    observations of the module's space, actions of its action space, rewards, terminations,
    n-step lengths and weights."""
    import numpy as np
    import torch
    from ray.rllib.core.columns import Columns

    from harness.rl.tensors import to_torch

    space, actions = module.observation_space, module.action_space
    space.seed(seed)
    actions.seed(seed)
    rng = np.random.default_rng(seed)

    def obs():
        return {k: np.stack([space[k].sample() for _ in range(n)]) for k in space}

    batch = {Columns.OBS: obs(), Columns.NEXT_OBS: obs(),
             Columns.ACTIONS: np.stack([actions.sample() for _ in range(n)]),
             Columns.REWARDS: rng.random(n).astype(np.float32),
             Columns.TERMINATEDS: rng.random(n) < 0.1,
             "n_step": np.full(n, n_step, np.float32), "weights": np.ones(n, np.float32)}
    out = to_torch(batch, torch.device("cpu"))
    out[Columns.TERMINATEDS] = out[Columns.TERMINATEDS].bool()
    return out


def build(num_envs: int = 256):
    """Rainbow on xland-10 in this process (no remote runner): its learner and its env."""
    import torch

    from harness.rl.train import TrainConfig, build_algorithm

    torch.set_num_threads(1)
    algo, _ = build_algorithm(TrainConfig(taskset="xland-10", algo="rainbow", steps=10**6,
                                          num_env_runners=0, num_envs_per_env_runner=num_envs))
    return algo


def bare_update(algo, updates: int, batch_size: int) -> dict:
    from ray.rllib.core import DEFAULT_MODULE_ID

    learner = algo.learner_group._learner
    module = learner.module[DEFAULT_MODULE_ID]
    batch = batch_of(module, batch_size)
    mid, config = DEFAULT_MODULE_ID, learner.config.get_config_for_module(DEFAULT_MODULE_ID)
    import types

    from ray.rllib.algorithms.dqn.torch.dqn_torch_learner import DQNTorchLearner

    out = {"update_ms": timed(lambda: learner._update({mid: batch}), updates)}
    # the same update with RLlib's own loss (the harness's learner before its lean loss)
    learner.compute_loss_for_module = types.MethodType(DQNTorchLearner.compute_loss_for_module,
                                                       learner)
    out["rllib_loss_update_ms"] = timed(lambda: learner._update({mid: batch}), updates)
    del learner.compute_loss_for_module
    learner.metrics.reduce()
    out["forward_train_ms"] = timed(lambda: module.forward_train(batch), updates)
    fwd = module.forward_train(batch)
    rllib_loss = types.MethodType(DQNTorchLearner.compute_loss_for_module, learner)
    out["rllib_loss_ms"] = timed(lambda: rllib_loss(module_id=mid, config=config, batch=batch,
                                                    fwd_out=fwd), updates)
    out["lean_loss_ms"] = timed(lambda: learner.compute_loss_for_module(
        module_id=mid, config=config, batch=batch, fwd_out=fwd), updates)
    optim = learner.get_optimizer(mid)

    def backward():
        loss = learner.compute_loss_for_module(module_id=mid, config=config, batch=batch,
                                               fwd_out=module.forward_train(batch))
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    out["forward_loss_backward_step_ms"] = timed(backward, updates)
    learner.metrics.reduce()  # drop what the timed calls logged
    return out


def env_step_us(algo, steps: int = 200) -> float:
    """Microseconds per env step of the algorithm's compiled xland-10 vector env with every
    LARM."""
    import numpy as np

    env = algo.env_runner.env
    env.reset(seed=0)
    space = env.action_space
    space.seed(0)
    actions = [space.sample() for _ in range(32)]
    n = int(np.size(actions[0]))  # sub-envs stepped per call
    for i in range(20):  # compile what the first steps take
        env.step(actions[i % 32])
    t = time.perf_counter()
    for i in range(steps):
        env.step(actions[i % 32])
    took = time.perf_counter() - t
    return 1e6 * took / (steps * n)


def train_rate(env_steps: int, starts: int = 2_000) -> float:
    """``harness train --algo rainbow`` on xland-10 (its defaults: one process, 80 sub-envs
    stepped 4 times per training step): env steps/s from learning start on."""
    from harness.rl.train import TrainConfig, build_algorithm

    algo, _ = build_algorithm(TrainConfig(taskset="xland-10", algo="rainbow",
                                          steps=starts + env_steps,
                                          overrides={"learning_starts": starts}))
    done, t_learn, at_learn = 0, None, 0
    while done < starts + env_steps:
        done = algo.train()["env_runners"]["num_env_steps_sampled_lifetime"]
        if t_learn is None and done >= starts:
            t_learn, at_learn = time.perf_counter(), done
    rate = (done - at_learn) / (time.perf_counter() - t_learn)
    algo.stop()
    return rate


def profile(updates: int = 300, batch: int = 32, train_freq: int = 4,
            env_steps: int = 0) -> dict:
    """Every figure of the module docstring, as one dict (``benchmarks/train_throughput.py
    --part rainbow`` takes it too)."""
    from harness.provenance import provenance

    algo = build()
    out = {"benchmark": "rainbow_profile", "batch": batch, **provenance(),
           **bare_update(algo, updates, batch), "env_step_us": env_step_us(algo)}
    algo.stop()
    # the bound: the bare update (forward, loss, backward, Adam) at the table's ratio, plus the
    # env's own step; what Learner._update adds around it is glue the bound does not allow
    per_step_s = (out["forward_loss_backward_step_ms"] / 1000 / train_freq
                  + out["env_step_us"] / 1e6)
    out["bound_steps_per_s"] = 1 / per_step_s
    for k, v in out.items():
        if isinstance(v, float):
            print(f"{k}: {v:.3f}", flush=True)
    if env_steps:
        out["rainbow_xland_steps_per_s"] = train_rate(env_steps)
        out["rainbow_xland_vs_bound"] = out["rainbow_xland_steps_per_s"] / out["bound_steps_per_s"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--train-freq", type=int, default=4)
    p.add_argument("--env-steps", type=int, default=0)
    args = p.parse_args()
    print(json.dumps(profile(args.updates, args.batch, args.train_freq, args.env_steps)))


if __name__ == "__main__":
    main()
