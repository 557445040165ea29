"""Where SAC's learner update on Meta-World spends its time, and the bound it sets.

    python benchmarks/sac_profile.py [--updates 20] [--env-steps 0] [--save PATH.json]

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
``sac_metaworld_vs_bound``, then the same steps of the CleanRL-style loop below
(``cleanrl_rate``), ``sac_cleanrl_steps_per_s`` and ``sac_vs_cleanrl``. The last line is one
JSON object.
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


def cleanrl_rate(env_steps: int, starts: int = 1_000, seed: int = 0) -> float:
    """CleanRL's ``sac_continuous_action.py`` loop on the same Meta-World product env and the
    same RLlib SAC module (a policy, twin critics and their targets over the product encoder):
    a numpy replay, one update of the table's 512 per env step, the policy and the temperature
    on every ``policy_frequency``-th update (the others forward only what the critics' losses
    read, as CleanRL's do), a Polyak target update after each, CleanRL's
    default Adam; none of RLlib's runner, connectors, replay buffer or Learner. Env steps/s
    from ``starts`` on (the step after an episode's end is gymnasium's reset step, which
    starts no transition)."""
    import numpy as np
    import torch
    from ray.rllib.algorithms.sac.sac_learner import QF_PREDS, QF_TWIN_PREDS
    from ray.rllib.core import DEFAULT_MODULE_ID
    from ray.rllib.core.columns import Columns

    from harness.rl.presets import preset

    p = preset("sac")
    algo, _ = build()
    module = algo.learner_group._learner.module[DEFAULT_MODULE_ID]
    env = algo.env_runner.env
    nets = {"critic": (module.qf_encoder, module.qf, module.qf_twin_encoder, module.qf_twin),
            "actor": (module.pi_encoder, module.pi)}
    opts = {k: torch.optim.Adam([w for n in v for w in n.parameters()], lr=p["lr"])
            for k, v in nets.items()}
    log_alpha = torch.zeros(1, requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=p["lr"])
    target_entropy = -float(np.prod(env.single_action_space.shape))
    dist = module.get_train_action_dist_cls()
    cap = starts + env_steps + 1
    obs, _ = env.reset(seed=seed)
    store = {k: np.zeros((cap, *v.shape[1:]), v.dtype) for k, v in obs.items()}
    nxt = {k: np.zeros_like(v) for k, v in store.items()}
    act = np.zeros((cap, *env.single_action_space.shape), np.float32)
    rew, term = np.zeros(cap, np.float32), np.zeros(cap, np.float32)
    rng = np.random.default_rng(seed)
    size, reset_step, t_learn, updates = 0, False, None, 0
    for t in range(starts + env_steps):
        if t == starts:
            t_learn = time.perf_counter()
        with torch.no_grad():
            logits = module.forward_exploration(
                {Columns.OBS: {k: torch.as_tensor(v) for k, v in obs.items()}}
            )[Columns.ACTION_DIST_INPUTS]
            action = dist.from_logits(logits).sample().numpy().clip(-1, 1)
        new, r, te, tr, _ = env.step(action)
        if not reset_step:
            for k in store:
                store[k][size], nxt[k][size] = obs[k][0], new[k][0]
            act[size], rew[size], term[size] = action[0], r[0], te[0]
            size += 1
        reset_step, obs = bool(te[0] or tr[0]), new
        if t < starts:
            continue
        i = rng.integers(size, size=p["batch_size"])
        step_policy = updates % p["policy_frequency"] == 0
        module.critic_only = not step_policy  # CleanRL forms the policy's part on its steps
        fwd = module.forward_train({
            Columns.OBS: {k: torch.from_numpy(v[i]) for k, v in store.items()},
            Columns.NEXT_OBS: {k: torch.from_numpy(v[i]) for k, v in nxt.items()},
            Columns.ACTIONS: torch.from_numpy(act[i])})
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            y = torch.from_numpy(rew[i]) + p["gamma"] * (1 - torch.from_numpy(term[i])) * (
                fwd["q_target_next"] - alpha * fwd["logp_next_resampled"])
        # RLlib's critic loss is Huber's where CleanRL's is the squared error: the same cost,
        # and the loop keeps the harness's objective
        loss = (torch.nn.functional.huber_loss(fwd[QF_PREDS], y)
                + torch.nn.functional.huber_loss(fwd[QF_TWIN_PREDS], y))
        if step_policy:  # q_curr reads the critics without their gradients (RLlib's module)
            loss = loss + (alpha * fwd["logp_resampled"] - fwd["q_curr"]).mean()
        for opt in opts.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        opts["critic"].step()
        if step_policy:
            opts["actor"].step()
            alpha_loss = (-log_alpha.exp() * (fwd["logp_resampled"].detach()
                                              + target_entropy)).mean()
            alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            alpha_opt.step()
        updates += 1
        with torch.no_grad():
            for main, target in module.get_target_network_pairs():
                for w, tw in zip(main.parameters(), target.parameters()):
                    tw.lerp_(w, p["tau"])
    rate = env_steps / (time.perf_counter() - t_learn)
    algo.stop()
    return rate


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
    if env_steps:  # the run, then the CleanRL-style loop on the same steps
        from train_throughput import LEARNING_STARTS, harness_sac

        out["sac_metaworld_steps_per_s"] = harness_sac(LEARNING_STARTS + env_steps)
        out["sac_metaworld_vs_bound"] = (out["sac_metaworld_steps_per_s"]
                                         / out["bound_steps_per_s"])
        out["sac_cleanrl_steps_per_s"] = cleanrl_rate(env_steps, starts=LEARNING_STARTS)
        out["sac_vs_cleanrl"] = out["sac_metaworld_steps_per_s"] / out["sac_cleanrl_steps_per_s"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--env-steps", type=int, default=0)
    p.add_argument("--save", metavar="PATH", help="also keep the result as a record (command, "
                   "sha, date, host, protocol) at PATH, a docs/results/*.json")
    args = p.parse_args()
    out = profile(args.updates, args.env_steps)
    from record import save

    save(args.save, what="SAC (the sac preset: batch 512, one update per env step, policy and "
         "temperature every second update; RLlib's SAC module over the product encoder) on "
         f"Meta-World's {out['task']} task: the learner update timed alone, the bound the "
         "table's ratio allows, and a real run's rate against it and against a CleanRL-style "
         "loop",
         protocol="one process, one torch thread, no exploration bonus; update = "
         "Learner._update on a random batch of 512 from the module's spaces, median over "
         f"{args.updates} pairs (critic-only and full update alternate under the policy "
         "delay); env step = the product env's step, mean over 300; bound = 1 / (update x "
         "updates per env step + env step); run = harness train --algo sac --intrinsic none, "
         f"env steps/s from 1,000 steps of warm-up over {args.env_steps} more; loop = "
         "cleanrl_rate on the same steps", result=out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
