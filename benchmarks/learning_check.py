"""The learning check: ``full`` against ``baseline`` on one task, over seeds, as a PNG.

    python benchmarks/learning_check.py [--taskset minigrid-doorkey] [--task doorkey-6x6]
        [--algo ppo] [--steps 60000] [--seeds 0 1 2] [--out runs/learning-check]

Each (variant, seed) is a real `harness train` run (RLlib, the reference LARM); the plot shows
the success rate of the episodes that ended in each training iteration against env steps, mean and std over seeds, and the
last line is one JSON object with the final success per run and the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

PPO_FAST = {"lr": 3e-4, "num_envs": 8, "rollout_steps": 64, "anneal_lr": False}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--taskset", default="minigrid-doorkey")
    p.add_argument("--task", default="doorkey-6x6")
    p.add_argument("--algo", default="ppo")
    p.add_argument("--steps", type=int, default=60_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", default=["full", "baseline"])
    p.add_argument("--out", default="runs/learning-check")
    args = p.parse_args()

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from harness.rl.train import TrainConfig, train

    curves: dict[str, list] = {}
    final: dict[str, list] = {}
    start = time.perf_counter()
    for variant in args.variants:
        for seed in args.seeds:
            cfg = TrainConfig(taskset=args.taskset, tasks=[args.task], algo=args.algo,
                              variant=variant, steps=args.steps, seed=seed, out=args.out,
                              checkpoint_every=1000,
                              overrides=PPO_FAST if args.algo == "ppo" else {})
            result = train(cfg, progress=False)
            xs = [m["env_steps"] for m in result["curve"]]
            ys = [m.get("success", 0.0) for m in result["curve"]]
            curves.setdefault(variant, []).append((xs, ys))
            final.setdefault(variant, []).append(ys[-1] if ys else 0.0)
            print(f"{variant} seed {seed}: final success {final[variant][-1]:.2f} "
                  f"({result['seconds']:.0f} s)", flush=True)
    grid = np.linspace(0, args.steps, 60)
    fig, ax = plt.subplots(figsize=(6, 4))
    for variant, runs in curves.items():
        ys = np.array([np.interp(grid, xs, ys) for xs, ys in runs])
        mean, std = ys.mean(0), ys.std(0)
        ax.plot(grid, mean, label=f"{variant} (n={len(runs)})")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (episodes ended in each iteration)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{args.task}: {args.algo}, reference LARM")
    ax.legend()
    os.makedirs(args.out, exist_ok=True)
    png = os.path.join(args.out, f"{args.task}-{args.algo}.png")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    print(json.dumps({"benchmark": "learning_check", "task": args.task, "algo": args.algo,
                      "steps": args.steps, "seeds": args.seeds, "final_success": final,
                      "mean_final_success": {v: float(np.mean(s)) for v, s in final.items()},
                      "std_final_success": {v: float(np.std(s)) for v, s in final.items()},
                      "wall_s": round(time.perf_counter() - start, 1), "plot": png}))


if __name__ == "__main__":
    main()
