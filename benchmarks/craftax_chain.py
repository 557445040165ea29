"""The paper's open-world experiment on Craftax-Classic: PPO against PPO + LARM on the diamond
task, read as how far along the tech tree each policy gets.

    python benchmarks/craftax_chain.py [--steps 400000] [--seeds 0 1 2] [--episodes 32]
        [--hp num_envs=64 --hp rollout_steps=64] [--out runs/craftax-chain]

Each (variant, seed) is a real `harness train` run on ``craftax-diamond`` (PPO, the paper's
Craftium preset with the ``--hp`` overrides, the reference LARM), then a `harness evaluate`
of its policy (``--episodes`` episodes, eval seed 0, actions sampled). ``full`` is PPO + LARM
(env reward + RM reward, z_u in the observation); ``baseline`` is PPO alone (env reward only,
z_u zero). The figure is the fraction of evaluated episodes that reach each link of the chain
(from the env's own achievements, not the LARM), mean ± sd over training seeds, as a plot
(PNG) and a Markdown table; the last line is one JSON object with every figure and the wall
time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

#: The chain's links the table reports (the issue's list; coal and the furnace sit between).
LINKS = ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone",
         "make_stone_pickaxe", "collect_coal", "collect_iron", "place_furnace",
         "make_iron_pickaxe", "collect_diamond")


def chain_fractions(result) -> dict[str, float]:
    """Share of one evaluation's episodes that reached each link."""
    from harness.eval.rollout import achievement_shares

    return achievement_shares([e for r in result.results for e in r.achievements], LINKS)


def table(rows: dict[str, list[dict[str, float]]]) -> str:
    import numpy as np

    head = "| link | " + " | ".join(rows) + " |\n|---|" + "---|" * len(rows) + "\n"
    body = ""
    for link in LINKS:
        cells = []
        for runs in rows.values():
            xs = np.array([r[link] for r in runs])
            cells.append(f"{xs.mean():.2f} ± {xs.std():.2f}")
        body += f"| {link} | " + " | ".join(cells) + " |\n"
    return head + body


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--taskset", default="craftax-diamond")
    parser.add_argument("--steps", type=int, default=400_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=["full", "baseline"])
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", default="runs/craftax-chain")
    parser.add_argument("--save", metavar="PATH.json",
                        help="keep the figures as a record (command, commit, date, host, "
                             "protocol) for docs/results/, and the plot beside it (PATH.png)")
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from harness.eval.rollout import EvalResult, evaluate
    from harness.eval.stats import estimate, mean_sd
    from harness.rl.config import TrainConfig
    from harness.rl.train import train

    overrides = dict(item.split("=", 1) for item in args.hp)
    start = time.perf_counter()
    rows: dict[str, list[dict[str, float]]] = {}
    runs, evals = [], {}
    for variant in args.variants:
        for seed in args.seeds:
            cfg = TrainConfig(taskset=args.taskset, algo="ppo", variant=variant,
                              steps=args.steps, seed=seed, out=args.out,
                              checkpoint_every=10**6, overrides=overrides)
            torch.set_num_threads(1)
            result = train(cfg, progress=False)
            ev = evaluate(result["policy"], split="train", seeds=(0,),
                          episodes=args.episodes, progress=False)
            evals.setdefault(variant, []).append(ev)
            fractions = chain_fractions(ev)
            rows.setdefault(variant, []).append(fractions)
            success = float(np.mean([s for r in ev.results for s in r.success]))
            runs.append({"variant": variant, "seed": seed, "train_s": round(result["seconds"], 1),
                         "env_steps": result["curve"][-1]["env_steps"] if result["curve"]
                         else None, "success": success, "chain": fractions})
            print(f"{variant} seed {seed}: {result['seconds']:.0f} s, success {success:.2f}, "
                  f"chain {[round(fractions[k], 2) for k in LINKS]}", flush=True)
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(LINKS))
    for variant, fr in rows.items():
        ys = np.array([[r[k] for k in LINKS] for r in fr])
        label = {"full": "PPO + LARM (full)", "baseline": "PPO (baseline)"}.get(variant, variant)
        ax.plot(x, ys.mean(0), marker="o", label=f"{label}, n={len(fr)}")
        ax.fill_between(x, ys.mean(0) - ys.std(0), ys.mean(0) + ys.std(0), alpha=0.2)
    ax.set_xticks(x, [k.replace("_", "\n") for k in LINKS], fontsize=8)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("episodes reaching the link")
    ax.set_title(f"{args.taskset}: PPO, {args.steps:,} env steps per run, {args.episodes} "
                 "evaluated episodes, mean ± sd over seeds")
    ax.legend()
    os.makedirs(args.out, exist_ok=True)
    png = (os.path.splitext(args.save)[0] + ".png" if args.save  # kept beside its record
           else os.path.join(args.out, "craftax-chain.png"))
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    markdown = table(rows)
    print(markdown)
    # the diamond (the task's success) per variant: IQM with its interval over training
    # seeds (one seed: over its one policy's evaluation, and labelled so), and mean ± sd
    success = {}
    for variant, evs in evals.items():
        merged = EvalResult.merge(evs)
        est, spread = estimate(merged), mean_sd(merged.per_train_seed("success"))
        success[variant] = {"iqm": est.point, "ci95": [est.low, est.high], "over": est.over,
                            "runs": est.runs, "mean": spread.mean, "sd": spread.sd}
        print(f"{variant}: diamond IQM {est} ({est.label}), mean ± sd {spread}", flush=True)
    out = {"benchmark": "craftax_chain", "taskset": args.taskset, "steps": args.steps,
           "seeds": args.seeds, "overrides": overrides, "episodes": args.episodes,
           "runs": runs, "success": success, "table": markdown,
           "wall_s": round(time.perf_counter() - start, 1), "plot": png}
    from record import save

    save(args.save, what=f"the diamond chain on {args.taskset}: {', '.join(rows)}",
         protocol=(f"ppo, {args.steps} env steps a run, overrides {overrides or 'none'}, "
                   f"training seeds {', '.join(map(str, args.seeds))}; each policy evaluated "
                   f"on the train split, eval seed 0 x {args.episodes} episodes, actions "
                   "sampled; a link's share from the env's achievements, mean ± sd over "
                   "training seeds; the diamond's IQM with its interval over training seeds"),
         result=out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
