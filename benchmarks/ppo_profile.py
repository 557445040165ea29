"""Where one PPO training iteration on xland-10 spends its time: RLlib's own step and the lean one.

    python benchmarks/ppo_profile.py [--iterations 3] [--num-envs 256] [--rollout-steps 64]
                                     [--epochs 4] [--minibatches 4] [--step rllib|lean|both]

Each step is profiled with cProfile over ``--iterations`` training iterations after warm-up
ones (past every sub-env's first timeout, so every compiled XLand step exists), and the time
is put in buckets by the functions it went through (cumulative time of the outermost matching
call; the buckets do not nest). Defaults are the setting RLlib was first measured at: 256
envs x 64 steps, 4 epochs of 4 minibatches. The last line is one JSON object:
``{step: {bucket: seconds per iteration}}``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# (bucket, file part, function name[, the caller's file part]).
BUCKETS = [
    ("env step (compiled XLand + LARM)", "harness/envs/jax_larm.py", "step"),
    ("module forward (sampling)", "rl_module.py", "forward_exploration"),
    ("module forward (sampling)", "harness/rl/lean_ppo.py", "_policy"),
    ("env-runner connectors", "env_to_module_pipeline.py", "__call__"),
    ("env-runner connectors", "connector_pipeline_v2.py", "__call__",
     "single_agent_env_runner.py"),
    ("episode bookkeeping", "single_agent_episode.py", "add_env_step"),
    ("episode bookkeeping", "single_agent_episode.py", "add_env_reset"),
    ("episode bookkeeping", "single_agent_episode.py", "to_numpy"),
    ("episode bookkeeping", "single_agent_episode.py", "concat_episode"),
    ("episode bookkeeping", "single_agent_episode.py", "cut"),
    ("learner: batch + GAE", "learner_connector_pipeline.py", "__call__"),
    ("learner: batch + GAE", "harness/rl/lean_ppo.py", "gae"),
    ("learner: forward + loss + backward + optimizer", "torch_learner.py", "_uncompiled_update"),
    ("learner: forward + loss + backward + optimizer", "torch_learner.py", "_update"),
    ("metrics", "metrics_logger.py", "reduce"),
    ("weight sync", "env_runner_group.py", "sync_weights"),
]


def build(step: str, taskset: str, overrides: dict):
    """PPO (``step``: the lean training step or RLlib's own) on ``taskset`` in this process,
    the preset with ``overrides``."""
    from harness.rl.train import TrainConfig, build_algorithm

    cfg = TrainConfig(taskset=taskset, algo="ppo", steps=10**9, overrides=overrides)
    algo, _ = build_algorithm(cfg, config_hook=lambda c: c.lean(lean_step=step == "lean"))
    return algo


def bound(algo, calls: int = 20) -> dict:
    """The bare parts of one lean PPO iteration, each timed alone on ``algo``'s own env and
    module (after its run: this steps its env), and the bound they set.

    - ``env_step_ms``: one step of every sub-env (random actions, every reset-slot count
      compiled first);
    - ``forward_ms``: the sampling forward pass over every sub-env (actions, log-probs,
      values);
    - ``update_ms``: one learner update of one minibatch of a real rollout;
    - ``bound_steps_per_s``: env steps per second when an iteration costs only its env steps
      and its epochs x minibatches updates; ``bound_with_sampling_steps_per_s`` adds the
      forward passes, which acting cannot skip.
    """
    import numpy as np
    import torch
    from ray.rllib.core import DEFAULT_MODULE_ID

    from rainbow_profile import timed

    from harness.rl.lean_ppo import torch_threads
    from harness.rl.tensors import map_nested, to_torch

    cfg, env, learner = algo.config, algo._env, algo._learner
    if algo._memory:
        raise ValueError("bound: a recurrent module's minibatches are whole columns; "
                         "time a feed-forward one")
    # each part on the torch threads the training step gives it
    steps, n = algo.rollout_steps, env.num_envs
    env.unwrapped.precompile()
    rng = np.random.default_rng(0)
    env_ms = timed(lambda: env.step(rng.integers(0, env.single_action_space.n, n)), calls)
    obs = env.step(np.zeros(n, np.int64))[0]
    with torch_threads(cfg.torch_threads), torch_threads(cfg.sample_threads):
        forward_ms = timed(lambda: algo._policy(obs, commit=False), calls)
    with torch_threads(cfg.torch_threads):
        batch, size = algo.batch_of(algo._rollout(steps))
        minibatches = algo.minibatches
        rows = torch.arange(size // minibatches)
        tensors = to_torch(batch, learner._device)
        # each call takes its rows afresh, as the training step does: a minibatch is a new
        # tensor, so nothing the encoder derives from one batch carries to the next
        update_ms = timed(lambda: learner._update(
            {DEFAULT_MODULE_ID: map_nested(tensors, lambda x: x[rows])}), calls)
    updates = cfg.num_epochs * minibatches
    per_iteration = steps * env_ms + updates * update_ms
    return {"envs": n, "rollout_steps": steps, "updates_per_iteration": updates,
            "minibatch": len(rows), "env_step_ms": env_ms, "forward_ms": forward_ms,
            "update_ms": update_ms,
            "bound_steps_per_s": 1000 * steps * n / per_iteration,
            "bound_with_sampling_steps_per_s":
                1000 * steps * n / (per_iteration + steps * forward_ms)}


def profile(step: str, args) -> dict:
    algo = build(step, args.taskset, {
        "num_envs": args.num_envs, "rollout_steps": args.rollout_steps,
        "update_epochs": args.epochs, "num_minibatches": args.minibatches,
        "torch_threads": args.torch_threads})
    # Warm up past every sub-env's first timeout (243 steps on 9x9): the vector env compiles
    # one step per reset-slot count, and the first mass timeout needs the largest.
    for _ in range(args.warmup or -(-260 // args.rollout_steps)):
        algo.train()
    prof = cProfile.Profile()
    start = time.perf_counter()
    prof.enable()
    for _ in range(args.iterations):
        result = algo.train()
    prof.disable()
    wall = (time.perf_counter() - start) / args.iterations
    steps = result["env_runners"]["num_env_steps_sampled_lifetime"]
    algo.stop()
    stats = pstats.Stats(prof).stats  # {(file, line, fn): (cc, nc, tt, ct, callers)}
    totals: dict[str, float] = {}
    def matches(name, file, fn, caller=None):
        return any(b[0] == name and b[1] in file and b[2] == fn and
                   (len(b) < 4 or caller is None or b[3] in caller) for b in BUCKETS)

    for name in dict.fromkeys(b[0] for b in BUCKETS):
        ct = 0.0
        for (file, _, fn), (_, _, _, cum, callers) in stats.items():
            if not matches(name, file, fn):
                continue
            for (cf, _, cfn), (_, _, _, cum_from) in callers.items():
                # calls from the right place, and only the outermost of a bucket's frames
                if matches(name, file, fn, cf) and not matches(name, cf, cfn):
                    ct += cum_from
        totals[name] = ct / args.iterations
    per_iteration = steps / (args.iterations + (args.warmup or -(-260 // args.rollout_steps)))
    out = {"wall_s_per_iteration": wall, "env_steps_per_iteration": per_iteration,
           "env_steps_per_s": per_iteration / wall,
           **{k: round(v, 4) for k, v in totals.items()}}
    out["other"] = round(wall - sum(totals.values()), 4)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="xland-10",
                   help="a vectorized task set (xland-*, craftax-*)")
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--warmup", type=int, default=0,
                   help="iterations before profiling (0: past the first timeout of every env)")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--rollout-steps", type=int, default=64)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--step", choices=["rllib", "lean", "both"], default="both")
    args = p.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    out = {}
    for step in (["rllib", "lean"] if args.step == "both" else [args.step]):
        out[step] = profile(step, args)
        print(f"{step}: " + ", ".join(f"{k} {v:.3f}" for k, v in out[step].items()),
              flush=True)
    print(json.dumps({"benchmark": "ppo_profile", "setting": vars(args), **out}))


if __name__ == "__main__":
    main()
