"""Training throughput: env steps/s including learning, as ratios measured in one command.

    python benchmarks/train_throughput.py [--steps 6000] [--repeats 5]
        [--part dqn,crm,intrinsic,sac,ppo,memory,rainbow,craftax|all]

DQN part (DoorKey-8x8, the reference LARM, ``full``, the paper's ratio: one update of batch 32
per 4 env steps, learning from step 1000, one torch thread per process): the harness's DQN and
Rainbow (``harness train --algo dqn|rainbow``: RLlib with the lean training step; by default
one remote env runner samples while the driver learns), the harness's DQN in one process, and
RLlib's own DQN training step, each against the minimal single-file PyTorch DQN loop below
(CleanRL style, one env, one process, the same network: the product encoder plus RLlib's
linear Q head, the same Huber loss and Adam). The runs alternate (loop, harness, loop,
harness, ...) so host drift hits both; the ratio is harness / loop per pair, then the median.
Target: DQN ratio >= 1.0.

PPO part (xland-10's train split, ``harness train --algo ppo``: the lean PPO step with the
``ppo-xland`` preset, 1,024 envs x 16 steps, one epoch of 16 minibatches): ``full`` (the LARM
stepped in the compiled vector env, R_RM paid, z_u shown) against the same run without a LARM
(the bare XLand env, z_u a constant zero, no labeling), and against the single-file JAX PPO of
``benchmarks/ppo_anchor.py`` on the same tasks, LARMs, network shape and batch. Keys:
``xland_ppo_steps_per_s``, ``xland_ppo_anchor_steps_per_s``, ``xland_ppo_vs_anchor`` (median of
per-repeat ratios) and ``ppo_larm_ratio``; ``xland_ppo_shared_steps_per_s`` and
``xland_ppo_shared_vs_anchor`` for ``--hp share_encoder=true``, the anchor's own network shape
(one encoder for actor and critic; the preset keeps RLlib's two). Targets on 2 cores: >= 10,000
steps/s, >= 0.5 of the anchor, LARM ratio >= 0.9.

Memory part: the same PPO on xland-10 at the ``small`` budget's 2 epochs with a GRU of
``--memory`` units after each encoder (``--hp memory=N``) against the feed-forward module,
paired per repeat. Key: ``ppo_memory_ratio`` (recurrent over feed-forward), with its spread.

SAC part: ``harness train --algo sac`` on one Meta-World task with the lean step against RLlib's
own SAC step and against the CleanRL-style loop of ``benchmarks/sac_profile.py`` (the same env,
module and updates in plain PyTorch; ``--sac-steps``, 1,000 of them before learning),
interleaved; keys ``sac_lean_ratio`` and ``sac_vs_cleanrl``; then the bound the table's
update allows (``benchmarks/sac_profile.py``, timed in the same command):
``sac_metaworld_steps_per_s`` (the lean step's) and ``sac_metaworld_vs_bound``.

Rainbow part: ``benchmarks/rainbow_profile.py`` in this command (the bare update of xland-10's
Rainbow, the bound it sets, and ``--rainbow-steps`` of a real run, interleaved with its
CleanRL-style loop ``--repeats`` times): ``rainbow_xland_steps_per_s``,
``rainbow_xland_vs_bound`` and ``rainbow_vs_cleanrl``.

Craftax part: ``harness train --algo ppo`` on craftax-diamond (the paper's PPO table: 4 epochs
of 4 minibatches; torch on ``--craftax-threads``, default 2, where the preset keeps 1) at
``--craftax-envs`` x ``--craftax-rollout`` steps, timed over
``--craftax-iterations`` after a first iteration (the Craftax step's compilation, reported as
``craftax_ppo_first_iteration_s``) with every reset-slot count compiled; then the bare parts on
the same env and module (``benchmarks/ppo_profile.py``'s ``bound``: one env step, one sampling
forward, one minibatch update, each timed alone). Keys: ``craftax_ppo_steps_per_s`` and
``craftax_ppo_vs_bound`` (against env steps plus updates), ``craftax_ppo_vs_bound_with_sampling``
(the forward passes added). Targets: >= 4,000 steps/s at 256 or more envs, >= 0.7 of the bound.

Intrinsic part: ``harness train --algo dqn --intrinsic icm|rnd|disagreement`` against plain DQN,
interleaved; keys ``intrinsic_<name>_dqn_ratio`` (with the bonus over plain).

CRM part: ``harness train --algo dqn --crm`` (counterfactual experience, DoorKey-8x8's four-state
machine) against the same run without it, interleaved; key ``crm_dqn_ratio`` (CRM over plain).

Every ratio is the median of ``--repeats`` interleaved pairs (default 5), with its spread
(``*_spread``: median, min, max). The last line is one JSON object with every rate and ratio.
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

TASKSET, TASK = "minigrid-doorkey", "doorkey-8x8"
LEARNING_STARTS = 1000


def cleanrl_dqn(steps: int, seed: int = 0) -> dict:
    """CleanRL's dqn.py loop, shrunk to what the comparison needs: one env, a numpy replay,
    epsilon-greedy, one update of 32 per 4 steps, a hard target update every 2500 steps."""
    import numpy as np
    import torch
    from torch import nn

    from harness.larm.embeddings import SentenceTransformerEmbedder
    from harness.rl.encoders import ProductEncoderConfig
    from harness.rl.envs import product_env
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.models.base import ENCODER_OUT
    from tasksets.registry import load_taskset

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    task = next(t for t in load_taskset(TASKSET).tasks if t.id == TASK)
    env = product_env(task, SentenceTransformerEmbedder())
    n_actions = env.action_space.n

    class QNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = ProductEncoderConfig.for_space(env.observation_space).build()
            self.q = nn.Linear(256, n_actions)

        def forward(self, obs, larm):
            out = self.encoder({Columns.OBS: {"obs": obs, "larm": larm}})[ENCODER_OUT]
            return self.q(out)

    q, target = QNet(), QNet()
    target.load_state_dict(q.state_dict())
    opt = torch.optim.Adam(q.parameters(), lr=1e-4)
    cap = steps + 1
    img_shape = env.observation_space["obs"].shape
    b_obs, b_next = np.zeros((cap, *img_shape), np.uint8), np.zeros((cap, *img_shape), np.uint8)
    b_larm = np.zeros((cap, 384), np.float32)
    b_next_larm = np.zeros((cap, 384), np.float32)
    b_act, b_rew, b_done = np.zeros(cap, np.int64), np.zeros(cap, np.float32), np.zeros(cap)
    obs, _ = env.reset(seed=seed)
    t_learn = None
    for t in range(steps):
        if t == LEARNING_STARTS:
            t_learn = time.perf_counter()
        eps = max(0.01, 1.0 - t / (0.35 * steps))
        if rng.random() < eps:
            action = int(rng.integers(n_actions))
        else:
            with torch.no_grad():
                action = int(q(torch.from_numpy(obs["obs"][None]),
                               torch.from_numpy(obs["larm"][None])).argmax())
        nxt, reward, term, trunc, _ = env.step(action)
        b_obs[t], b_larm[t], b_act[t], b_rew[t] = obs["obs"], obs["larm"], action, reward
        b_next[t], b_next_larm[t], b_done[t] = nxt["obs"], nxt["larm"], float(term)
        obs = env.reset()[0] if term or trunc else nxt
        if t >= LEARNING_STARTS and t % 4 == 0:
            i = rng.integers(t + 1, size=32)
            with torch.no_grad():
                nq = target(torch.from_numpy(b_next[i]), torch.from_numpy(b_next_larm[i]))
                y = torch.from_numpy(b_rew[i]) + 0.99 * nq.max(1).values * torch.from_numpy(
                    1 - b_done[i]).float()
            pred = q(torch.from_numpy(b_obs[i]), torch.from_numpy(b_larm[i])).gather(
                1, torch.from_numpy(b_act[i])[:, None]).squeeze(1)
            loss = nn.functional.huber_loss(pred, y)
            opt.zero_grad()
            loss.backward()
            opt.step()
        if t % 2500 == 0:
            target.load_state_dict(q.state_dict())
    env.close()
    return {"steps_per_s": (steps - LEARNING_STARTS) / (time.perf_counter() - t_learn),
            "params": sum(p.numel() for p in q.parameters())}


# What the loop is compared with: the harness defaults (one remote runner samples while the
# driver learns), the same all in one process, Rainbow, and RLlib's own DQN training step.
HARNESS_RUNS = {
    "dqn": {"algo": "dqn"},
    "dqn_one_process": {"algo": "dqn", "runners": 0},
    "rainbow": {"algo": "rainbow"},
    "rllib_dqn_step": {"algo": "dqn", "runners": 0, "lean": False},
}


def _trained_rate(cfg, lean: bool):
    """(the built algorithm, its env steps/s after learning starts) over ``cfg.steps``; the
    lean training step, or RLlib's own when ``lean`` is False."""
    from harness.rl.train import build_algorithm

    algo_obj, _ = build_algorithm(cfg, config_hook=lambda c: c.lean(
        lean_step=lean, total_timesteps=c.total_timesteps))
    done, t_learn, at_learn = 0, None, 0
    while done < cfg.steps:
        done = algo_obj.train()["env_runners"]["num_env_steps_sampled_lifetime"]
        if t_learn is None and done >= LEARNING_STARTS:
            t_learn, at_learn = time.perf_counter(), done
    return algo_obj, (done - at_learn) / (time.perf_counter() - t_learn)


def harness_dqn(steps: int, algo: str, lean: bool = True, runners: int | None = None,
                crm: bool = False, intrinsic: str | None = None) -> dict:
    """``harness train --algo dqn|rainbow [--crm]`` for ``steps`` env steps; the rate after
    learning starts (RLlib's own step when ``lean`` is False)."""
    from harness.rl.train import TrainConfig

    cfg = TrainConfig(taskset=TASKSET, tasks=[TASK], algo=algo, steps=steps,
                      num_env_runners=runners, crm=crm, intrinsic=intrinsic,
                      overrides={"learning_starts": LEARNING_STARTS})
    algo_obj, rate = _trained_rate(cfg, lean)
    module = algo_obj.learner_group._learner.module["default_policy"]
    params = sum(p.numel() for n, p in module.named_parameters() if "_target" not in n)
    algo_obj.stop()
    return {"steps_per_s": rate, "params": params}


def harness_sac(steps: int, lean: bool = True) -> float:
    """``harness train --algo sac`` on one Meta-World task for ``steps`` env steps (no bonus,
    so that RLlib's own step can run it too); the rate after learning starts."""
    from harness.rl.train import TrainConfig
    from tasksets.registry import load_taskset

    task = load_taskset("metaworld-5").split("train")[0].id
    cfg = TrainConfig(taskset="metaworld-5", tasks=[task], algo="sac", steps=steps,
                      intrinsic="none", overrides={"learning_starts": LEARNING_STARTS})
    algo_obj, rate = _trained_rate(cfg, lean)
    algo_obj.stop()
    return rate


def ppo_xland(with_larm: bool, steps: int, **overrides) -> float:
    """Median env steps/s over PPO's iterations on xland-10 with the ``ppo-xland`` preset
    (the first iteration, which compiles the XLand step, left out)."""
    from harness.rl.train import TrainConfig, train

    cfg = TrainConfig(taskset="xland-10", algo="ppo", steps=steps,
                      variant="full" if with_larm else "baseline", with_larm=with_larm,
                      out=os.path.join(ROOT, "runs", "bench-throughput"), checkpoint_every=10**6,
                      overrides=overrides)
    rates = [c["env_steps_per_s"] for c in train(cfg, progress=False)["curve"][1:]]
    return statistics.median(rates)


def ppo_anchor(steps: int) -> float:
    """The single-file JAX PPO (benchmarks/ppo_anchor.py) on the same tasks and batch."""
    from ppo_anchor import anchor

    from harness.rl.presets import preset

    p = preset("ppo-xland")
    batch = p["num_envs"] * p["rollout_steps"]
    return anchor("xland-10", p["num_envs"], p["rollout_steps"], p["num_minibatches"],
                  p["update_epochs"], p["lr"], iterations=max(1, steps // batch - 1))[
                      "steps_per_s"]


def craftax_ppo(num_envs: int, rollout_steps: int, iterations: int, threads: int) -> dict:
    """The lean PPO step on craftax-diamond, timed over ``iterations``, against its bound,
    torch on ``threads`` threads."""
    from ppo_profile import bound, build

    algo = build("lean", "craftax-diamond", {"num_envs": num_envs, "rollout_steps": rollout_steps,
                                              "torch_threads": threads})
    t0 = time.perf_counter()
    algo.train()  # compiles the Craftax step
    first = time.perf_counter() - t0
    algo._env.unwrapped.precompile()
    t0 = time.perf_counter()
    for _ in range(iterations):
        algo.train()
    rate = iterations * num_envs * rollout_steps / (time.perf_counter() - t0)
    parts = bound(algo)
    algo.stop()
    return {"craftax_ppo_steps_per_s": rate, "craftax_ppo_first_iteration_s": first,
            **{f"craftax_ppo_{k}": v for k, v in parts.items()},
            "craftax_ppo_vs_bound": rate / parts["bound_steps_per_s"],
            "craftax_ppo_vs_bound_with_sampling":
                rate / parts["bound_with_sampling_steps_per_s"]}


def spread(values) -> dict:
    """Median, min and max of a list of per-pair figures."""
    values = list(values)
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "pairs": len(values)}


PARTS = ("dqn", "crm", "intrinsic", "sac", "ppo", "memory", "rainbow", "craftax")


def parts_of(text: str) -> set[str]:
    """``--part dqn,sac`` as a set; ``all`` is every part."""
    parts = {p.strip() for p in text.split(",") if p.strip()}
    unknown = parts - set(PARTS) - {"all"}
    if unknown or not parts:
        raise argparse.ArgumentTypeError(f"{text!r}: give some of {', '.join(PARTS)} "
                                         "or all")
    return set(PARTS) if "all" in parts else parts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--repeats", type=int, default=5, help="interleaved pairs per figure")
    p.add_argument("--ppo-steps", type=int, default=163840)
    p.add_argument("--memory", type=int, default=128, help="GRU units of the memory part")
    p.add_argument("--part", type=parts_of, default="all",
                   help=f"comma-separated, of {', '.join(PARTS)} (or all)")
    p.add_argument("--sac-steps", type=int, default=1500)
    p.add_argument("--rainbow-steps", type=int, default=20000,
                   help="Rainbow's env steps on xland-10 past learning start")
    p.add_argument("--save", metavar="PATH", help="also keep the result as a record (command, "
                   "git sha, date, machine, protocol) at PATH, e.g. docs/results/NAME.json")
    p.add_argument("--craftax-envs", type=int, default=256)
    p.add_argument("--craftax-rollout", type=int, default=32, help="steps per env an iteration")
    p.add_argument("--craftax-iterations", type=int, default=6)
    p.add_argument("--craftax-threads", type=int, default=2,
                   help="torch threads of the Craftax part (--hp torch_threads; preset: 1)")
    p.add_argument("--against", nargs="+", default=list(HARNESS_RUNS), choices=list(HARNESS_RUNS),
                   help="what the DQN part compares with the loop")
    args = p.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    out: dict = {"benchmark": "train_throughput", "steps": args.steps}
    if "dqn" in args.part:
        runs = {"cleanrl": [], **{name: [] for name in args.against}}
        for r in range(args.repeats):
            for name in args.against:
                base = cleanrl_dqn(args.steps, seed=r)
                runs["cleanrl"].append(base["steps_per_s"])
                res = harness_dqn(args.steps, **HARNESS_RUNS[name])
                runs[name].append((res["steps_per_s"], base["steps_per_s"]))
                out.setdefault("params", {"cleanrl": base["params"]})[name] = res["params"]
                print(f"repeat {r} {name}: {res['steps_per_s']:.0f} steps/s against the loop's "
                      f"{base['steps_per_s']:.0f}", flush=True)
        out["cleanrl_steps_per_s"] = statistics.median(runs.pop("cleanrl"))
        for name, pairs in runs.items():
            out[f"{name}_steps_per_s"] = statistics.median(h for h, _ in pairs)
            out[f"{name}_ratio"] = statistics.median(h / b for h, b in pairs)
            out[f"{name}_ratio_spread"] = spread(h / b for h, b in pairs)
    if "crm" in args.part:  # DQN with counterfactual experience over plain DQN
        pairs = []
        for r in range(args.repeats):
            plain = harness_dqn(args.steps, "dqn")["steps_per_s"]
            crm = harness_dqn(args.steps, "dqn", crm=True)["steps_per_s"]
            pairs.append((crm, plain))
            print(f"repeat {r} DQN: with CRM {crm:.0f} steps/s, plain {plain:.0f}", flush=True)
        out["crm_dqn_steps_per_s"] = statistics.median(c for c, _ in pairs)
        out["plain_dqn_steps_per_s"] = statistics.median(p for _, p in pairs)
        out["crm_dqn_ratio"] = statistics.median(c / p for c, p in pairs)
        out["crm_dqn_ratio_spread"] = spread(c / p for c, p in pairs)
    if "intrinsic" in args.part:  # DQN with each exploration bonus over plain DQN
        pairs = {name: [] for name in ("icm", "rnd", "disagreement")}
        for r in range(args.repeats):
            plain = harness_dqn(args.steps, "dqn")["steps_per_s"]
            for name in pairs:
                rate = harness_dqn(args.steps, "dqn", intrinsic=name)["steps_per_s"]
                pairs[name].append((rate, plain))
                print(f"repeat {r} DQN + {name}: {rate:.0f} steps/s, plain {plain:.0f}",
                      flush=True)
        for name, runs in pairs.items():
            out[f"intrinsic_{name}_dqn_ratio"] = statistics.median(b / p for b, p in runs)
            out[f"intrinsic_{name}_dqn_ratio_spread"] = spread(b / p for b, p in runs)
    if "sac" in args.part:  # the lean step against RLlib's own SAC step and a CleanRL loop
        from sac_profile import cleanrl_rate as sac_cleanrl

        pairs = []
        for r in range(args.repeats):
            lean = harness_sac(args.sac_steps, lean=True)
            rllib = harness_sac(args.sac_steps, lean=False)
            loop = sac_cleanrl(args.sac_steps - LEARNING_STARTS, starts=LEARNING_STARTS)
            pairs.append((lean, rllib, loop))
            print(f"repeat {r} SAC: lean step {lean:.1f} steps/s, RLlib's {rllib:.1f}, "
                  f"CleanRL-style loop {loop:.1f}", flush=True)
        out["sac_lean_steps_per_s"] = statistics.median(a for a, _, _ in pairs)
        out["sac_rllib_steps_per_s"] = statistics.median(b for _, b, _ in pairs)
        out["sac_cleanrl_steps_per_s"] = statistics.median(c for _, _, c in pairs)
        out["sac_lean_ratio"] = statistics.median(a / b for a, b, _ in pairs)
        out["sac_lean_ratio_spread"] = spread(a / b for a, b, _ in pairs)
        out["sac_vs_cleanrl"] = statistics.median(a / c for a, _, c in pairs)
        out["sac_vs_cleanrl_spread"] = spread(a / c for a, _, c in pairs)
        # the bound the table's update allows, timed in this command (benchmarks/sac_profile.py)
        from sac_profile import profile as sac_profile

        bound = sac_profile(updates=10)["bound_steps_per_s"]
        out["sac_bound_steps_per_s"] = bound
        out["sac_metaworld_steps_per_s"] = out["sac_lean_steps_per_s"]
        out["sac_metaworld_vs_bound"] = out["sac_lean_steps_per_s"] / bound
    if "rainbow" in args.part:  # Rainbow on xland-10 against its bound (rainbow_profile.py)
        from rainbow_profile import profile as rainbow_profile

        res = rainbow_profile(updates=300, env_steps=args.rainbow_steps, repeats=args.repeats)
        out["rainbow_bound_steps_per_s"] = res["bound_steps_per_s"]
        for key in ("rainbow_xland_steps_per_s", "rainbow_xland_vs_bound",
                    "rainbow_cleanrl_steps_per_s", "rainbow_vs_cleanrl",
                    "rainbow_vs_cleanrl_spread"):
            out[key] = res[key]
    if "craftax" in args.part:
        out |= craftax_ppo(args.craftax_envs, args.craftax_rollout, args.craftax_iterations,
                           args.craftax_threads)
        print(f"Craftax PPO x{args.craftax_envs}: {out['craftax_ppo_steps_per_s']:.0f} steps/s, "
              f"{out['craftax_ppo_vs_bound']:.2f} of the bound "
              f"({out['craftax_ppo_bound_steps_per_s']:.0f}; env step "
              f"{out['craftax_ppo_env_step_ms']:.1f} ms, forward "
              f"{out['craftax_ppo_forward_ms']:.1f} ms, update {out['craftax_ppo_update_ms']:.1f} "
              f"ms x {out['craftax_ppo_updates_per_iteration']})", flush=True)
    if "memory" in args.part:
        pairs = []
        for r in range(args.repeats):
            plain = ppo_xland(True, args.ppo_steps, update_epochs=2)
            gru = ppo_xland(True, args.ppo_steps, update_epochs=2, memory=args.memory)
            pairs.append((gru, plain))
            print(f"repeat {r} PPO xland-10, 2 epochs: GRU {args.memory} {gru:.0f} steps/s, "
                  f"feed-forward {plain:.0f}", flush=True)
        out["ppo_memory_steps_per_s"] = statistics.median(a for a, _ in pairs)
        out["ppo_feedforward_steps_per_s"] = statistics.median(b for _, b in pairs)
        out["ppo_memory_ratio"] = statistics.median(a / b for a, b in pairs)
        out["ppo_memory_ratio_spread"] = spread(a / b for a, b in pairs)
    if "ppo" in args.part:
        larm_ratios, anchor_ratios, shared_ratios = [], [], []
        for r in range(args.repeats):  # bare, full and the anchor back to back per repeat
            bare = ppo_xland(False, args.ppo_steps)
            full = ppo_xland(True, args.ppo_steps)
            anchor = ppo_anchor(args.ppo_steps)
            shared = ppo_xland(True, args.ppo_steps, share_encoder=True)  # the anchor's network
            larm_ratios.append(full / bare)
            anchor_ratios.append(full / anchor)
            shared_ratios.append(shared / anchor)
            print(f"repeat {r} PPO xland-10: with LARM {full:.0f} steps/s, without {bare:.0f}, "
                  f"one shared encoder {shared:.0f}, JAX anchor {anchor:.0f}", flush=True)
            out.setdefault("ppo_shared_encoder_steps_per_s", []).append(shared)
            out.setdefault("ppo_with_larm_steps_per_s", []).append(full)
            out.setdefault("ppo_without_larm_steps_per_s", []).append(bare)
            out.setdefault("ppo_anchor_steps_per_s", []).append(anchor)
        out["xland_ppo_steps_per_s"] = statistics.median(out["ppo_with_larm_steps_per_s"])
        out["xland_ppo_anchor_steps_per_s"] = statistics.median(out["ppo_anchor_steps_per_s"])
        out["xland_ppo_vs_anchor"] = statistics.median(anchor_ratios)
        out["xland_ppo_vs_anchor_spread"] = spread(anchor_ratios)
        out["xland_ppo_shared_steps_per_s"] = statistics.median(
            out["ppo_shared_encoder_steps_per_s"])
        out["xland_ppo_shared_vs_anchor"] = statistics.median(shared_ratios)
        out["ppo_larm_ratio"] = statistics.median(larm_ratios)
        out["ppo_larm_ratio_spread"] = spread(larm_ratios)
    print(json.dumps(out))
    from record import save

    save(args.save, what=f"training throughput, parts {', '.join(sorted(args.part))}",
         protocol=protocol_of(args), result=out)


def protocol_of(args) -> str:
    """How each part that ran was measured, in words (the module docstring has the detail)."""
    said = {
        "dqn": f"DoorKey-8x8, {args.steps} env steps a run, {args.repeats} interleaved pairs "
               "against the in-file CleanRL-style loop",
        "crm": f"DoorKey-8x8 DQN with and without --crm, {args.repeats} interleaved pairs",
        "intrinsic": f"DoorKey-8x8 DQN with each bonus against none, {args.repeats} pairs",
        "sac": f"one Meta-World task, {args.sac_steps} env steps a run, {args.repeats} pairs "
               "of the lean step against RLlib's; bound from sac_profile.py in this command",
        "ppo": f"xland-10 ppo-xland preset, {args.ppo_steps} env steps a run, {args.repeats} "
               "repeats of without LARM, with LARM, the JAX anchor and one shared encoder",
        "memory": f"xland-10 PPO, 2 epochs, GRU {args.memory} against feed-forward, "
                  f"{args.repeats} pairs",
        "rainbow": f"xland-10 Rainbow, bare update timed alone (rainbow_profile.py) and "
                   f"{args.rainbow_steps} env steps of a run past learning start",
        "craftax": f"craftax-diamond, the ppo preset (4 epochs x 4 minibatches) with "
                   f"torch_threads {args.craftax_threads}, "
                   f"{args.craftax_envs} envs x {args.craftax_rollout} steps, "
                   f"{args.craftax_iterations} iterations timed after the first, every "
                   "reset-slot count compiled; bound = envs x steps / (steps x env step + "
                   "epochs x minibatches x one minibatch update), each part the median of "
                   "20 calls timed alone on the run's own env and module",
    }
    return "; ".join(f"{part}: {said[part]}" for part in PARTS if part in args.part)


if __name__ == "__main__":
    main()
