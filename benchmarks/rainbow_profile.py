"""Where Rainbow's learner update on xland-10 spends its time, and the bound it sets.

    python benchmarks/rainbow_profile.py [--updates 300] [--batch 32] [--train-freq 4]
                                         [--env-steps 20000] [--repeats 3]
                                         [--save PATH.json]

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
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # record, train_throughput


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


def cleanrl_rate(env_steps: int, starts: int = 2_000, seed: int = 0) -> float:
    """A CleanRL-style Rainbow loop (``c51.py`` with Rainbow's n-step 3, prioritized replay,
    dueling heads and double Q) on the same compiled xland-10 vector env (80 sub-envs stepped
    4 times, then 80 updates of 32: the table's ratio) and the same RLlib module, stepping
    CleanRL's default Adam (the harness's learner steps it fused), with none of RLlib's
    runner, connectors, replay buffer or Learner: env steps/s from learning start on. The
    replay keeps steps as [time, sub-env] arrays and forms n-step
    windows when it samples them (gymnasium's next-step autoreset: the step after an episode's
    end is a reset, never a transition's start)."""
    import numpy as np
    import torch
    from ray.rllib.algorithms.dqn.dqn_learner import (ATOMS, QF_LOGITS, QF_NEXT_PREDS,
                                                      QF_TARGET_NEXT_PROBS)
    from ray.rllib.core import DEFAULT_MODULE_ID
    from ray.rllib.core.columns import Columns

    from harness.rl.algos.dqn import VECTOR_REPLAY_ENVS, VECTOR_REPLAY_STEPS
    from harness.rl.lean_replay import SumTree
    from harness.rl.presets import preset

    p = preset("rainbow")
    n_envs, n, gamma, batch = VECTOR_REPLAY_ENVS, p["n_step"], p["gamma"], p["batch_size"]
    algo = build(n_envs)
    module = algo.learner_group._learner.module[DEFAULT_MODULE_ID]
    env = algo.env_runner.env
    opt = torch.optim.Adam([w for name, w in module.named_parameters() if "_target" not in name],
                           lr=p["lr"])  # CleanRL's: torch's default implementation
    rows = (starts + env_steps) // n_envs + 2 * VECTOR_REPLAY_STEPS + n
    obs, _ = env.reset(seed=seed)
    store = {k: np.zeros((rows, *v.shape), v.dtype) for k, v in obs.items()}
    act = np.zeros((rows, n_envs), np.int64)
    rew, done, term = (np.zeros((rows, n_envs), np.float32) for _ in range(3))
    tree, max_priority = SumTree(rows * n_envs), 1.0
    rng = np.random.default_rng(seed)
    support = torch.linspace(p["v_min"], p["v_max"], p["atoms"])
    dz = (p["v_max"] - p["v_min"]) / (p["atoms"] - 1)
    total = p["total_timesteps"]  # the schedules run over the table's whole run
    t, t_learn, since_target = 0, None, 0
    while t * n_envs < starts + env_steps:
        for _ in range(VECTOR_REPLAY_STEPS):
            eps = max(p["epsilon_end"], 1 - t * n_envs / (p["exploration_fraction"] * total))
            with torch.no_grad():
                greedy = module.forward_inference(
                    {Columns.OBS: {k: torch.from_numpy(v) for k, v in obs.items()}}
                )[Columns.ACTIONS].numpy()
            action = np.where(rng.random(n_envs) < eps, rng.integers(env.single_action_space.n,
                                                                     size=n_envs), greedy)
            for k, v in obs.items():
                store[k][t] = v
            obs, r, te, tr, _ = env.step(action)
            act[t], rew[t], term[t], done[t] = action, r, te, te | tr
            if t >= n:  # the window starting at t - n is complete; a reset step starts none
                start = t - n
                valid = done[start - 1] == 0 if start else np.ones(n_envs, bool)
                tree.update(start * n_envs + np.arange(n_envs), valid * max_priority)
            t += 1
        if t * n_envs < starts:
            continue
        if t_learn is None:
            t_learn, at_learn = time.perf_counter(), t * n_envs
        beta = p["per_beta0"] + (1 - p["per_beta0"]) * min(1.0, t * n_envs / total)
        for _ in range(VECTOR_REPLAY_STEPS * n_envs * 8 // batch):  # the table's 8 per step
            flat = tree.sample(batch, rng)
            ts, es = flat // n_envs, flat % n_envs
            window = ts[:, None] + np.arange(n)
            alive = np.cumprod(np.concatenate([np.ones((batch, 1)), 1 - done[window[:, :-1],
                                                                           es[:, None]]], 1), 1)
            steps = alive.sum(1).astype(np.int64)
            ret = (rew[window, es[:, None]] * alive * gamma ** np.arange(n)).sum(1)
            end = ts + steps
            discount = gamma ** steps * (1 - term[end - 1, es])
            prob = tree.tree[flat + tree.size] / tree.total
            weights = (len(prob) * prob) ** -beta
            fwd = module.forward_train({
                Columns.OBS: {k: torch.from_numpy(v[ts, es]) for k, v in store.items()},
                Columns.NEXT_OBS: {k: torch.from_numpy(v[end, es]) for k, v in store.items()}})
            with torch.no_grad():  # c51.py's projection of the target distribution
                best = fwd[QF_NEXT_PREDS].argmax(-1)  # double Q: the online net's choice
                next_probs = fwd[QF_TARGET_NEXT_PROBS][np.arange(batch), best]
                tz = (torch.from_numpy(ret).float()[:, None] + torch.from_numpy(
                    discount).float()[:, None] * support).clamp(p["v_min"], p["v_max"])
                b = (tz - p["v_min"]) / dz
                low, high = b.floor().long(), b.ceil().long()
                target = torch.zeros_like(next_probs)
                target.scatter_add_(1, low, next_probs * (high.float() - b + (low == high)))
                target.scatter_add_(1, high, next_probs * (b - low.float()))
            logits = fwd[QF_LOGITS][np.arange(batch), act[ts, es]]
            td = -(target * torch.log_softmax(logits, -1)).sum(-1)
            loss = (torch.from_numpy(weights / weights.max()).float() * td).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            priority = (td.detach().numpy() + 1e-6) ** p["per_alpha"]
            tree.update(flat, priority)
            max_priority = max(max_priority, float(priority.max()))
        since_target += VECTOR_REPLAY_STEPS * n_envs
        if since_target >= p["target_update_freq"]:
            since_target = 0
            for main, target_net in module.get_target_network_pairs():
                target_net.load_state_dict(main.state_dict())
    assert fwd[ATOMS].shape[-1] == p["atoms"]  # the module is the preset's distribution
    rate = (t * n_envs - at_learn) / (time.perf_counter() - t_learn)
    algo.stop()
    return rate


def profile(updates: int = 300, batch: int = 32, train_freq: int = 4,
            env_steps: int = 0, repeats: int = 1) -> dict:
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
    if env_steps:  # the run and the loop interleaved, so that host drift hits both
        from train_throughput import spread

        pairs = [(train_rate(env_steps), cleanrl_rate(env_steps)) for _ in range(repeats)]
        runs, loops = zip(*pairs)
        out["rainbow_xland_steps_per_s"] = statistics.median(runs)
        out["rainbow_xland_vs_bound"] = out["rainbow_xland_steps_per_s"] / out["bound_steps_per_s"]
        out["rainbow_cleanrl_steps_per_s"] = statistics.median(loops)
        ratios = [r / c for r, c in pairs]
        out["rainbow_vs_cleanrl"] = statistics.median(ratios)
        out["rainbow_vs_cleanrl_spread"] = spread(ratios)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--train-freq", type=int, default=4)
    p.add_argument("--env-steps", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1,
                   help="pairs of (run, loop) with --env-steps; medians are reported")
    p.add_argument("--save", metavar="PATH", help="also keep the result as a record (command, "
                   "sha, date, host, protocol) at PATH, a docs/results/*.json")
    args = p.parse_args()
    out = profile(args.updates, args.batch, args.train_freq, args.env_steps, args.repeats)
    from record import save

    save(args.save, what="Rainbow (the rainbow preset: 51 atoms, dueling, double Q, n-step 3, "
         "PER) on xland-10: the bare learner update timed alone, its parts, the bound the "
         "table's ratio allows, and a real run's rate against it and against a CleanRL-style "
         "loop on the same env and module",
         protocol=f"median of {args.updates} timed calls after 10 warm-up calls, one torch "
         "thread, one process; env step = the compiled xland-10 vector env with every LARM at "
         "256 envs, per env step; bound = 1 / (bare update / train_freq + env step); run = "
         "harness train --algo rainbow with its defaults (one process, 80 sub-envs x 4 steps a "
         f"training step), env steps/s from learning start (2,000) over {args.env_steps} "
         f"steps; loop = cleanrl_rate on the same steps; {args.repeats} interleaved pairs "
         "(run, loop), medians", result=out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
